# Eric Haines' Standard Procedural Databases with their own views, and the SPD generators at
# several size factors (Havran's methodology: one scene family, growing triangle counts), traced
# by every tree renderer against the float64 oracle.
#
# The four NFF files are ../shared/spd's (relative to configs/: a shared/ folder beside the
# repository; elsewhere `--meshes DIR` or RAYBENCH_MESHES=DIR). Each keeps its view: NFF's angle
# spans the outermost ray centres and hither is the eye rays' near plane (scenes/nff.py). Where a
# file is absent a procedural stand-in runs instead (scene_source says which): tetra6 and mount6
# fall back to their generators at size factor 6, teapot12 and gears4 to blobs of their
# triangle counts after triangulation (gears4's 144-vertex concave faces become centroid fans).
#
# Resolution: the runner has one resolution per suite (rays.primary), applied to every scene.
# The SPD files say 512x512, and SPD's test procedure shoots rays at the pixel corners, 513x513
# eye rays spanning the angle: with NFF's angle spanning ray centres that is a 513x513 render,
# so the suite renders 513x513. The generators' scenes keep their edge-to-edge field of view
# (their rays match the other suites'), so tetra-sf6 and tetra6 share every triangle but not
# every ray.
#
# Size factors: tetra 4**sf triangles, mount 2*4**sf; sf 4, 6, 8 span 256x in triangles and keep
# the suite within minutes on two cores. Keys: configs/README.md.
suite: spd
repeats: 3
warmup: 1
build_repeats: 2
timeout_s: 600
reference: oracle
scenes:
  - name: tetra6
    file: ../../shared/spd/tetra6.nff.gz
    fallback: {generator: tetra, params: {sf: 6}}
  - name: mount6
    file: ../../shared/spd/mount6.nff.gz
    fallback: {generator: mount, params: {sf: 6}}
  - name: teapot12
    file: ../../shared/spd/teapot12.nff.gz
    fallback: {generator: blob, triangles: 9408, seed: 12}
  - name: gears4
    file: ../../shared/spd/gears4.nff.gz
    fallback: {generator: blob, triangles: 36866, seed: 4}
  - {name: tetra-sf4, generator: tetra, params: {sf: 4}}
  - {name: tetra-sf6, generator: tetra, params: {sf: 6}}
  - {name: tetra-sf8, generator: tetra, params: {sf: 8}}
  - {name: mount-sf4, generator: mount, params: {sf: 4}}
  - {name: mount-sf6, generator: mount, params: {sf: 6}}
  - {name: mount-sf8, generator: mount, params: {sf: 8}}
rays:
  primary: {width: 513, height: 513}
  shadow: true
renderers:
  - {name: oracle}
  - {name: kd-cpu, params: {split: [median, sah]}}
  - {name: bvh-cpu}
  - {name: opencl-kd}
  - {name: opencl-bvh}
  - {name: embree}
  - {name: mitsuba}
