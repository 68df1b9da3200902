#!/usr/bin/env bash
# The GPU ray-set run: benchmarks/bench_opencl.py at 1024² (the suites' cross-check: OpenCL
# kernels by profiling events, Mitsuba cuda_ad_rgb by Dr.Jit's kernel history), then
# configs/gpu.yaml on the dragon for the three GPU structures (camera, shadow, random and ao
# rays at 1024²) and the GPU ray-set suite at 2048², 512² and 1024², each suite with the time
# left of TOTAL seconds, through benchmarks/gpu_timings.sh. What the device returns is at most
# eight files, so every store tarball, cell CSV and benchmark file is bundled into one
# gpu_raysets.tar.gz beside the log.
#
#   git archive HEAD | tar -x -C .gpu/src && git rev-parse --short HEAD > .gpu/src/COMMIT
#   (on the device, .whl and .gpu carried:)
#   cd .gpu/src && ln -sfn ../../.whl .whl && mkdir -p .gpu && cp ../*.ply.gz .gpu/ \
#     && TOTAL=520 bash benchmarks/gpu_raysets.sh
#
# Running from a snapshot of a commit keeps uncommitted work of the checkout off the device.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu-out}; mkdir -p "$OUT"
export OUT
# gpu_timings.sh writes into $OUT; its files go into one folder that is bundled at the end
mkdir -p "$OUT/run"
OUT="$OUT/run" BENCH=1 BENCH_SIZES=${BENCH_SIZES:-1024} BENCH_TIMEOUT=${BENCH_TIMEOUT:-150} \
  SUITES=${SUITES:-"gpu gpu_raysets_2048 gpu_raysets_512 gpu_raysets"} \
  ARGS_gpu=${ARGS_gpu:-"--scene dragon --renderer opencl-kd --renderer opencl-bvh --renderer mitsuba --meshes .gpu"} \
  ARGS_gpu_raysets=${ARGS_gpu_raysets:-"--meshes .gpu"} ARGS_gpu_raysets_512=${ARGS_gpu_raysets_512:-"--meshes .gpu"} \
  ARGS_gpu_raysets_2048=${ARGS_gpu_raysets_2048:-"--meshes .gpu"} \
  TOTAL=${TOTAL:-520} bash benchmarks/gpu_timings.sh
tar -C "$OUT" -czf "$OUT/gpu_raysets.tar.gz" run && rm -rf "$OUT/run"
ls -la "$OUT"
