# The paper's experiments (Timour & Ghavamian, "GPU Raytracing with KD-trees"), rebuilt:
#   Table 1: KD-tree depth cutoff 1..15, spatial-median split, on the Cornell box and the tiny and
#            medium dragons (paper_data: the paper's numbers match its GPU + KD-tree renderer, so
#            both kd-cpu and opencl-kd are swept).
#   Table 2: naive / KD-tree / GPU / GPU + KD-tree on the Cornell box and four dragon sizes.
# The dragons are the Stanford dragon's official resolutions (the scene mapping of
# harness/publish/paper_data.py). Without /work/shared/meshes each one is replaced by a procedural blob
# of the same triangle count; the row's scene_source says which was used. The full-resolution
# dragon (871k triangles, "large") is not shipped: put dragon_vrip.ply.gz beside the others to
# use it. The paper does not state its timings' resolution; its Figure 2 is a 500x500 rendering,
# so that is the resolution here. Keys: configs/README.md.
suite: paper
sweep: max_depth   # the paper's Table 1 and Figure 1 axis
repeats: 3
warmup: 1
timeout_s: 1800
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
  # Table 1: depth sweep (median split, the paper's heuristic).
  - name: kd-cpu
    params: {split: median, max_depth: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]}
    scenes: [cornell, dragon-tiny, dragon-medium]
    # Shallow median trees on the 202k dragon are brute force in disguise (~100k triangles a
    # leaf at depth 1): on a CPU those cells take many minutes each and are recorded as timeout.
    # (The paper's own "—" cells are something else: naive on its two largest dragons, which it
    # gave up on.)
    timeout_s: 150
  - name: opencl-kd
    params: {split: median, max_depth: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]}
    scenes: [cornell, dragon-tiny, dragon-medium]
    # Shallow median trees on the 202k dragon are brute force in disguise (~100k triangles a
    # leaf at depth 1): on a CPU those cells take many minutes each and are recorded as timeout.
    # (The paper's own "—" cells are something else: naive on its two largest dragons, which it
    # gave up on.)
    timeout_s: 150
  # Table 2: the four renderers at their defaults for the paper's method (median split).
  # The paper gave up on naive for the two largest dragons ("—"): same here.
  # naive and brute-force OpenCL on a 2-core CPU: ~45 s per pass on the tiny dragon at 500²,
  # ~200 s on the small one, so they stop at the tiny one (raise max_triangles on a GPU).
  - {name: naive, max_triangles: 12000}
  - {name: kd-cpu, params: {split: median}}
  - {name: opencl, max_triangles: 12000}
  - {name: opencl-kd, params: {split: median}}
  # Beyond the paper: SAH trees and the production libraries on the same scenes.
  - {name: kd-cpu, params: {split: sah}}
  - {name: opencl-kd, params: {split: sah}}
  - {name: embree}
  - {name: mitsuba}
