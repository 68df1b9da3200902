# Speed against error where the trade-off lives: the four real meshes, traced with the camera's
# rays and four ray sets (harness.run.raysets: rays through vertices and shared edges, grazing
# rays, diffuse-bounce rays), by every tree renderer in its fast and its robust mode. The report
# plots traversal Mrays/s against closest-hit mismatch (rays whose closest hit differs from the
# oracle's beyond a tie) per scene and ray set with the Pareto front, and tabulates what
# robustness costs (slowdown) and buys (leaks removed: rays that went through the surface).
# Brute force (naive, opencl) is left out: on 10^5 triangles one cell would take minutes.
#
#   raybench run configs/fronts.yaml --scene dragon && raybench report results/fronts -o reports/fronts
suite: fronts
repeats: 5
warmup: 1
build_repeats: 1
timeout_s: 900
settle_s: 0.2
reference: oracle
tolerance: none   # this suite measures error: fast modes are measured, never marked wrong
scenes:
  - name: dragon
    file: ../../shared/meshes/dragon_res2.ply.gz
    fallback: {generator: blob, triangles: 202520, seed: 2}
  - name: bunny
    file: ../../shared/meshes/bunny.ply
    fallback: {generator: blob, triangles: 69451, seed: 3}
  - name: armadillo
    file: ../../shared/meshes/armadillo_86k.obj.gz
    fallback: {generator: blob, triangles: 86482, seed: 4}
  - name: lucy
    file: ../../shared/meshes/lucy_100k.ply
    fallback: {generator: blob, triangles: 99970, seed: 5}
rays:
  primary: {width: 256, height: 256}
  shadow: true
  sets:
    - {kind: edges, count: 20000, seed: 1}
    - {kind: vertices, count: 20000, seed: 1}
    - {kind: grazing, count: 20000, seed: 1}
    - {kind: random, count: 262144, seed: 1}
renderers:
  - {name: oracle}
  - {name: kd-cpu, params: {split: sah, robust: [false, true]}}
  - {name: bvh-cpu, params: {robust: [false, true]}}
  - {name: embree, params: {robust: [false, true]}}
  - {name: mitsuba, params: {variant: llvm_ad_rgb, robust: [false, true]}}
  - {name: opencl-kd, params: {device: cpu, robust: [false, true]}}
  - {name: opencl-bvh, params: {robust: [false, true]}}
