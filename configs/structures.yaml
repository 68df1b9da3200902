# raybench's own acceleration structures side by side: the KD-tree with the paper's
# spatial-median split and with SAH, the binned-SAH BVH2 and its 8-wide collapse (bvh-cpu width
# 2 and 8; width 4 on the dragons, where the two others bracket it), on the Cornell box, the
# dragons, a triangle-count sweep of one procedural family (10^3 .. 10^6) and two SPD scenes.
# Embree is the anchor: it does not count its work, so it is in the speed table and not in the
# report's structures section, which answers "which structure wins on which scene, and why"
# from the counters. Camera and shadow rays at 512², every renderer on the same rays, ranked
# apart (closest hit and any hit reward different trees). The meshes are ../shared's (a
# shared/ folder beside the repository; elsewhere `--meshes DIR`); without them a
# procedural stand-in of the same triangle count runs, and scene_source says so.
#
#   raybench run configs/structures.yaml && raybench report results/structures
suite: structures
repeats: 5
warmup: 1
build_repeats: 3
timeout_s: 600
reference: oracle
scenes:
  - {name: cornell, generator: cornell}
  - name: dragon-tiny
    file: ../../shared/meshes/dragon_res4.ply.gz
    fallback: {generator: blob, triangles: 11102, seed: 4}
  - name: dragon-small
    file: ../../shared/meshes/dragon_res3.ply.gz
    fallback: {generator: blob, triangles: 47794, seed: 3}
  - name: dragon
    file: ../../shared/meshes/dragon_res2.ply.gz
    fallback: {generator: blob, triangles: 202520, seed: 2}
  - name: tetra6
    file: ../../shared/spd/tetra6.nff.gz
    fallback: {generator: tetra, params: {sf: 6}}
  - name: mount6
    file: ../../shared/spd/mount6.nff.gz
    fallback: {generator: mount, params: {sf: 6}}
  - {name: blob-1k, generator: blob, triangles: 1000, seed: 1}
  - {name: blob-10k, generator: blob, triangles: 10000, seed: 1}
  - {name: blob-100k, generator: blob, triangles: 100000, seed: 1}
  - {name: blob-1m, generator: blob, triangles: 1000000, seed: 1}
rays:
  primary: {width: 512, height: 512}
  shadow: true
renderers:
  - {name: oracle}
  - {name: kd-cpu, params: {split: [median, sah]}}
  - {name: bvh-cpu, params: {width: [2, 8]}}
  - name: bvh-cpu
    params: {width: 4}
    scenes: [dragon-tiny, dragon-small, dragon]
  - {name: embree}
