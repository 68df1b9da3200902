#!/usr/bin/env bash
# Shrinks the mitsuba wheel in ./.whl (made by ../shared/tools/gpu-wheels.sh) by the plugins no
# raybench code loads (shapes other than meshes, BSDFs other than diffuse, volumes, emitters
# other than point, file loaders, extra films and sensors), so that the wheels, the tracked
# tree and the dragon fit the GPU machine's 64 MiB transfer.
#
#   ../shared/tools/gpu-wheels.sh pyopencl pytools platformdirs siphash24 mitsuba drjit pydantic \
#       pydantic-core annotated-types typing-inspection trimesh flip-evaluator fast-simplification
#   bash benchmarks/gpu_wheels_trim.sh && .venv/bin/pip wheel --no-deps -w .whl .
set -euo pipefail
cd "$(dirname "$0")/.."
wheel=$(ls .whl/mitsuba-*.whl)
drop="hair cylinder sphere disk rectangle cube blender measured measured_polarized pplastic polarizer retarder
stokes sggx gridvolume heterogeneous homogeneous constvolume rayleigh hg tabphase blendphase roughconductor
roughdielectric roughplastic plastic conductor dielectric thindielectric bumpmap normalmap blendbsdf envmap spot
projector serialized obj ply aov moment specfilm irradiancemeter radiancemeter thinlens shapegroup instance"
tmp=$(mktemp -d)
(cd "$tmp" && unzip -q "$OLDPWD/$wheel")
for p in $drop; do
  rm -f "$tmp/mitsuba/plugins/$p.so"
  sed -i "\#^mitsuba/plugins/$p\.so,#d" "$tmp"/mitsuba-*.dist-info/RECORD
done
rm -f "$wheel"
(cd "$tmp" && zip -q -r -9 "$OLDPWD/$wheel" .)
rm -rf "$tmp"
du -ch .whl/*.whl | tail -1 | sed 's/total/in .whl/'
