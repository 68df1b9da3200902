# The GPU reference run (reports/gpu): the paper's GPU rows on a real GPU beside opencl-bvh,
# Mitsuba's cuda_ad_rgb (OptiX) and the CPU renderers of the same machine, on the same rays.
# Made for the lent NVIDIA H100/H200 machine; anywhere else the GPU cells are recorded as
# unavailable. The dragon (202k triangles) is read from ../../shared/meshes/ like paper.yaml,
# with a same-size blob as the stand-in. 1024² rays: at 512² a GPU is launch-bound (see
# reports/gpu/README.md for throughput against batch size). Besides the camera's rays and their
# shadow rays, the random and ao ray sets (harness.run.raysets) trace incoherent rays, where GPU
# traversal orders and structures differ most. Keys: configs/README.md.
suite: gpu
repeats: 5
warmup: 1
timeout_s: 300
reference: oracle
scenes:
  - {name: cornell, generator: cornell}
  - name: dragon
    file: ../../shared/meshes/dragon_res2.ply.gz
    fallback: {generator: blob, triangles: 202520, seed: 2}
rays:
  primary: {width: 1024, height: 1024}
  shadow: true
  # the incoherent workloads beside the camera's coherent rays, as many rays as pixels:
  # diffuse bounces, and short ambient-occlusion rays (tmax 5 % of the scene's extent)
  sets:
    - {kind: random, count: 1048576, seed: 1}
    - {kind: ao, count: 1048576, seed: 1}
renderers:
  - {name: oracle}
  - {name: opencl, params: {device: gpu}}
  - {name: opencl-kd, params: {device: gpu, split: [median, sah]}}
  - {name: opencl-bvh, params: {device: gpu}}
  - {name: opencl-cwbvh, params: {device: gpu}}
  - {name: mitsuba, params: {variant: cuda_ad_rgb}}
  - {name: kd-cpu, params: {split: sah}}
  - {name: embree}   # unavailable there unless an embreex wheel is carried (14 MB over the 64 MiB budget)
