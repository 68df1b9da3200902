#!/usr/bin/env bash
# The GPU ray-set run: benchmarks/bench_opencl.py at 1024² (the suites' cross-check: OpenCL
# kernels by profiling events, Mitsuba cuda_ad_rgb by Dr.Jit's kernel history), then
# configs/gpu.yaml on the dragon for the three GPU structures (camera, shadow, random and ao
# rays at 1024²) and the GPU ray-set suite at 2048², 512² and 1024², each suite with the time
# left of TOTAL seconds, through benchmarks/gpu_timings.sh. What the device returns is at most
# eight files, so every store tarball, cell CSV and benchmark file is bundled into one
# gpu_raysets.tar.gz beside the log.
#
#   RAYBENCH_COMMIT=$(git rev-parse --short HEAD) TOTAL=540 bash benchmarks/gpu_raysets.sh
#   (RAYBENCH_COMMIT defaults to .gpu/COMMIT where gpu_site_bundle.sh wrote it)
#   (on the device, .gpu carried with site.tar.xz, or .whl too; the packages hold raybench's own wheel, built from a
#   `git archive` of that commit)
#
# The run happens in RUN_DIR (default /tmp/raybench-run), which holds copies of benchmarks/,
# configs/ and .gpu/ and a link to .whl, and no sources: the runner starts its cells with
# `python -m harness.run.cell`, which puts the working folder first on sys.path, so from the
# checkout they would import its uncommitted work while the runner imports the wheel. From a
# folder without sources every process imports the wheel, the commit it was built from.
set -uo pipefail
src=$(cd "$(dirname "$0")/.." && pwd)
OUT=${OUT:-/tmp/gpu-out}; mkdir -p "$OUT"
export OUT
run=${RUN_DIR:-/tmp/raybench-run}
# benchmarks/ and configs/ of the wheel's commit where gpu_site_bundle.sh packed them
# (.gpu/scripts.tar), else the working tree's
rm -rf "$run" && mkdir -p "$run" && cp -r "$src/.gpu" "$run/" \
  && { [ ! -d "$src/.whl" ] || ln -s "$src/.whl" "$run/.whl"; } || exit 1
if [ -f "$src/.gpu/scripts.tar" ]; then
  tar -xf "$src/.gpu/scripts.tar" -C "$run" || exit 1
  export RAYBENCH_COMMIT=${RAYBENCH_COMMIT:-$(cat "$src/.gpu/COMMIT")}
else
  cp -r "$src/benchmarks" "$src/configs" "$run/" || exit 1
fi
cd "$run"
# gpu_timings.sh writes into $OUT; its files go into one folder that is bundled at the end
mkdir -p "$OUT/run"
OUT="$OUT/run" BENCH=1 BENCH_SIZES=${BENCH_SIZES:-1024} BENCH_TIMEOUT=${BENCH_TIMEOUT:-150} \
  SUITES=${SUITES:-"gpu gpu_raysets_2048 gpu_raysets_512 gpu_raysets"} \
  ARGS_gpu=${ARGS_gpu:-"--scene dragon --renderer opencl-kd --renderer opencl-bvh --renderer opencl-cwbvh --renderer mitsuba --meshes .gpu"} \
  ARGS_gpu_raysets=${ARGS_gpu_raysets:-"--meshes .gpu"} ARGS_gpu_raysets_512=${ARGS_gpu_raysets_512:-"--meshes .gpu"} \
  ARGS_gpu_raysets_2048=${ARGS_gpu_raysets_2048:-"--meshes .gpu"} \
  TOTAL=${TOTAL:-540} bash benchmarks/gpu_timings.sh
tar -C "$OUT" -czf "$OUT/gpu_raysets.tar.gz" run && rm -rf "$OUT/run"
ls -la "$OUT"
