# The paper's Table 1 on the GPU machine: the KD-tree depth cutoff 1..15 with the spatial-median
# split, for opencl-kd (the paper's "GPU + KD-tree", whose numbers Table 1 matches), on the
# Cornell box and the tiny and medium dragons at the paper's 500x500, plus its Table 2 GPU rows
# (brute-force opencl and opencl-kd) on the same scenes. On a CPU, shallow trees on the medium
# dragon are brute force in disguise and time out (configs/paper.yaml records them so); on a GPU
# they finish. Made for the lent NVIDIA machine (reports/gpu/GPU_RUN.md); elsewhere the
# device: gpu cells fail with the reason (no OpenCL GPU found). Keys: configs/README.md.
suite: gpu-depth
repeats: 3
warmup: 1
timeout_s: 120
reference: oracle
scenes:
  - {name: cornell, generator: cornell}
  - name: dragon-tiny
    file: ../../shared/meshes/dragon_res4.ply.gz
    fallback: {generator: blob, triangles: 11102, seed: 4}
  - name: dragon-medium
    file: ../../shared/meshes/dragon_res2.ply.gz
    fallback: {generator: blob, triangles: 202520, seed: 2}
rays:
  primary: {width: 500, height: 500}
  shadow: true
renderers:
  - {name: oracle}
  - name: opencl-kd
    params: {device: gpu, split: median, max_depth: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]}
  - {name: opencl, params: {device: gpu}}
  - {name: opencl-kd, params: {device: gpu, split: sah}}
