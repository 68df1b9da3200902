"""Throughput and edge/vertex agreement of the reference renderers: ``embree`` (1 thread and all
threads), ``mitsuba`` (llvm, or any variant) and ``kd-cpu`` when present, on one mesh.

Why a script, not a suite: it sets the references' thread counts inside one process (one thread
and all), which a suite's cells do not vary.

    .venv/bin/python benchmarks/bench_references.py \
        --mesh ../shared/meshes/dragon_res2.ply.gz --size 512 --repeats 5

What it measures
- Mrays/s of ``intersect`` (closest hit) and of ``occluded`` (any hit, on the pipeline's shadow
  rays of the same image) for size x size primary rays from the mesh's default camera
  (``scenes.loaders.load_mesh``: bounding sphere, 45° fov). One warm-up call, then the median of
  ``--repeats`` timed calls; build time and Mitsuba's compile time (``BuildInfo.compile_s``) are
  printed separately.
- Agreement with the float64 watertight ``oracle`` (``harness.analyze.metrics.ray_agreement``) on
  (a) the primary rays; (b) "vertex" rays, eye -> a sample of mesh vertices, and "edge" rays,
  eye -> midpoints of shared edges (``--edge-rays`` each, seeded); the false-miss and
  prim-mismatch rates there are the "mismatch at edges/vertices" figures; (c) the closed
  hard cases ``edges_cube``, ``edges_sphere``, ``needle_fan`` from ``scenes.hardcases``, rays
  from inside aimed at shared edges/vertices, where any miss is a leak.
- ``--renderers`` picks rows (default: embree-1, embree-all, mitsuba, kd-cpu; also embree-fast =
  embree robust=False on all threads, mitsuba-robust = embree_use_robust_intersections);
  ``--variant`` the Mitsuba variant; ``--json PATH`` writes all rows. ``--mesh`` also takes an
  ``.npz`` with ``vertices`` and ``faces`` (for machines without trimesh).

Renderer classes are imported directly (a benchmark, not the harness); a renderer whose
module or backend is missing is reported as skipped with the reason.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from harness.contract import RayBatch  # noqa: E402
from harness.analyze.metrics import occlusion_agreement, ray_agreement  # noqa: E402
from harness.pipeline import primary_rays, shadow_rays  # noqa: E402

DEFAULT_MESH = ROOT.parent / "shared" / "meshes" / "dragon_res2.ply.gz"
ROWS = ("embree-1", "embree-all", "mitsuba", "kd-cpu")
EXTRA_ROWS = ("embree-fast", "mitsuba-robust")


def make(row: str, variant: str):
    """(label, renderer instance) for a row name; ImportError/UserError when unavailable."""
    if row == "embree-1":
        from renderers.embree import Embree
        return "embree threads=1", Embree(threads=1)
    if row == "embree-all":
        from renderers.embree import Embree
        return f"embree threads={os.cpu_count()}", Embree(threads=0)
    if row == "embree-fast":
        from renderers.embree import Embree
        return f"embree robust=False threads={os.cpu_count()}", Embree(threads=0, robust=False)
    if row in ("mitsuba", "mitsuba-robust"):
        from renderers.mitsuba import Mitsuba
        m = Mitsuba(variant=variant, robust=row == "mitsuba-robust")
        return f"mitsuba {m.variant}{' robust' if row == 'mitsuba-robust' else ''}", m
    if row == "kd-cpu":
        from renderers.kd_cpu import KdCpu
        return "kd-cpu (defaults)", KdCpu()
    if row == "oracle":
        from renderers.oracle import Oracle
        return "oracle", Oracle()
    raise SystemExit(f"--renderers: unknown row {row!r} (known: {', '.join(ROWS + EXTRA_ROWS)})")


def timed(fn, repeats: int):
    fn()  # warm-up: JIT kernels, thread pool, allocation caches
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, statistics.median(times), min(times)


def edge_vertex_rays(scene, n: int, seed: int = 12345) -> dict[str, RayBatch]:
    """Rays from the camera eye exactly at mesh vertices and at midpoints of shared edges."""
    rng = np.random.default_rng(seed)
    eye = scene.camera.eye.astype(np.float32)
    used = np.unique(scene.faces.reshape(-1))
    verts = scene.vertices[rng.choice(used, min(n, len(used)), replace=False)].astype(np.float64)
    e = np.concatenate([scene.faces[:, [0, 1]], scene.faces[:, [1, 2]], scene.faces[:, [2, 0]]])
    e = np.sort(e, axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    shared = uniq[counts == 2]
    pick = shared[rng.choice(len(shared), min(n, len(shared)), replace=False)]
    mids = (scene.vertices[pick[:, 0]].astype(np.float64) + scene.vertices[pick[:, 1]]) / 2
    out = {}
    for name, tg in (("vertex", verts), ("edge", mids)):
        out[name] = RayBatch.make(np.broadcast_to(eye, tg.shape), tg - eye.astype(np.float64))
    return out


def hard_cases():
    try:
        from scenes import hardcases
    except ImportError:
        return []
    cases = []
    for name in ("edges_cube", "edges_sphere", "needle_fan"):
        if name in hardcases.HARD_CASES:
            cases.append(hardcases.get_case(name))
    return cases


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", type=Path, default=DEFAULT_MESH)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--renderers", default=",".join(ROWS))
    ap.add_argument("--variant", default="llvm_ad_rgb", help="mitsuba variant (llvm_ad_rgb, cuda_ad_rgb, auto)")
    ap.add_argument("--edge-rays", type=int, default=20000)
    ap.add_argument("--no-oracle", action="store_true", help="skip every agreement figure")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)

    from scenes.loaders import load_mesh, mesh_scene

    if not args.mesh.exists():
        raise SystemExit(f"{args.mesh}: not found; pass --mesh PATH (e.g. ../shared/meshes/dragon_res2.ply.gz)")
    if args.mesh.suffix == ".npz":
        # vertices + faces saved from load_mesh (for machines without trimesh): same default
        # camera and light as load_mesh gives, through the same mesh_scene.
        data = np.load(args.mesh)
        scene = mesh_scene(args.mesh.stem, data["vertices"], data["faces"])
    else:
        scene = load_mesh(args.mesh)
    scene = scene.replace(camera=scene.camera.with_resolution(args.size, args.size))
    rays = primary_rays(scene.camera)
    print(f"# {args.mesh.name}: {scene.n_triangles} triangles, {len(rays)} primary rays "
          f"({args.size}x{args.size}), {os.cpu_count()} cores, {platform.processor() or platform.machine()}")

    ref = None
    if not args.no_oracle:
        try:
            _, oracle = make("oracle", args.variant)
            oracle.build(scene)
            t0 = time.perf_counter()
            ref = oracle.intersect(rays)
            print(f"# oracle: primary reference in {time.perf_counter() - t0:.1f} s")
        except ImportError as exc:
            print(f"# oracle unavailable ({exc}): no agreement figures")
    shadows = shadow_rays(scene, rays, ref) if ref is not None else None
    ev = edge_vertex_rays(scene, args.edge_rays) if ref is not None else {}
    ev_ref = {k: oracle.intersect(r) for k, r in ev.items()} if ref is not None else {}
    shadow_ref = oracle.occluded(shadows.batch) if shadows is not None else None
    cases = hard_cases() if ref is not None else []
    case_ref = {}
    for case in cases:
        o = make("oracle", args.variant)[1]
        o.build(case.scene)
        case_ref[case.name] = o.intersect(RayBatch(*case.rays))

    rows = []
    for row in [r.strip() for r in args.renderers.split(",") if r.strip()]:
        try:
            label, r = make(row, args.variant)
        except Exception as exc:  # noqa: BLE001 - a missing backend is a skipped row
            print(f"{row:<22} skipped: {type(exc).__name__}: {exc}")
            rows.append({"row": row, "status": "skipped", "error": str(exc)})
            continue
        info = r.build(scene)
        hits, t_med, t_min = timed(lambda: r.intersect(rays), args.repeats)
        rec = {"row": row, "label": label, "status": "ok", "triangles": scene.n_triangles,
               "rays": len(rays), "build_s": info.build_s, "compile_s": info.compile_s,
               "intersect_s": t_med, "intersect_min_s": t_min,
               "mrays_per_s": len(rays) / t_med / 1e6, "extra": info.extra}
        if shadows is not None and len(shadows):
            occ, o_med, _ = timed(lambda: r.occluded(shadows.batch), args.repeats)
            rec.update(shadow_rays=len(shadows), occluded_s=o_med,
                       occluded_mrays_per_s=len(shadows) / o_med / 1e6,
                       occ_mismatch=occlusion_agreement(shadow_ref, occ)["occ_mismatch"])
        if ref is not None:
            rec["primary"] = ray_agreement(scene, rays, ref, hits)
            for k, rb in ev.items():
                rec[k] = ray_agreement(scene, rb, ev_ref[k], r.intersect(rb))
        for case in cases:
            r2 = make(row, args.variant)[1]
            r2.build(case.scene)
            cr = RayBatch(*case.rays)
            h = r2.intersect(cr)
            leaks = case.expect["must_hit"] & ~h.hit
            agree = ray_agreement(case.scene, cr, case_ref[case.name], h)
            rec[f"case_{case.name}"] = {"rays": len(cr), "leaks": int(leaks.sum()),
                                        "false_miss": agree["false_miss"],
                                        "prim_mismatch": agree["prim_mismatch"]}
            r2.close()
        r.close()
        rows.append(rec)
        line = (f"{label:<22} intersect {rec['mrays_per_s']:7.2f} Mrays/s ({t_med * 1e3:7.1f} ms)  "
                f"build {info.build_s:6.3f} s")
        if info.compile_s:
            line += f"  compile {info.compile_s:5.2f} s"
        if "occluded_s" in rec:
            line += f"  occluded {rec['occluded_mrays_per_s']:7.2f} Mrays/s (occ_mismatch {rec['occ_mismatch']:.2e})"
        print(line)
        if ref is not None:
            p = rec["primary"]
            print(f"{'':<22} primary vs oracle: hit_mismatch {p['hit_mismatch']:.2e} "
                  f"prim_mismatch {p['prim_mismatch']:.2e} (ties {p['prim_tie']:.2e}) "
                  f"t_rel_max {p['t_rel_max']:.1e}")
            for k in ev:
                a = rec[k]
                print(f"{'':<22} {k} rays ({a['n_rays']}): false_miss {a['false_miss']:.2e} "
                      f"false_hit {a['false_hit']:.2e} prim_mismatch {a['prim_mismatch']:.2e} "
                      f"(ties {a['prim_tie']:.2e})")
            for case in cases:
                c = rec[f"case_{case.name}"]
                print(f"{'':<22} {case.name} ({c['rays']} rays from inside): leaks {c['leaks']} "
                      f"({c['leaks'] / c['rays']:.2e}), prim_mismatch {c['prim_mismatch']:.2e}")
        sys.stdout.flush()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"mesh": str(args.mesh), "size": args.size, "rows": rows},
                                        indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
