"""Two versions of a renderer's kernels, timed in one process by alternating: a kernel change
measured against the version it replaces, on the same rays and the same machine state.

Why a script, not a suite: it alternates two versions of one kernel in one process; a suite runs
one version of each renderer.

    git show HEAD~1:renderers/opencl_kd.cl > /tmp/old.cl
    python benchmarks/bench_kernel_ab.py --renderer opencl-kd --old /tmp/old.cl \
        --sizes 512,1024,2048 --device gpu --json ab.json

    git show HEAD~1:renderers/kd_cpu.py > /tmp/old_kd_cpu.py
    python benchmarks/bench_kernel_ab.py --renderer kd-cpu --old /tmp/old_kd_cpu.py \
        --sizes 512 --reference embree --json ab.json

"new" is the kernel file (OpenCL) or module (numba: kd-cpu, bvh-cpu) the renderer loads (the
checkout's, or the installed package's), "old" the file given. Not collected by pytest; runs
from a plain checkout or with the package installed (the offline GPU machine, see
benchmarks/gpu_timings.sh).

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
- numba renderers: the old module is loaded from its file under a private module name
  (registered in ``sys.modules``, which numba's cache of the parallel launchers needs), so its
  kernels compile and cache apart from the checkout's; it imports the checkout's helpers
  (``renderers._*``), so the comparison is of the module alone. Times are wall times of whole
  ``intersect`` / ``occluded`` calls (there is no kernel event on the CPU), taken in blocks:
  a pause of ``--settle`` seconds, one untimed call, then ``--block`` timed calls, the two
  versions' blocks alternating in order round by round. Call-by-call alternation was rejected
  for the CPU: each call would start with the other version's data in the caches.
  ``--reference`` adds a third renderer (e.g. ``embree``) to the rotation, so each version's
  ratio to it comes from the same minutes; the machine's drift between separate runs moves
  such ratios by more than many kernel changes gain.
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
NUMBA_RENDERERS = {"kd-cpu": ("renderers.kd_cpu", "KdCpu"), "bvh-cpu": ("renderers.bvh_cpu", "BvhCpu")}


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
    ap.add_argument("--renderer", choices=sorted(RENDERERS) + sorted(NUMBA_RENDERERS), default="opencl-kd")
    ap.add_argument("--old", required=True,
                    help="the old version of the renderer's kernel file (OpenCL) or module (numba)")
    ap.add_argument("--mesh", default=None, help="mesh file or scene spec (default: the dragon, res2)")
    ap.add_argument("--sizes", default="512,1024", help="comma-separated square resolutions")
    ap.add_argument("--device", default="auto", help="OpenCL device (auto | gpu | cpu | name)")
    ap.add_argument("--repeats", type=int, default=15,
                    help="timed calls per version and ray kind (numba: rounded up to whole blocks)")
    ap.add_argument("--params", default="{}", help="numba renderers: JSON parameters for both versions")
    ap.add_argument("--reference", default=None,
                    help="numba renderers: a registered renderer timed in the same rotation")
    ap.add_argument("--block", type=int, default=3, help="numba renderers: timed calls per block")
    ap.add_argument("--settle", type=float, default=0.3, help="numba renderers: pause before a block (s)")
    ap.add_argument("--threads", type=int, default=0, help="numba renderers: numba threads (0: default)")
    ap.add_argument("--json", default=None, help="write the rows here")
    args = ap.parse_args(argv)
    if args.renderer in NUMBA_RENDERERS:
        return _numba_ab(args)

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
            # the renderers read their kernel files through renderers._opencl.kernel_source
            real = _opencl.kernel_source
            _opencl.kernel_source = lambda f: old_src if f == mod.KERNEL_FILE else real(f)
            try:
                return super()._program_for(*a, **k)
            finally:
                _opencl.kernel_source = real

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


def _load_old_module(path: Path, mod_name: str):
    """The module at ``path`` under the private name ``_ab_old_<module>`` (module docstring)."""
    import importlib.util

    name = "_ab_old_" + mod_name.rsplit(".", 1)[-1]
    spec = importlib.util.spec_from_file_location(name, path)
    old = importlib.util.module_from_spec(spec)
    sys.modules[name] = old
    try:
        spec.loader.exec_module(old)
    except Exception as exc:  # noqa: BLE001 - any failure of the old file is the user's to fix
        sys.modules.pop(name, None)
        raise SystemExit(f"bench_kernel_ab: {path} does not load as {mod_name} "
                         f"({type(exc).__name__}: {exc}); give a version of that module") from None
    return old


def _numba_ab(args) -> int:
    import time

    import numba

    from harness import registry
    from harness.pipeline import primary_rays, shadow_rays
    from scenes.library import from_spec

    mod_name, cls_name = NUMBA_RENDERERS[args.renderer]
    mod = importlib.import_module(mod_name)
    old_path = Path(args.old)
    if not old_path.is_file():
        raise SystemExit(f"bench_kernel_ab: {old_path} not found; give the old version of {mod.__file__}")
    if old_path.read_text() == Path(mod.__file__).read_text():
        raise SystemExit(f"bench_kernel_ab: {old_path} is the same as {mod.__file__}: nothing to compare")
    old_mod = _load_old_module(old_path, mod_name)
    if not hasattr(old_mod, cls_name):
        raise SystemExit(f"bench_kernel_ab: {old_path} defines no {cls_name}; give a version of {mod.__file__}")
    params = json.loads(args.params)
    if args.threads:
        numba.set_num_threads(args.threads)
    scene = from_spec(args.mesh or _default_mesh())
    versions = {"old": getattr(old_mod, cls_name)(**params), "new": getattr(mod, cls_name)(**params)}
    if args.reference:
        versions[args.reference] = registry.create(args.reference)
    for r in versions.values():
        r.build(scene)
    out = {"renderer": args.renderer, "scene": scene.name, "triangles": int(scene.n_triangles),
           "params": params, "reference": args.reference, "threads": numba.get_num_threads(),
           "block": args.block, "settle_s": args.settle, "rows": []}
    print(f"## {args.renderer}: {old_path} (old) against {mod.__file__} (new), {scene.name}, "
          f"{out['threads']} numba threads" + (f", {args.reference} beside them" if args.reference else ""))
    rounds = max(1, -(-args.repeats // args.block))
    for n in (int(x) for x in args.sizes.split(",")):
        rays = primary_rays(scene.camera.with_resolution(n, n))
        hits = versions["new"].intersect(rays)
        _same_answers(versions["old"].intersect(rays), hits, f"{n}² camera rays")
        sh = shadow_rays(scene, rays, hits).batch
        if not np.array_equal(np.asarray(versions["old"].occluded(sh)), np.asarray(versions["new"].occluded(sh))):
            raise SystemExit(f"bench_kernel_ab: old and new kernels disagree on {n}² shadow rays")
        row = {"size": n, "camera_rays": len(rays), "shadow_rays": len(sh)}
        for kind, call in (("camera", lambda r: r.intersect(rays)), ("shadow", lambda r: r.occluded(sh))):
            ts = {k: [] for k in versions}
            order = list(versions)
            for i in range(rounds):
                for k in (order if i % 2 == 0 else order[::-1]):
                    time.sleep(args.settle)
                    call(versions[k])
                    for _ in range(args.block):
                        t0 = time.perf_counter()
                        call(versions[k])
                        ts[k].append(time.perf_counter() - t0)
            m = {k: statistics.median(v) for k, v in ts.items()}
            for k, v in m.items():
                row[f"{k}_{kind}_ms"] = v * 1e3
            row[f"{kind}_new_over_old_speed"] = m["old"] / m["new"]
            line = (f"{n}² {kind} ({len(rays) if kind == 'camera' else len(sh)} rays): {m['old'] * 1e3:.3f} -> "
                    f"{m['new'] * 1e3:.3f} ms ({row[f'{kind}_new_over_old_speed']:.3f}x)")
            if args.reference:
                ref = m[args.reference]
                row[f"{kind}_old_over_reference"] = ref / m["old"]
                row[f"{kind}_new_over_reference"] = ref / m["new"]
                line += (f"; {args.reference} {ref * 1e3:.3f} ms: old / it {ref / m['old']:.3f}, "
                         f"new / it {ref / m['new']:.3f}")
            print(line)
        out["rows"].append(row)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
