#!/usr/bin/env bash
# Packs the wheels of ./.whl (../shared/tools/gpu-wheels.sh, benchmarks/gpu_wheels_trim.sh and
# raybench's own) into .gpu/site.tar.xz: their contents unpacked as `pip install --target`
# would lay them out, in one xz stream. The wheels are deflate-compressed file by file; xz over
# the whole set is about 40 % smaller (29 MB of wheels -> 18 MB), which is what lets the
# tracked tree, the packages and the dragon travel within the GPU machine's 64 MiB.
# benchmarks/gpu_timings.sh unpacks it into /tmp/site when present (else it pip-installs .whl).
#
# With COMMIT set (the commit raybench's wheel was built from), it also packs that commit's
# benchmarks/ and configs/ into .gpu/scripts.tar and writes .gpu/COMMIT: benchmarks/gpu_raysets.sh
# then runs the scripts and suites of the wheel's commit, not the working tree's, whose scripts
# may already import names the wheel does not have.
#
#   COMMIT=$(git rev-parse --short HEAD) bash benchmarks/gpu_site_bundle.sh   # from the repo root, after the wheels are made
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -n "${COMMIT:-}" ]; then
  mkdir -p .gpu
  git archive --format=tar "$COMMIT" benchmarks configs > .gpu/scripts.tar
  git rev-parse --short "$COMMIT" > .gpu/COMMIT
fi
tmp=$(mktemp -d)
for w in .whl/*.whl; do
  case "$w" in *fast_simplification*) continue ;; esac  # decimation only; no GPU suite decimates
  (cd "$tmp" && unzip -q -o "$OLDPWD/$w")
done
mkdir -p .gpu
tar -C "$tmp" -cf - . | xz -9 -T0 > .gpu/site.tar.xz
rm -rf "$tmp"
ls -la .gpu/site.tar.xz
