# The scale suite (scale.yaml) on a two-core, 24 GiB machine: blobs of 10^5, 10^6 and 10^7
# triangles at 512², camera and shadow rays, the CPU structures (bvh-cpu, kd-cpu SAH to 10^6:
# its build at 10^7 takes minutes here) and Embree as the reference, two repeats. Its figures sit
# beside the GPU machine's in reports/scale. About five minutes on two cores.
#
#   raybench run configs/scale_lean.yaml && raybench report results/scale-lean
suite: scale-lean
repeats: 2
warmup: 1
build_repeats: 2  # the first build of a fresh machine includes compiling the builder: build_s is the second
timeout_s: 900
reference: embree
scenes:
  - {name: blob-100k, generator: blob, triangles: 100000, seed: 1}
  - {name: blob-1m, generator: blob, triangles: 1000000, seed: 1}
  - {name: blob-10m, generator: blob, triangles: 10000000, seed: 1}
rays:
  primary: {width: 512, height: 512}
  shadow: true
renderers:
  - {name: embree}
  - {name: bvh-cpu}
  - {name: kd-cpu, params: {split: sah}, max_triangles: 1000000}
