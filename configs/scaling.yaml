# Complexity curves: time and error against triangle count, 10^3 .. 10^6, on one procedural
# family (blob: a displaced sphere, so only the count changes). Brute-force renderers stop
# where they would take minutes per cell (max_triangles). Keys: configs/README.md.
suite: scaling
repeats: 3
warmup: 1
timeout_s: 1800
reference: oracle
scenes:
  - {name: blob-1k, generator: blob, triangles: 1000, seed: 1}
  - {name: blob-3k, generator: blob, triangles: 3000, seed: 1}
  - {name: blob-10k, generator: blob, triangles: 10000, seed: 1}
  - {name: blob-30k, generator: blob, triangles: 30000, seed: 1}
  - {name: blob-100k, generator: blob, triangles: 100000, seed: 1}
  - {name: blob-300k, generator: blob, triangles: 300000, seed: 1}
  - {name: blob-1m, generator: blob, triangles: 1000000, seed: 1}
rays:
  primary: {width: 256, height: 256}
  shadow: true
renderers:
  - {name: oracle}
  - {name: naive, max_triangles: 10000}
  - {name: opencl, max_triangles: 30000}
  - {name: kd-cpu, params: {split: [median, sah]}}
  - {name: opencl-kd, params: {split: [median, sah]}}
  - {name: embree}
  - {name: mitsuba}
