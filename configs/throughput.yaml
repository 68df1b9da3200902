# Traversal throughput on the dragon (202,520 triangles) at 512², primary rays only: kd-cpu's
# packets against its single rays, against Embree and against Mitsuba (Embree's BVH inside
# Dr.Jit), measured in interleaved rounds so the ratios of one run share the machine's drift.
# The structures' own speed is traverse_mrays_per_s (rays already in each renderer's memory);
# mrays_per_s is end to end. Benchmarks/bench_kd.py throughput --with-embree measures the same
# ratios outside the runner, on rays made once in Dr.Jit arrays, as a cross-check.
#
#   raybench run configs/throughput.yaml && raybench report results/throughput
suite: throughput
repeats: 15
warmup: 1
build_repeats: 2
timeout_s: 600
settle_s: 0.3
reference: oracle
scenes:
  - name: dragon
    file: ../../shared/meshes/dragon_res2.ply.gz
    fallback: {generator: blob, triangles: 202520, seed: 2}
rays:
  primary: {width: 512, height: 512}
  shadow: false
renderers:
  - {name: oracle}
  - {name: kd-cpu, params: {split: sah}}
  - {name: kd-cpu, params: {split: sah, packets: false}, label: kd-cpu-1ray}
  - {name: embree}
  - {name: mitsuba, params: {variant: llvm_ad_rgb}}
  - {name: opencl-kd, params: {device: cpu}}
