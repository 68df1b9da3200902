# The paired timing gate's suite (raybench gate --against REV): the structures the project
# builds itself (kd-cpu, opencl-kd) on two scenes at a modest resolution, sized so that base and
# head together take about two minutes on a shared 2-core machine. Embree is the reference only
# because it is the fastest way to make the shared shadow rays; it is not gated.
# repeats: 24 rounds give each side 24 traversal samples (a complete separation has a one-sided
# U-test p of 1/C(48, 24) = 3e-14, far below alpha / tests = 0.01 / 8 for the 4 cells x 2
# metrics). 12 rounds were tried first: they reach significance too, but on a loaded shared
# machine they missed a 1.2x slowdown in about half the runs, 24 did not, and neither raised a
# false alarm (reports/gate/README.md). build_repeats: 8 builds, the first (compilation)
# dropped, leave 7 samples (p down to 1/C(14, 7) = 2.9e-4). settle_s: the pause before each
# call lets the other worker's thread pool go idle. Keys: configs/README.md.
suite: gate
repeats: 24
warmup: 2
build_repeats: 8
settle_s: 0.2
round_warmup: 1
timeout_s: 300
reference: embree
scenes:
  - {name: mount, generator: mount, triangles: 8192, seed: 1}
  - {name: blob-20k, generator: blob, triangles: 20000, seed: 1}
rays:
  primary: {width: 128, height: 128}
  shadow: true
renderers:
  - {name: embree}
  - {name: kd-cpu}
  - {name: opencl-kd}
