#!/usr/bin/env bash
# GPU run of the OpenCL renderers: device facts, then Mrays/s of opencl-kd, opencl (brute force,
# on a ray subset) and Mitsuba cuda_ad_rgb on the same primary rays of the dragon (202k
# triangles, default camera) at 512², 1024², 2048², plus kd-cpu at 512² as the agreement
# reference (opencl-kd vs kd-cpu hit/prim mismatch). opencl-kd-rows is opencl-kd with tiles off
# (one ray per work-item in scanline order instead of 8x4 pixel tiles per warp).
#
#   benchmarks/gpu_run.sh [MESH]        # from the repo root; MESH defaults to the dragon
#
# Made for the offline NVIDIA machine: wheels installed into /tmp/site and PYTHONPATH=/tmp/site
# set by the caller; raybench itself is not installed there, so the repo root is put on
# PYTHONPATH here and the benchmark imports renderer classes directly (no entry points).
# renderers/_opencl.py registers libnvidia-opencl.so.1 with the ICD loader itself (and says so).
# Writes "$OUT/gpu_results.json" and a short write-up "$OUT/gpu_results.md" when OUT is set. Budget: about 5 minutes.
# Environment: PYTHON (default python3), SIZES (default 512,1024,2048), RENDERERS,
# BRUTE_RAYS (default 65536), DEVICE (default gpu), CPU_SIZES (default 512),
# WG_SWEEP (opencl-kd work-group sizes tried at the largest size; default 32,64,128,256).
set -uo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
export PYTHONPATH="$root${PYTHONPATH:+:$PYTHONPATH}"
PY=${PYTHON:-python3}

mesh=${1:-}
if [ -z "$mesh" ]; then
  for c in .gpu/dragon_res2.ply.gz ../shared/meshes/dragon_res2.ply.gz /work/shared/meshes/dragon_res2.ply.gz; do
    if [ -f "$c" ]; then mesh=$c; break; fi
  done
fi
if [ -z "$mesh" ] || [ ! -f "$mesh" ]; then
  echo "gpu_run.sh: dragon mesh not found (tried .gpu/dragon_res2.ply.gz, ../shared/meshes/dragon_res2.ply.gz); pass its path" >&2
  exit 2
fi

echo "== host: $(hostname)  $(date -u +%FT%TZ)  python: $($PY --version 2>&1)"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm --format=csv || echo "(no nvidia-smi)"
echo "== OpenCL devices"
timeout 60 $PY - <<'EOF' || echo "(OpenCL enumeration failed)"
import renderers._opencl as ocl
print("ICD fix-up:", ocl.ICD_NOTE or "none needed")
for p, d in ocl.all_devices():
    i = ocl.device_info(p, d)
    print(f"  {ocl.device_label(p, d)} | {i['device_type']} | driver {i['driver_version']} | "
          f"{i['compute_units']} CUs | {i['opencl_version']} | max wg {i['max_work_group_size']}")
print("auto picks:", ocl.probe_device("auto").describe())
EOF

renderers=${RENDERERS:-opencl-kd,opencl-kd-rows,opencl,mitsuba,kd-cpu}
if [ ! -f renderers/mitsuba.py ]; then renderers=${renderers//mitsuba,/}; fi
json_args=()
if [ -n "${OUT:-}" ]; then
  mkdir -p "$OUT"; json_args=(--json "$OUT/gpu_results.json" --markdown "$OUT/gpu_results.md")
fi
echo "== benchmark ($renderers) on $mesh"
timeout 280 $PY benchmarks/bench_opencl.py --mesh "$mesh" --sizes "${SIZES:-512,1024,2048}" \
  --cpu-sizes "${CPU_SIZES:-512}" --renderers "$renderers" --device "${DEVICE:-gpu}" --repeats 5 \
  --brute-rays "${BRUTE_RAYS:-65536}" --wg-sweep "${WG_SWEEP:-32,64,128,256}" "${json_args[@]}"
rc=$?
[ $rc -eq 124 ] && echo "gpu_run.sh: benchmark hit the 280 s limit" >&2
exit $rc
