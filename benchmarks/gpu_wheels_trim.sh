#!/usr/bin/env bash
# Shrinks the mitsuba wheel in ./.whl (made by ../shared/tools/gpu-wheels.sh, which keeps the
# cuda_ad_rgb and scalar_rgb variants) to what raybench's mitsuba renderer loads, so that the
# wheels, the tracked tree and the dragon fit the GPU machine's 64 MiB transfer:
# - plugins: only those a scene of one mesh instantiates (the mesh's default BSDF, `diffuse`,
#   and its `uniform` reflectance; found by removing all and adding back each one Mitsuba said
#   it could not find), and the colour textures `srgb` and `d65` (small); integrator, sensor and
#   film plugins were kept at first and left out to fit the budget (raybench makes no image
#   with Mitsuba: it only queries rays);
# - data/srgb.coeff (9 MB, the spectral variants' RGB-to-spectrum table; no RGB query reads it);
# - the scalar_rgb variant (the renderer selects cuda_ad_rgb; nothing imports scalar_rgb);
# - debug symbols of mitsuba's and drjit's shared libraries (strip --strip-unneeded).
# Each removal was checked by tracing with the llvm variant of a full install pruned the same way.
#
#   ../shared/tools/gpu-wheels.sh pyopencl pytools platformdirs siphash24 mitsuba drjit pydantic \
#       pydantic-core annotated-types typing-inspection trimesh flip-evaluator fast-simplification
#   bash benchmarks/gpu_wheels_trim.sh && .venv/bin/pip wheel --no-deps -w .whl .
set -euo pipefail
cd "$(dirname "$0")/.."
wheel=$(ls .whl/mitsuba-*.whl)
keep=" diffuse uniform srgb d65 "
tmp=$(mktemp -d)
(cd "$tmp" && unzip -q "$OLDPWD/$wheel")
record=$(ls "$tmp"/mitsuba-*.dist-info/RECORD)
for so in "$tmp"/mitsuba/plugins/*.so; do
  p=$(basename "$so" .so)
  case "$keep" in *" $p "*) continue ;; esac
  rm -f "$so"
  sed -i "\#^mitsuba/plugins/$p\.so,#d" "$record"
done
rm -f "$tmp/mitsuba/data/srgb.coeff" "$tmp"/mitsuba/scalar_rgb.*.so
sed -i -e "\#^mitsuba/data/srgb\.coeff,#d" -e "\#^mitsuba/scalar_rgb\.#d" "$record"
# stripped files no longer match RECORD's hashes; pip installs them without checking
find "$tmp" -name '*.so*' -type f -exec strip --strip-unneeded {} \;
rm -f "$wheel"
(cd "$tmp" && zip -q -r -9 "$OLDPWD/$wheel" .)
rm -rf "$tmp"
drjit=$(ls .whl/drjit-*.whl)
tmp=$(mktemp -d)
(cd "$tmp" && unzip -q "$OLDPWD/$drjit" && find . -name '*.so*' -type f -exec strip --strip-unneeded {} \;)
rm -f "$drjit"
(cd "$tmp" && zip -q -r -9 "$OLDPWD/$drjit" .)
rm -rf "$tmp"
du -ch .whl/*.whl | tail -1 | sed 's/total/in .whl/'
