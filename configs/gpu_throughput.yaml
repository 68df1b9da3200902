# Traversal throughput on a GPU: opencl-kd and opencl-bvh kernels against Mitsuba cuda_ad_rgb (OptiX) on the
# dragon (202,520 triangles) at 1024², primary rays (no shadow rays) and the random and ao ray sets,
# in interleaved rounds. traverse_s is
# the kernel's wall time on rays already in device memory (launch and sync included);
# benchmarks/bench_opencl.py --sizes 1024 measures the same renderers outside the runner, its
# kernel figure from OpenCL's profiling events, as a cross-check. Work-group sizes and the
# tile order are swept here; image sizes are not (a suite has one resolution: 512² and 2048²
# stay in the script). On a machine without a GPU every cell is recorded as unavailable.
suite: gpu_throughput
repeats: 11
warmup: 1
build_repeats: 2
timeout_s: 300
settle_s: 0.1
reference: oracle
scenes:
  - name: dragon
    file: ../../shared/meshes/dragon_res2.ply.gz
    fallback: {generator: blob, triangles: 202520, seed: 2}
rays:
  primary: {width: 1024, height: 1024}
  shadow: false
  sets:  # incoherent rays too: diffuse bounces and short ambient-occlusion rays, as many as pixels
    - {kind: random, count: 1048576, seed: 1}
    - {kind: ao, count: 1048576, seed: 1}
renderers:
  - {name: oracle}
  - {name: opencl-kd, params: {device: gpu, split: sah, work_group_size: [64, 128, 256]}}
  - {name: opencl-kd, params: {device: gpu, split: sah, tiles: false}, label: opencl-kd-rows}
  - {name: opencl-bvh, params: {device: gpu}}
  - {name: opencl-cwbvh, params: {device: gpu}}
  - {name: bvh-cpu}
  - {name: mitsuba, params: {variant: cuda_ad_rgb}}
  - {name: kd-cpu, params: {split: sah}}
