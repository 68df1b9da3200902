# Hard-case suite: every renderer on every case of scenes/hardcases.py.
#
# Each scene is `generator: "hardcase:NAME"`: the cell takes the case's scene AND its ray set
# (scenes.hardcases.rays_for) instead of camera rays, so the agreement columns (false_miss =
# leak rate, false_hit, nan_count, t_rel_*) are the hard-case table against the float64 oracle.
# The image (camera view of the case scene, 64x64) is rendered as usual.
#
# Each hard-case cell also stores the case's closed-form checks (closed_leak, closed_false_hit,
# t_exact_rel_max, t_ideal_rel_p50/p99) and, for the shadow cases, the shadow-acne and leak rates
# of both offset methods (acne_scale_aware, leak_epsilon, ...; harness.run.hardcases). The
# tables, from the store alone:
#     python -m harness.hardcases_report --store results/hardcases
# or run and tabulate in one go (a subset: --renderer naive --case edges_cube).
suite: hardcases
repeats: 1
warmup: 1
timeout_s: 300
reference: oracle
tolerance: none   # this suite measures error: fast modes are measured, never marked wrong
rays:
  primary: {width: 64, height: 64}
  shadow: true
  offset: scale-aware
scenes:
  - {name: edges_cube, generator: "hardcase:edges_cube"}   # case 1
  - {name: edges_sphere, generator: "hardcase:edges_sphere"}   # case 1
  - {name: needle_fan, generator: "hardcase:needle_fan"}   # case 1
  - {name: axis_aligned, generator: "hardcase:axis_aligned"}   # case 2
  - {name: grazing, generator: "hardcase:grazing"}   # case 3
  - {name: split_plane, generator: "hardcase:split_plane"}   # case 4
  - {name: flat, generator: "hardcase:flat"}   # case 4
  - {name: duplicates, generator: "hardcase:duplicates"}   # case 4
  - {name: degenerate, generator: "hardcase:degenerate"}   # case 5
  - {name: sphere_t0_s1, generator: "hardcase:sphere_t0_s1"}   # case 6
  - {name: sphere_t1e3, generator: "hardcase:sphere_t1e3"}   # case 6
  - {name: sphere_t1e5, generator: "hardcase:sphere_t1e5"}   # case 6
  - {name: sphere_t1e7, generator: "hardcase:sphere_t1e7"}   # case 6
  - {name: sphere_s1e-6, generator: "hardcase:sphere_s1e-6"}   # case 6
  - {name: sphere_s1e6, generator: "hardcase:sphere_s1e6"}   # case 6
  - {name: shadow_unit, generator: "hardcase:shadow_unit"}   # case 7
  - {name: shadow_t1e3, generator: "hardcase:shadow_t1e3"}   # case 7
  - {name: shadow_t5e3, generator: "hardcase:shadow_t5e3"}   # case 7
  - {name: shadow_t1e4, generator: "hardcase:shadow_t1e4"}   # case 7
  - {name: shadow_s1e-4, generator: "hardcase:shadow_s1e-4"}   # case 7
  - {name: shadow_s1e3, generator: "hardcase:shadow_s1e3"}   # case 7
  - {name: inside_windows, generator: "hardcase:inside_windows"}   # case 8
renderers:
  - {name: oracle}
  - {name: naive}
  - {name: naive, params: {robust: true}, label: naive-robust}
  - {name: kd-cpu, label: kd-cpu-sah}
  - {name: kd-cpu, params: {split: median}, label: kd-cpu-median}
  - {name: kd-cpu, params: {robust: true}, label: kd-cpu-robust}
  - {name: embree}
  - {name: embree, params: {robust: false}, label: embree-fast}
  - {name: mitsuba}
  - {name: mitsuba, params: {robust: true}, label: mitsuba-robust}
  - {name: opencl}
  - {name: opencl, params: {robust: true}, label: opencl-robust}
  - {name: opencl-kd}
  - {name: opencl-kd, params: {robust: true}, label: opencl-kd-robust}
  - {name: bvh-cpu}
  - {name: bvh-cpu, params: {width: 8}, label: bvh-cpu-w8}
  - {name: bvh-cpu, params: {robust: true}, label: bvh-cpu-robust}
  - {name: opencl-bvh}
  - {name: opencl-bvh, params: {robust: true}, label: opencl-bvh-robust}
