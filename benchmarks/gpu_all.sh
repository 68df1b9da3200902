#!/usr/bin/env bash
# The whole GPU reference run, as made on the lent NVIDIA machine (offline, Python 3.12):
#   1. install the carried wheels (.whl/: pyopencl, mitsuba+drjit, trimesh, pydantic, ... and a
#      raybench wheel built from this checkout, so the entry points exist there),
#   2. benchmarks/gpu_run.sh: device facts and Mrays/s against batch size (512², 1024², 2048²),
#      with the full work-group sweep,
#   3. raybench run configs/gpu.yaml: the suite through the runner, stored like any other run.
# Results land in $OUT (gpu_results.json/.md, gpu_store.tar.gz without the .npy images).
# It is benchmarks/gpu_lean.sh with most of one device call's 600 s (TOTAL) to spend.
#
#   bash benchmarks/gpu_all.sh            # from the repo root, with .whl/ and .gpu/ carried
WG_SWEEP=${WG_SWEEP:-32,64,128,256} BENCH_TIMEOUT=${BENCH_TIMEOUT:-330} TOTAL=${TOTAL:-560} \
  exec bash "$(dirname "$0")/gpu_lean.sh"
