# Levels of detail: the dragon (202,520 triangles) and the bunny (69,451) decimated to fractions
# of their triangles (quadric edge collapse), every level seen from the full mesh's camera and
# traced by kd-cpu (SAH), bvh-cpu and Embree at 512². Each level's image is compared with the
# full mesh's reference image (lod_flip_mean, lod_psnr); the report names the coarsest level
# within lod_flip_budget per scene and its build, memory and traversal ratios against the full
# mesh, all from the same run. Levels are ordinary scenes too (dragon@lod0.25, ...).
#
#   raybench run configs/lod.yaml && raybench report results/lod
suite: lod
repeats: 7
warmup: 1
build_repeats: 2
timeout_s: 600
reference: oracle
tolerance: none   # this suite measures error: fast modes are measured, never marked wrong
lod_flip_budget: 0.05
scenes:
  - name: dragon
    file: ../../shared/meshes/dragon_res2.ply.gz
    fallback: {generator: blob, triangles: 202520, seed: 2}
    lod: [1.0, 0.5, 0.25, 0.1, 0.05]
  - name: bunny
    file: ../../shared/meshes/bunny.ply
    fallback: {generator: blob, triangles: 69451, seed: 3}
    lod: [1.0, 0.5, 0.25, 0.1, 0.05]
rays:
  primary: {width: 512, height: 512}
  shadow: true
renderers:
  - {name: oracle}
  - {name: kd-cpu, params: {split: sah}}
  - {name: bvh-cpu}
  - {name: embree}
