# raybench's CPU speed targets as a suite: the ratios the BVH and pipeline work set out to reach,
# judged over several runs (each a fresh set of processes) by `raybench targets`.
#
#   raybench run configs/targets.yaml --runs 5 -o results/targets && raybench targets results/targets
#
# Camera and shadow rays of the dragon at 512² (host clock on every side: the CPU renderers and
# Mitsuba llvm_ad_rgb all time their calls by the host), and the builds of a 10⁶-triangle blob.
# Embree is the reference (fast, and the anchor of the shadow-ray targets); Mitsuba traces the
# dragon only. "best bvh-cpu" of the earlier script runs is width 2 (its packet kernels); the
# Cornell box's pipeline target (≤ 1 at 500²) needs another resolution and is not in this suite.
suite: targets
repeats: 7
warmup: 1
build_repeats: 3
timeout_s: 900
reference: embree
scenes:
  - name: dragon
    file: ../../shared/meshes/dragon_res2.ply.gz
    fallback: {generator: blob, triangles: 202520, seed: 2}
  - {name: blob-1m, generator: blob, triangles: 1000000, seed: 1}
rays:
  primary: {width: 512, height: 512}
  shadow: true
renderers:
  - {name: embree}
  - {name: kd-cpu, params: {split: sah}}
  - {name: bvh-cpu, params: {width: 2}}
  - {name: mitsuba, params: {variant: llvm_ad_rgb}, scenes: [dragon]}
targets:
  - name: bvh_over_kd
    what: bvh-cpu (width 2) / kd-cpu SAH, dragon camera rays
    metric: traverse_intersect_mrays_per_s
    numerator: {renderer: bvh-cpu, scene: dragon}
    denominator: {renderer: kd-cpu, scene: dragon}
    at_least: 1.0
  - name: bvh_over_mitsuba
    what: bvh-cpu (width 2) / Mitsuba llvm_ad_rgb, dragon camera rays, resident
    metric: traverse_intersect_mrays_per_s
    numerator: {renderer: bvh-cpu, scene: dragon}
    denominator: {renderer: mitsuba, scene: dragon}
    at_least: 1.0
  - name: kd_over_embree
    what: kd-cpu SAH / Embree, dragon shadow rays
    metric: traverse_occluded_mrays_per_s
    numerator: {renderer: kd-cpu, scene: dragon}
    denominator: {renderer: embree, scene: dragon}
    at_least: 0.8
  - name: bvh_over_embree
    what: bvh-cpu (width 2) / Embree, dragon shadow rays
    metric: traverse_occluded_mrays_per_s
    numerator: {renderer: bvh-cpu, scene: dragon}
    denominator: {renderer: embree, scene: dragon}
    at_least: 0.8
  - name: build_speedup_w2
    what: SAH KD build / bvh-cpu width-2 build, 10⁶ triangles
    metric: build_s
    numerator: {renderer: kd-cpu, scene: blob-1m}
    denominator: {renderer: bvh-cpu, scene: blob-1m}
    at_least: 3.0
  - name: pipeline_share
    what: shared pipeline (shadow rays + shading) / kd-cpu SAH traversal, dragon
    numerator: {renderer: kd-cpu, scene: dragon, metric: pipeline_s}
    denominator: {renderer: kd-cpu, scene: dragon, metric: traverse_s}
    at_most: 0.25
