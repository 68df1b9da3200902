# Scale: one procedural family (blob, a displaced sphere, so only the count changes) from 10^6 to
# 10^8 triangles on a GPU machine: bvh-cpu and the GPU structures at every size, Mitsuba
# cuda_ad_rgb (OptiX), the SAH KD-trees to 10^7 (max_triangles 11M: the 10^7 blob has 10,001,406;
# their builds grow past minutes beyond), Embree as
# the reference, camera and shadow rays at 1024². Each cell stores its build time, structure
# bytes and process peak RSS per triangle, traversal per phase on its stated clock and, where the
# device has a readable counter, energy per trace and rays per joule (docs/schema.md). The
# report's scaling section fits log-log slopes per structure. scale_lean.yaml is the variant for a
# two-core, 24 GiB machine (to 10^7); the GPU cells are unavailable without a GPU.
#
#   raybench run configs/scale.yaml && raybench report results/scale
#   raybench run configs/scale.yaml --scene blob-100m     # one size (a device call of its own)
suite: scale
repeats: 3
warmup: 1
build_repeats: 2  # the first build of a fresh machine includes compiling the builder: build_s is the second
timeout_s: 1800
reference: embree
scenes:
  - {name: blob-1m, generator: blob, triangles: 1000000, seed: 1}
  - {name: blob-10m, generator: blob, triangles: 10000000, seed: 1}
  - {name: blob-30m, generator: blob, triangles: 30000000, seed: 1}
  - {name: blob-100m, generator: blob, triangles: 100000000, seed: 1}
rays:
  primary: {width: 1024, height: 1024}
  shadow: true
renderers:
  - {name: embree}
  - {name: bvh-cpu}
  - {name: kd-cpu, params: {split: sah}, max_triangles: 11000000}
  - {name: opencl-bvh, params: {device: gpu}}
  - {name: opencl-cwbvh, params: {device: gpu}}
  - {name: opencl-kd, params: {device: gpu, split: sah}, max_triangles: 11000000}
  - {name: mitsuba, params: {variant: cuda_ad_rgb}}
