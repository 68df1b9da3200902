# The default main job: every registered renderer on small procedural scenes, about two minutes
# on two cores. The brute-force renderers (naive, opencl) stop at the two smallest scenes: on the
# 20k blob they alone would take minutes. Keys: configs/README.md.
suite: quick
repeats: 3
warmup: 1
timeout_s: 300
reference: oracle
scenes:
  - {name: cornell, generator: cornell}
  - {name: tetra, generator: tetra, triangles: 1024}
  - {name: mount, generator: mount, triangles: 8192, seed: 1}
  - {name: blob-20k, generator: blob, triangles: 20000, seed: 1}
rays:
  primary: {width: 128, height: 128}
  shadow: true
renderers:
  - {name: oracle}
  - {name: naive, max_triangles: 1024}
  - {name: kd-cpu, params: {split: [median, sah]}}
  - {name: embree}
  - {name: mitsuba}
  - {name: opencl, max_triangles: 1024}
  - {name: opencl-kd}
  - {name: bvh-cpu, params: {width: [2]}}   # wide nodes (4, 8): configs/structures.yaml; the BVH2 kernels compile fastest
  - {name: opencl-bvh}
  - {name: opencl-cwbvh}
