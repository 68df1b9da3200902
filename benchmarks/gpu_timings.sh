#!/usr/bin/env bash
# The GPU timing run: the runner's traversal figures next to the benchmark script's on the same
# machine, then the GPU report's suite. Everything lands in $OUT; each store comes back as a
# tarball without its .npy images, and as a cell CSV.
#   1. benchmarks/bench_opencl.py at 512², 1024² and 2048²: the opencl-kd, opencl-bvh and opencl-cwbvh kernels
#      (profiling events) and Mitsuba cuda_ad_rgb on device-resident rays, primary rays of the
#      dragon (BENCH=0 skips it).
#   2. the suites of SUITES (default: gpu_throughput gpu_depth gpu) through the runner, in that
#      order, each with the time left of TOTAL; ARGS_<suite> adds `raybench run` options to one
#      suite, e.g. ARGS_gpu="--scene dragon --renderer opencl-kd --renderer mitsuba".
#
#   TOTAL=540 bash benchmarks/gpu_timings.sh      # from the repo root, with .whl/ and .gpu/ carried
#
# .whl holds the wheels (../shared/tools/gpu-wheels.sh plus raybench's own wheel), or .gpu holds
# them packed as site.tar.xz (benchmarks/gpu_site_bundle.sh, smaller: then .whl need not travel);
# .gpu the dragons (dragon_res2/3/4.ply.gz), copied where the suites look for them (../shared/meshes).
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu-out}; mkdir -p "$OUT"
TOTAL=${TOTAL:-540}
if [ -f .gpu/site.tar.xz ]; then  # benchmarks/gpu_site_bundle.sh: the wheels' contents, unpacked as pip would
  mkdir -p /tmp/site/bin && tar -xJf .gpu/site.tar.xz -C /tmp/site || exit 1
  printf '#!/bin/sh\nexec python3 -m harness.cli "$@"\n' > /tmp/site/bin/raybench && chmod +x /tmp/site/bin/raybench
else
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .whl/*.whl || exit 1
fi
export PYTHONPATH=/tmp/site PATH=/tmp/site/bin:$PATH PYTHONUNBUFFERED=1
export RAYBENCH_COMMIT=${RAYBENCH_COMMIT:-$(cat COMMIT 2>/dev/null || echo unknown)}
mkdir -p ../shared/meshes && cp -n .gpu/*.ply.gz ../shared/meshes/ 2>/dev/null
echo "commit $RAYBENCH_COMMIT"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv
raybench renderers
store() {  # store NAME: the cell CSV and a tarball of the store, then the store removed
  raybench show "$OUT/$1" --format csv --all > "$OUT/$1_cells.csv" 2>&1
  tar -C "$OUT" --exclude='*.npy' --exclude='cache' --exclude='images' -czf "$OUT/$1.tar.gz" "$1" && rm -rf "$OUT/$1"
}
if [ "${BENCH:-1}" = 1 ]; then
  timeout ${BENCH_TIMEOUT:-240} python3 benchmarks/bench_opencl.py --mesh .gpu/dragon_res2.ply.gz --sizes ${BENCH_SIZES:-512,1024,2048} \
    --cpu-sizes 1024 --renderers ${BENCH_RENDERERS:-opencl-kd,opencl-bvh,opencl-cwbvh,mitsuba} --device gpu --repeats ${BENCH_REPEATS:-11} \
    --json "$OUT/bench_opencl.json" --markdown "$OUT/bench_opencl.md"
fi
for suite in ${SUITES:-gpu_throughput gpu_depth gpu}; do
  left=$((TOTAL - SECONDS))
  echo "== $SECONDS s used, $left s left for $suite"
  [ "$left" -gt 90 ] || break
  args="ARGS_$suite"
  # shellcheck disable=SC2086  # the options are words
  timeout "$left" raybench run "configs/$suite.yaml" -o "$OUT/$suite" -q ${!args:-}
  store "$suite"
done
ls -la "$OUT"
