# The GPU ray-set suite at 512²: every GPU structure on the dragon (202,520 triangles) on four
# workloads of as many rays as pixels: the camera's rays and their shadow rays (coherent), and
# the random (diffuse bounces) and ao (ambient occlusion, tmax 5 % of the scene's extent) ray
# sets of harness.run.raysets (incoherent). gpu_raysets_512.yaml, gpu_raysets.yaml (1024²) and
# gpu_raysets_2048.yaml differ only in that size (a suite has one resolution); each store's
# raybench report, and benchmarks/gpu_tables.py sets the three side by side per ray set and structure, each
# figure on its stated clock: the device's for the OpenCL kernels (profiling events) and for
# Mitsuba cuda_ad_rgb (Dr.Jit's kernel history). The float64 oracle is the reference of every
# set. On a machine without a GPU the GPU cells are recorded as unavailable.
#
#   raybench run configs/gpu_raysets_512.yaml --meshes .gpu
suite: gpu-raysets-512
repeats: 5
warmup: 1
build_repeats: 1
timeout_s: 300
reference: oracle
scenes:
  - name: dragon
    file: ../../shared/meshes/dragon_res2.ply.gz
    fallback: {generator: blob, triangles: 202520, seed: 2}
rays:
  primary: {width: 512, height: 512}
  shadow: true
  sets:
    - {kind: random, count: 262144, seed: 1}
    - {kind: ao, count: 262144, seed: 1}
renderers:
  - {name: oracle}
  - {name: opencl-kd, params: {device: gpu, split: sah}}
  - {name: opencl-bvh, params: {device: gpu}}
  - {name: opencl-cwbvh, params: {device: gpu}}
  - {name: mitsuba, params: {variant: cuda_ad_rgb}}
