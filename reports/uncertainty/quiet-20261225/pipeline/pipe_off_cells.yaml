suite: pipe-off-cells
measure: cells
repeats: 7
warmup: 1
reference: embree
scenes:
  - {name: dragon, file: /work/shared/meshes/dragon_res2.ply.gz}
rays:
  primary: {width: 512, height: 512}
  shadow: false
renderers:
  - {name: embree}
  - {name: kd-cpu, params: {split: sah}}
  - {name: mitsuba, params: {variant: llvm_ad_rgb}}
