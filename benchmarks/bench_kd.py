"""kd-cpu benchmarks: throughput against Mitsuba (Embree inside), speedup over
``naive``, SAH build time scaling, and the paper's Table 1 depth sweep with the median split.

Why a script, not a suite: it sweeps thread counts inside one process and times Mitsuba's ray_test
with native threads beside kd-cpu; the depth sweep is configs/paper.yaml's.

    python benchmarks/bench_kd.py throughput [--mesh ../shared/meshes/dragon_res2.ply.gz]
    python benchmarks/bench_kd.py naive      [--mesh ...] [--naive-rays 1024]
    python benchmarks/bench_kd.py build      [--sizes 10000,30000,100000,300000,1000000]
    python benchmarks/bench_kd.py depth      [--size 128]
    python benchmarks/bench_kd.py all --json results.json

Not collected by pytest (testpaths is tests/). Imports renderer classes directly, so it runs from
a plain checkout with PYTHONPATH=<repo root>.

The suites measure the same quantities through the runner and the store: configs/throughput.yaml
(traversal throughput, packets against single rays, Embree, Mitsuba), configs/scaling.yaml
(build time against triangle count) and configs/paper.yaml (the depth sweep). This script stays
for what a suite cannot express: Mitsuba on the same rays reordered into tiles (a suite gives
every renderer the same rays in the same order), depth sweeps in single-thread CPU seconds, and
a Mitsuba figure on rays made once in Dr.Jit arrays outside the renderer, which cross-checks the
suite's split of traversal from transfer.

Choices and reasons:
- Rays: ``harness.pipeline.primary_rays`` of the scene's default camera (bounding sphere, 45°
  fov), 512×512 unless said otherwise; every renderer traces the same rays.
- Timing: a warm-up call first (numba/Dr.Jit compilation excluded), then rounds of short blocks:
  each renderer in turn gets a ``--settle`` pause, one untimed call and ``--repeats``/3 timed
  calls, three rounds, so that load from other processes on this shared 2-core machine hits
  all renderers alike. Not call-by-call alternation: each thread pool spins after its parallel
  region and slowed the other renderer's next call by 1.5-1.8x (see bench_throughput). Median
  and best are printed; ratios use medians.
- kd-cpu runs with its defaults (16-ray packets in ``intersect``, 4×4 pixel tiles since camera
  rays carry their image width); ``--with-single`` adds the single-ray path (``packets=False``)
  to the same rounds, for the packets' speedup. ``--with-orders`` adds kd-cpu on the same rays
  without the width hint (16×1 packets) and Mitsuba on the rays reordered into 4×4 tiles: the
  ratio is then taken against the faster of Mitsuba's two orders, so the tiles' coherence is
  not a gift to kd-cpu alone.
- Mitsuba is measured raw: ``scene.ray_intersect_preliminary`` on Dr.Jit arrays made once,
  ``dr.eval`` of t and prim index then ``dr.sync_thread()`` (LLVM kernels run asynchronously;
  without the sync the timing is of the launch only), variant llvm_ad_rgb (all cores).
- ``naive`` is brute force (O(rays × triangles)): it traces an evenly strided subset of the rays
  and its per-ray time is extrapolated to the full image. Its per-ray cost does not depend on
  which rays are picked (every ray tests every triangle), so the extrapolation is fair; the
  output says it is one.
- Build scaling uses the ``blob`` generator (a displaced sphere, any size) and fits the slope of
  log(build_s) against log(N): ~1 for O(N log N) at these sizes, 2 for O(N^2). Wall and process
  CPU seconds are both given (CPU is robust to other processes' load; wall includes the
  parallel subtree build).
- Depth sweep: the paper's Table 1 timed whole renders; here one render = ``intersect`` of the
  primary rays + ``occluded`` of the shadow rays (harness.pipeline.shadow_rays), at ``--size``²
  pixels (128 by default: depth 1 is nearly brute force), plus the build time separately.
  Timed on one thread in process CPU seconds (best of ``--depth-repeats``), because wall time on
  this shared machine jitters by more than the differences being measured.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from harness.contract import RayBatch  # noqa: E402
from harness.pipeline import primary_rays, shadow_rays  # noqa: E402
from renderers._kdtree import build_kdtree  # noqa: E402
from renderers.kd_cpu import KdCpu  # noqa: E402
from scenes.library import from_spec  # noqa: E402

MESHES = ROOT.parent / "shared" / "meshes"


def scene_or_blob(path: Path, blob_triangles: int):
    if path.exists():
        return from_spec(str(path))
    print(f"# {path} missing: using blob:{blob_triangles} instead")
    return from_spec(f"blob:{blob_triangles}")


def timed(fn, repeats):
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


# --------------------------------------------------------------------------- throughput


def mitsuba_tracer(scene, rays, variant="llvm_ad_rgb", outputs="t,prim"):
    """A callable that traces ``rays`` with Mitsuba (rays made on the device once, so each call
    times the trace alone), and a description; or (None, reason).

    ``outputs``: "t,prim" evaluates the distance and triangle id only (the lightest trace);
    "hits" evaluates what the mitsuba renderer's ``intersect_prepared`` does (t, prim_index,
    prim_uv and is_valid(), on rays whose maxt is set), i.e. the contract's whole hit record,
    as the OpenCL kernels write it. Also used by benchmarks/bench_opencl.py with
    ``variant="cuda_ad_rgb"``."""
    try:
        # the renderer's own import: libLLVM located, Dr.Jit's kernel cache under raybench's
        # cache folder (DRJIT_CACHE_DIR is read once, at drjit's import), variant selected
        from renderers.mitsuba import import_mitsuba

        dr, mi = import_mitsuba(variant)
    except Exception as exc:  # noqa: BLE001 - report why Mitsuba is absent, keep benchmarking
        return None, f"mitsuba unavailable: {exc}"
    mesh = mi.Mesh("m", vertex_count=len(scene.vertices), face_count=scene.n_triangles,
                   has_vertex_normals=False, has_vertex_texcoords=False)
    params = mi.traverse(mesh)
    params["vertex_positions"] = dr.ravel(mi.TensorXf(np.ascontiguousarray(scene.vertices, np.float32)))
    params["faces"] = dr.ravel(mi.TensorXu(np.ascontiguousarray(scene.faces, np.uint32)))
    params.update()
    mscene = mi.load_dict({"type": "scene", "m": mesh})
    col = lambda a, k: mi.Float(np.ascontiguousarray(a[:, k]))  # noqa: E731
    ray = mi.Ray3f(mi.Point3f(*(col(rays.origins, k) for k in range(3))),
                   mi.Vector3f(*(col(rays.directions, k) for k in range(3))))
    full = outputs == "hits"
    if full:
        ray.maxt = mi.Float(np.minimum(rays.tmax, np.float32(np.finfo(np.float32).max)))
    dr.eval(ray)

    def trace():
        pi = mscene.ray_intersect_preliminary(ray)
        if full:
            dr.eval(pi.t, pi.prim_index, pi.prim_uv, pi.is_valid())
        else:
            dr.eval(pi.t, pi.prim_index)
        dr.sync_thread()  # LLVM kernels launch asynchronously: wait for the result
        return pi

    threads = f", {dr.thread_count()} threads" if variant.startswith("llvm") else ""
    return trace, f"mitsuba {mi.__version__} {variant}{threads}"


def tile_order(width, height, tile=4):
    """Ray indices of a row-major ``width`` × ``height`` image in tile×tile tiles, tiles and the
    pixels inside each in row-major order (sides must be multiples of ``tile``)."""
    idx = np.arange(width * height).reshape(height // tile, tile, width // tile, tile)
    return idx.transpose(0, 2, 1, 3).reshape(-1)


def bench_throughput(args, out):
    scene = scene_or_blob(Path(args.mesh), 200_000)
    cam = scene.camera.with_resolution(args.size, args.size)
    rays = primary_rays(cam)
    n = len(rays)
    print(f"## throughput: {scene.name}, {scene.n_triangles} triangles, {n} primary rays")
    renderers = {}
    configs = [("kd-cpu sah", {"split": "sah", **json.loads(args.kd_params)})]
    if args.with_single:
        configs.append(("kd-cpu 1-ray", {"split": "sah", **json.loads(args.kd_params), "packets": False}))
    if args.with_median:
        configs.append(("kd-cpu median", {"split": "median"}))
    for label, params in configs:
        r = KdCpu(**params)
        info = r.build(scene)
        r.intersect(rays)
        c = r.intersect(rays, counters=True)
        renderers[label] = r
        print(f"{label}: build {info.build_s:.2f} s, nodes {info.nodes}, depth {info.max_depth}, "
              f"refs/tri {info.extra['duplication']:.2f}, nodes/ray {c.nodes.mean():.1f}, "
              f"tris/ray {c.tris.mean():.1f}, hit {c.hit.mean():.3f}")
    trace_mi, mi_desc = mitsuba_tracer(scene, rays)
    calls = {label: (lambda r=r: r.intersect(rays)) for label, r in renderers.items()}
    if args.with_embree:
        # Embree traces numpy arrays directly: its figure is the anchor that the suite's
        # Mitsuba/Embree traversal ratio is checked against (configs/throughput.yaml).
        from renderers.embree import Embree

        em = Embree()
        em.build(scene)
        em.intersect(rays)
        calls["embree"] = lambda: em.intersect(rays)
    if args.with_orders:
        # the same rays, no layout hint (16 consecutive rays a packet), and for Mitsuba the same
        # rays permuted into 4x4 tiles (its answer per ray does not depend on the order)
        linear = RayBatch(rays.origins, rays.directions, rays.tmin, rays.tmax)
        calls["kd-cpu 16x1"] = lambda r=renderers["kd-cpu sah"]: r.intersect(linear)
        if trace_mi is not None and cam.width % 4 == 0 and cam.height % 4 == 0:
            calls["mitsuba 4x4"] = mitsuba_tracer(scene, rays.subset(tile_order(cam.width, cam.height)))[0]
    if trace_mi is not None:
        ref = renderers["kd-cpu sah"].intersect(rays)
        pi = trace_mi()
        mprim = np.array(pi.prim_index).astype(np.int64)
        mhit = np.isfinite(np.array(pi.t))
        print(f"# {mi_desc}; hit/miss mismatch vs kd-cpu: {(mhit != ref.hit).sum()} of {n}")
    if trace_mi:
        calls["mitsuba"] = trace_mi
    times = {k: [] for k in calls}
    # Rounds of short blocks, not call-by-call alternation: both thread pools (numba's OpenMP
    # and Dr.Jit's) keep spinning for a while after a parallel region, so a call made right
    # after the other renderer's ran on cores still busy with its spinning workers. Measured
    # here (quiet machine): alternating call by call, kd-cpu 11.0 and Mitsuba 29.6 Mrays/s; in
    # blocks, 19.5 and 44.8. A pause lets the other pool go to sleep, one untimed call warms
    # this one's, and the rounds still share any outside load between the renderers.
    rounds = max(1, args.repeats // 3)
    for _ in range(rounds):
        for label, fn in calls.items():
            time.sleep(args.settle)
            fn()
            times[label] += timed(fn, max(1, args.repeats // rounds))
    rows = {}
    for label, ts in times.items():
        med = statistics.median(ts)
        rows[label] = {"median_s": med, "best_s": min(ts), "mrays_per_s": n / med / 1e6,
                       "best_mrays_per_s": n / min(ts) / 1e6}
        print(f"{label:>15}: {n / med / 1e6:7.2f} Mrays/s median, {n / min(ts) / 1e6:7.2f} best")
    if "mitsuba" in rows:
        best_mi = max(rows[k]["mrays_per_s"] for k in ("mitsuba", "mitsuba 4x4") if k in rows)
        ratio = rows["kd-cpu sah"]["mrays_per_s"] / best_mi
        print(f"kd-cpu sah / mitsuba = {ratio:.2f} (target >= 0.5; Mitsuba's faster ray order)")
        rows["ratio_sah_to_mitsuba"] = ratio
        if "embree" in rows:
            rows["ratio_mitsuba_to_embree"] = best_mi / rows["embree"]["mrays_per_s"]
            print(f"mitsuba / embree = {rows['ratio_mitsuba_to_embree']:.2f} (resident Dr.Jit rays)")
        del mprim
    out["throughput"] = {"scene": scene.name, "triangles": scene.n_triangles, "rays": n, **rows}


# --------------------------------------------------------------------------- naive speedup


def bench_naive(args, out):
    from renderers.naive import Naive

    scene = scene_or_blob(Path(args.mesh), 200_000)
    rays = primary_rays(scene.camera.with_resolution(args.size, args.size))
    n = len(rays)
    stride = max(1, n // args.naive_rays)
    sub = rays.subset(slice(0, n, stride))
    naive = Naive()
    naive.build(scene)
    naive.intersect(sub.subset(slice(0, 4)))
    t_naive = min(timed(lambda: naive.intersect(sub), 1))
    per_ray_naive = t_naive / len(sub)
    kd = KdCpu()
    kd.build(scene)
    kd.intersect(rays)
    t_kd = statistics.median(timed(lambda: kd.intersect(rays), args.repeats))
    per_ray_kd = t_kd / n
    # the subset agrees too (same triangle test)
    agree = float((naive.intersect(sub).prim == kd.intersect(sub).prim).mean())
    speedup = per_ray_naive / per_ray_kd
    print(f"## naive vs kd-cpu: {scene.name}, {scene.n_triangles} triangles")
    print(f"naive: {len(sub)} of {n} rays (every {stride}th) in {t_naive:.2f} s → "
          f"extrapolated {per_ray_naive * n:.1f} s for all {n} rays")
    print(f"kd-cpu sah: {n} rays in {t_kd:.4f} s; speedup {speedup:.0f}× (target >= 1000×); "
          f"prim agreement on the subset {agree:.4f}")
    out["naive"] = {"scene": scene.name, "triangles": scene.n_triangles, "rays": n,
                    "naive_rays_traced": len(sub), "naive_s_extrapolated": per_ray_naive * n,
                    "kd_s": t_kd, "speedup": speedup, "subset_prim_agreement": agree}


# --------------------------------------------------------------------------- build scaling


def bench_build(args, out):
    sizes = [int(s) for s in args.sizes.split(",")]
    rows = []
    print("## SAH build time (blob generator)")
    print(f"{'N':>9} {'wall_s':>8} {'cpu_s':>8} {'nodes':>9} {'depth':>5} {'refs/tri':>8} {'bytes/tri':>9}")
    build_kdtree(*_blob(2000))  # compile / load the numba cache
    for size in sizes:
        v, f = _blob(size)
        m = len(f)
        best = None
        for _ in range(args.build_repeats):
            c0 = time.process_time()
            w0 = time.perf_counter()
            tree = build_kdtree(v, f, split="sah")
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            if best is None or wall < best[0]:
                best = (wall, cpu)
        row = {"triangles": m, "wall_s": best[0], "cpu_s": best[1], "nodes": tree.n_nodes,
               "max_depth": tree.max_depth, "refs_per_tri": tree.tri_refs / m,
               "bytes_per_tri": tree.nbytes / m}
        rows.append(row)
        print(f"{m:>9} {best[0]:>8.2f} {best[1]:>8.2f} {tree.n_nodes:>9} {tree.max_depth:>5} "
              f"{tree.tri_refs / m:>8.2f} {tree.nbytes / m:>9.1f}")
    ns = np.log([r["triangles"] for r in rows])
    slope_wall = float(np.polyfit(ns, np.log([r["wall_s"] for r in rows]), 1)[0])
    slope_cpu = float(np.polyfit(ns, np.log([r["cpu_s"] for r in rows]), 1)[0])
    print(f"log-log slope: wall {slope_wall:.2f}, cpu {slope_cpu:.2f} (1 = N log N-ish, 2 = N^2)")
    out["build"] = {"rows": rows, "slope_wall": slope_wall, "slope_cpu": slope_cpu}


def _blob(n):
    s = from_spec(f"blob:{n}")
    return s.vertices, s.faces


# --------------------------------------------------------------------------- depth sweep


def _cpu_time(fn, repeats):
    """Best process CPU seconds of ``fn`` over up to ``repeats`` runs (one if it takes > 1 s)."""
    best = math.inf
    for i in range(repeats):
        c0 = time.process_time()
        fn()
        best = min(best, time.process_time() - c0)
        if best > 1.0:
            break
    return best


def bench_depth(args, out):
    # One thread and CPU time: the sweep's differences (a few ms at the optimum) drown in the
    # load of other processes when timed by wall clock on two shared cores.
    import numba

    numba.set_num_threads(1)
    specs = [("cornell", "cornell", None),
             ("dragon_res4 (11k)", str(MESHES / "dragon_res4.ply.gz"), 11_000),
             ("dragon_res3 (48k)", str(MESHES / "dragon_res3.ply.gz"), 48_000)]
    result = {}
    for label, spec, blob_n in specs:
        if blob_n is not None and not Path(spec).exists():
            spec, label = f"blob:{blob_n}", f"blob:{blob_n}"
        scene = from_spec(spec)
        cam = scene.camera.with_resolution(args.size, args.size)
        rays = primary_rays(cam)
        rows = []
        print(f"## median-split depth sweep: {label}, {scene.n_triangles} triangles, {len(rays)} pixels")
        print(f"{'depth':>5} {'render_cpu_ms':>13} {'build_ms':>9} {'nodes/ray':>9} {'tris/ray':>9} {'refs/tri':>8}")
        for depth in range(1, 16):
            r = KdCpu(split="median", max_depth=depth)
            info = r.build(scene)
            hits = r.intersect(rays)
            sh = shadow_rays(scene, rays, hits)
            r.occluded(sh.batch)

            def render():
                h = r.intersect(rays)
                r.occluded(sh.batch)
                return h

            t = _cpu_time(render, args.depth_repeats)
            c = r.intersect(rays, counters=True)
            rows.append({"depth": depth, "render_ms": 1e3 * t, "build_ms": 1e3 * info.build_s,
                         "nodes_per_ray": float(c.nodes.mean()), "tris_per_ray": float(c.tris.mean()),
                         "refs_per_tri": info.extra["duplication"]})
            print(f"{depth:>5} {1e3 * t:>13.1f} {1e3 * info.build_s:>9.1f} {c.nodes.mean():>9.1f} "
                  f"{c.tris.mean():>9.1f} {info.extra['duplication']:>8.2f}")
        best = min(rows, key=lambda x: x["render_ms"])
        best_total = min(rows, key=lambda x: x["render_ms"] + x["build_ms"])
        print(f"optimum: depth {best['depth']} ({best['render_ms']:.1f} ms render); with the build "
              f"counted (as a one-shot render would): depth {best_total['depth']} "
              f"({best_total['render_ms'] + best_total['build_ms']:.1f} ms)")
        result[label] = {"triangles": scene.n_triangles, "rows": rows, "optimum_depth": best["depth"],
                         "optimum_depth_with_build": best_total["depth"]}
    out["depth"] = result


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["throughput", "naive", "build", "depth", "all"])
    ap.add_argument("--mesh", default=str(MESHES / "dragon_res2.ply.gz"))
    ap.add_argument("--size", type=int, default=None, help="image side in pixels")
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--settle", type=float, default=0.3,
                    help="throughput: seconds of pause before each renderer's block (thread pools go idle)")
    ap.add_argument("--naive-rays", type=int, default=1024)
    ap.add_argument("--sizes", default="10000,30000,100000,300000,1000000")
    ap.add_argument("--build-repeats", type=int, default=1)
    ap.add_argument("--depth-repeats", type=int, default=3)
    ap.add_argument("--with-median", action="store_true", help="throughput: also the paper's median tree")
    ap.add_argument("--with-orders", action="store_true",
                    help="throughput: add kd-cpu without the image-width hint and Mitsuba on 4x4-tile-ordered rays")
    ap.add_argument("--with-embree", action="store_true",
                    help="throughput: Embree in the same rounds (the anchor of configs/throughput.yaml)")
    ap.add_argument("--with-single", action="store_true",
                    help="throughput: also kd-cpu with packets=False (one ray at a time)")
    ap.add_argument("--kd-params", default="{}", help="throughput: JSON of extra kd-cpu parameters")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    out = {"argv": sys.argv, "cpu_count": os.cpu_count(), "loadavg": os.getloadavg()}
    todo = ["throughput", "naive", "build", "depth"] if args.what == "all" else [args.what]
    for what in todo:
        a = argparse.Namespace(**vars(args))
        if a.size is None:
            a.size = 128 if what == "depth" else 512
        {"throughput": bench_throughput, "naive": bench_naive, "build": bench_build,
         "depth": bench_depth}[what](a, out)
    out["loadavg_after"] = os.getloadavg()
    print(f"# load average before {out['loadavg']}, after {out['loadavg_after']}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
