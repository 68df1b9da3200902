#!/usr/bin/env bash
# The GPU run for a small device budget: benchmarks/gpu_run.sh first (the GPU throughput figures:
# opencl-kd, opencl, Mitsuba cuda_ad_rgb, kd-cpu on the dragon), then configs/gpu.yaml through
# the runner only with the time left of TOTAL seconds (0: no suite). Everything lands in $OUT
# (gpu_results.json/.md, gpu_store.tar.gz without the .npy images, gpu_cells.csv). Print what you
# want kept into a log under $OUT as it goes: a run cut short still returns what is there.
# benchmarks/gpu_all.sh is this script with the whole per-call budget.
#
#   TOTAL=330 bash benchmarks/gpu_lean.sh            # from the repo root, .whl/ and .gpu/ carried
#   SIZES=1024,2048 CPU_SIZES=1024 TOTAL=0 bash benchmarks/gpu_lean.sh   # the targets only
#
# To keep work in progress in the working tree off the device, run it from a snapshot of a
# commit inside a carried folder:
#   git archive HEAD | tar -x -C .gpu/src   (then: cd .gpu/src && ln -s ../../.whl .whl
#   && mkdir -p .gpu && cp ../*.ply.gz .gpu/ && bash benchmarks/gpu_lean.sh)
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu-out}; mkdir -p "$OUT"
TOTAL=${TOTAL:-330}
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .whl/*.whl || exit 1
export PYTHONPATH=/tmp/site PATH=/tmp/site/bin:$PATH PYTHONUNBUFFERED=1
mkdir -p ../shared/meshes && cp -n .gpu/*.ply.gz ../shared/meshes/ 2>/dev/null
# a snapshot's COMMIT file first: inside a carried folder, git answers for the enclosing checkout
echo "commit $(cat COMMIT 2>/dev/null || git rev-parse --short HEAD 2>/dev/null || echo unknown)"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv
raybench renderers
SIZES=${SIZES:-512,1024,2048} CPU_SIZES=${CPU_SIZES:-512} WG_SWEEP=${WG_SWEEP:-64,128} \
  timeout "${BENCH_TIMEOUT:-240}" bash benchmarks/gpu_run.sh .gpu/dragon_res2.ply.gz
left=$((TOTAL - SECONDS))
echo "== $SECONDS s used, $left s left for the suite"
if [ "$left" -gt 60 ]; then
  timeout "$left" raybench run configs/gpu.yaml -o "$OUT/gpu_store" -q
  raybench show "$OUT/gpu_store" --format csv > "$OUT/gpu_cells.csv" 2>&1
  tar -C "$OUT" --exclude='*.npy' --exclude='cache' -czf "$OUT/gpu_store.tar.gz" gpu_store && rm -rf "$OUT/gpu_store"
fi
ls -la "$OUT"
