# The paper's experiments on the GPU machine: its Table 1 (the KD-tree depth cutoff 1..15 with
# the spatial-median split, for opencl-kd, the paper's "GPU + KD-tree", whose numbers Table 1
# matches) on the Cornell box and the tiny and medium dragons, and its Table 2 (naive / KD-tree /
# GPU / GPU + KD-tree) on the Cornell box and all four dragons, at 500x500 (the paper does not
# state its timings' resolution; its Figure 2 is 500x500). The GPU
# rows run on the GPU; the naive and kd-cpu rows on the same machine's host cores, so the
# machine's own speed-ups can be set beside the paper's. Brute force (opencl) runs on every
# dragon: on a GPU it finishes within the cell timeout. On a CPU, shallow trees on the medium
# dragon are brute force in disguise and time out (configs/paper.yaml records them so).
# Made for an NVIDIA machine (reports/gpu/GPU_RUN.md); elsewhere the device: gpu cells fail
# with the reason (no OpenCL GPU found). Keys: configs/README.md.
suite: gpu-depth
repeats: 3
warmup: 1
timeout_s: 150
reference: oracle
scenes:
  - {name: cornell, generator: cornell}
  - name: dragon-tiny
    file: ../../shared/meshes/dragon_res4.ply.gz
    fallback: {generator: blob, triangles: 11102, seed: 4}
  - name: dragon-small
    file: ../../shared/meshes/dragon_res3.ply.gz
    fallback: {generator: blob, triangles: 47794, seed: 3}
  - name: dragon-medium
    file: ../../shared/meshes/dragon_res2.ply.gz
    fallback: {generator: blob, triangles: 202520, seed: 2}
  - name: dragon-large
    file: ../../shared/meshes/dragon_vrip.ply.gz
    fallback: {generator: blob, triangles: 871414, seed: 1}
rays:
  primary: {width: 500, height: 500}
  shadow: true
renderers:
  - {name: oracle}
  - name: opencl-kd
    params: {device: gpu, split: median, max_depth: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]}
    scenes: [cornell, dragon-tiny, dragon-medium]
  # Table 2 at the defaults for the paper's method (median split). naive stops at the tiny
  # dragon as the paper's did; brute-force opencl runs everywhere.
  - {name: naive, max_triangles: 12000}
  - {name: kd-cpu, params: {split: median}}
  - {name: opencl, params: {device: gpu}}
  - {name: opencl-kd, params: {device: gpu, split: median}}
  - {name: opencl-kd, params: {device: gpu, split: sah}}
