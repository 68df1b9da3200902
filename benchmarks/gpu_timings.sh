#!/usr/bin/env bash
# The GPU timing run: the runner's traversal figures next to the benchmark script's on the same
# machine, then the GPU report's suite. Everything lands in $OUT; each store comes back as a
# tarball without its .npy images, and as a cell CSV.
#   1. benchmarks/bench_opencl.py at 1024²: opencl-kd kernel (profiling events) and Mitsuba
#      cuda_ad_rgb on device-resident rays, primary rays of the dragon.
#   2. configs/gpu_throughput.yaml through the runner (traverse_mrays_per_s of the same cells).
#   3. configs/gpu.yaml (the GPU report) and configs/gpu_depth.yaml with the time left of TOTAL.
#
#   TOTAL=540 bash benchmarks/gpu_timings.sh      # from the repo root, with .whl/ and .gpu/ carried
#
# .whl holds the wheels (../shared/tools/gpu-wheels.sh plus raybench's own wheel); .gpu the dragon
# (dragon_res2.ply.gz), copied where the suites look for it (../shared/meshes).
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu-out}; mkdir -p "$OUT"
TOTAL=${TOTAL:-540}
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .whl/*.whl || exit 1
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
timeout 200 python3 benchmarks/bench_opencl.py --mesh .gpu/dragon_res2.ply.gz --sizes 1024 \
  --cpu-sizes 1024 --renderers opencl-kd,mitsuba --device gpu --repeats 11 \
  --json "$OUT/bench_opencl_1024.json" --markdown "$OUT/bench_opencl_1024.md"
timeout $((TOTAL - SECONDS)) raybench run configs/gpu_throughput.yaml -o "$OUT/gpu_throughput" -q
store gpu_throughput
for suite in gpu gpu_depth; do
  left=$((TOTAL - SECONDS))
  echo "== $SECONDS s used, $left s left for $suite"
  [ "$left" -gt 90 ] || break
  timeout "$left" raybench run "configs/$suite.yaml" -o "$OUT/$suite" -q
  store "$suite"
done
ls -la "$OUT"
