"""Two versions of an OpenCL renderer's kernel file, timed in one process by alternating calls:
a kernel change measured against the version it replaces, on the same rays and device.

    git show HEAD~1:renderers/opencl_kd.cl > /tmp/old.cl
    python benchmarks/bench_kernel_ab.py --renderer opencl-kd --old /tmp/old.cl \
        --sizes 512,1024,2048 --device gpu --json ab.json

"new" is the kernel file the renderer module loads (the checkout's, or the installed
package's), "old" the file given. Not collected by pytest; runs from a plain checkout or
with the package installed (the offline GPU machine, see benchmarks/gpu_timings.sh).

Choices and reasons:
- Both versions in one process and one OpenCL context: programs are cached per source hash
  (renderers/_opencl.py), so the "old" renderer is a subclass whose program lookup sees the
  old text in place of the kernel file, while every other file (the shared triangle test)
  is the one both load. Nothing is written to disk, so tests or runs beside it are not
  disturbed. Separate processes, one after the other, would add the device's drift between
  them to the difference.
- Timing: the profiling-event kernel time (``last_timing["kernel_s"]``) of ``intersect`` on
  camera rays and of ``occluded`` on their shadow rays (``harness.pipeline.shadow_rays``),
  old and new alternating call by call, ``--repeats`` each; medians. Transfers are left out:
  they are the same code for both versions.
- Agreement: both versions must return the same hits (t, prim, u, v bit for bit) and the same
  occlusion answers, else the script stops: a speed-up with different answers is no speed-up.
"""
from __future__ import annotations

import argparse
import importlib
import json
import statistics
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))

RENDERERS = {"opencl-kd": ("renderers.opencl_kd", "OpenCLKd"), "opencl-bvh": ("renderers.opencl_bvh", "OpenCLBvh")}


def _default_mesh() -> str:
    for p in (ROOT / ".gpu" / "dragon_res2.ply.gz", ROOT.parent / "shared" / "meshes" / "dragon_res2.ply.gz"):
        if p.exists():
            return str(p)
    return "blob:200000"


def _same_answers(a, b, what: str) -> None:
    for f in ("t", "prim", "u", "v"):
        if not np.array_equal(getattr(a, f), getattr(b, f)):
            raise SystemExit(f"bench_kernel_ab: old and new kernels disagree on {f} of {what}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--renderer", choices=sorted(RENDERERS), default="opencl-kd")
    ap.add_argument("--old", required=True, help="the old version of the renderer's kernel file")
    ap.add_argument("--mesh", default=None, help="mesh file or scene spec (default: the dragon, res2)")
    ap.add_argument("--sizes", default="512,1024", help="comma-separated square resolutions")
    ap.add_argument("--device", default="auto", help="OpenCL device (auto | gpu | cpu | name)")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--json", default=None, help="write the rows here")
    args = ap.parse_args(argv)

    from harness.pipeline import primary_rays, shadow_rays
    from renderers import _opencl
    from scenes.library import from_spec

    mod_name, cls_name = RENDERERS[args.renderer]
    mod = importlib.import_module(mod_name)
    cls = getattr(mod, cls_name)
    kfile = Path(mod.__file__).parent / mod.KERNEL_FILE
    old_src = Path(args.old).read_text()
    if _opencl.kernel_source(mod.KERNEL_FILE) == old_src:
        raise SystemExit(f"bench_kernel_ab: {args.old} is the same as {kfile}: nothing to compare")

    class Old(cls):
        def _program_for(self, *a, **k):
            real = mod.kernel_source
            mod.kernel_source = lambda f: old_src if f == mod.KERNEL_FILE else real(f)
            try:
                return super()._program_for(*a, **k)
            finally:
                mod.kernel_source = real

    scene = from_spec(args.mesh or _default_mesh())
    warm = primary_rays(scene.camera.with_resolution(32, 32))

    def make(kind):
        r = kind(device=args.device)
        r.build(scene)
        r.occluded(shadow_rays(scene, warm, r.intersect(warm)).batch)  # compiles both kernels
        return r

    old, new = make(Old), make(cls)
    out = {"renderer": args.renderer, "scene": scene.name, "triangles": int(scene.n_triangles),
           "device": new._dev.name.strip(),
           "repeats": args.repeats, "rows": []}
    print(f"## {args.renderer}: {kfile.name} old ({args.old}) against new, {scene.name}, {out['device']}")
    for n in (int(s) for s in args.sizes.split(",")):
        rays = primary_rays(scene.camera.with_resolution(n, n))
        hits = new.intersect(rays)
        _same_answers(old.intersect(rays), hits, f"{n}² camera rays")
        sh = shadow_rays(scene, rays, hits).batch
        if not np.array_equal(np.asarray(old.occluded(sh)), np.asarray(new.occluded(sh))):
            raise SystemExit(f"bench_kernel_ab: old and new kernels disagree on {n}² shadow rays")
        ts = {k: [] for k in ("old camera", "new camera", "old shadow", "new shadow")}
        for _ in range(args.repeats):
            for label, r in (("old", old), ("new", new)):
                r.intersect(rays)
                ts[f"{label} camera"].append(r.last_timing["kernel_s"])
                r.occluded(sh)
                ts[f"{label} shadow"].append(r.last_timing["kernel_s"])
        m = {k: statistics.median(v) for k, v in ts.items()}
        row = {"size": n, "camera_rays": len(rays), "shadow_rays": len(sh),
               **{k.replace(" ", "_") + "_ms": v * 1e3 for k, v in m.items()},
               "camera_new_over_old_speed": m["old camera"] / m["new camera"],
               "shadow_new_over_old_speed": m["old shadow"] / m["new shadow"]}
        out["rows"].append(row)
        print(f"{n}²: camera {m['old camera'] * 1e3:.3f} -> {m['new camera'] * 1e3:.3f} ms "
              f"({row['camera_new_over_old_speed']:.3f}x), shadow ({len(sh)} rays) "
              f"{m['old shadow'] * 1e3:.3f} -> {m['new shadow'] * 1e3:.3f} ms ({row['shadow_new_over_old_speed']:.3f}x)")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
