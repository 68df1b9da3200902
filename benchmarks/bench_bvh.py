"""bvh-cpu benchmarks: traversal against kd-cpu and resident-ray Mitsuba, occlusion against
Embree, and build time / size against the SAH KD-tree.

Why a script, not a suite: it times each renderer at several thread counts inside one process
(numba.set_num_threads, drjit.set_thread_count), which a suite's cell processes do not vary; the
targets it once judged are configs/targets.yaml's.

    python benchmarks/bench_bvh.py throughput [--mesh ../shared/meshes/dragon_res2.ply.gz] [--size 512] [--threads 1,2]
    python benchmarks/bench_bvh.py occluded   [--mesh ...] [--threads 1,2]
    python benchmarks/bench_bvh.py build      [--triangles 1000000]
    python benchmarks/bench_bvh.py all --threads 1,2 --json results.json

Not collected by pytest. Imports renderer classes directly (PYTHONPATH = repository root works).

Choices and reasons (those of ``benchmarks/bench_kd.py``, whose helpers it reuses):
- Rays: ``harness.pipeline.primary_rays`` of the scene's default camera; every renderer traces
  the same ``RayBatch`` (with its image width, so the packet renderers use 4×4 tiles). Shadow
  rays: ``harness.pipeline.shadow_rays`` from bvh-cpu's primary hits, the same batch for all.
- Timing: one warm-up call each (JIT compile excluded), then rounds of blocks — a ``--settle``
  pause, one untimed call and ``--repeats``/3 timed calls per renderer per round — so that load
  from other processes on a shared machine hits every renderer alike and no thread pool still
  spins from the previous renderer's call. Ratios use medians, all from one process.
- Mitsuba: ``bench_kd.mitsuba_tracer`` (rays made into Dr.Jit arrays once; each call times
  ``ray_intersect_preliminary`` + eval + sync only), variant llvm_ad_rgb, twice: evaluating t
  and prim only ("mitsuba"), and the whole hit record bvh-cpu returns ("mitsuba hits").
- Shadow rays: bvh-cpu and kd-cpu against the ``embree`` renderer (the targets' reference, with
  and without its robust flag) and against Mitsuba ``llvm_ad_rgb``'s ``ray_test`` on resident
  rays ("mitsuba ray_test", Embree inside with Dr.Jit's native threads), whose all-thread figure
  stays a fair one on machines of many cores, where the ``embree`` renderer's Python pool does
  not scale. ``--threads`` repeats the comparison at each thread count, Embree with that many
  workers (one: the calling thread, no pool).
- Build: bvh-cpu's build (BVH2, and the collapse for widths 4 / 8) against
  ``renderers._kdtree.build_kdtree`` with the SAH on the ``blob`` generator, interleaved, best and
  median of ``--build-repeats``; bytes per triangle are ``accel_bytes / N`` (nodes + index).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_kd import mitsuba_tracer, scene_or_blob, timed  # noqa: E402
from harness.pipeline import primary_rays, shadow_rays  # noqa: E402
from harness.run.machine import StealMeter  # noqa: E402
from renderers._kdtree import build_kdtree  # noqa: E402
from renderers.bvh_cpu import BvhCpu  # noqa: E402
from renderers.kd_cpu import KdCpu  # noqa: E402
from scenes.library import from_spec  # noqa: E402

MESHES = ROOT.parent / "shared" / "meshes"


def _rounds(calls: dict, n: int, repeats: int, settle: float) -> dict:
    """Median / best Mrays/s of each call over interleaved rounds of blocks (module docstring),
    and ``steal_frac``: the share of CPU time the hypervisor took during the timed blocks
    (``harness.run.machine.StealMeter``; None off Linux)."""
    for fn in calls.values():
        fn()
    times = {k: [] for k in calls}
    steal = StealMeter()
    rounds = max(1, repeats // 3)
    for _ in range(rounds):
        for label, fn in calls.items():
            time.sleep(settle)
            fn()
            with steal:
                times[label] += timed(fn, max(1, repeats // rounds))
    rows = {}
    for label, ts in times.items():
        med = statistics.median(ts)
        rows[label] = {"median_s": med, "best_s": min(ts), "mrays_per_s": n / med / 1e6,
                       "best_mrays_per_s": n / min(ts) / 1e6}
        print(f"{label:>22}: {n / med / 1e6:7.2f} Mrays/s median, {n / min(ts) / 1e6:7.2f} best")
    rows["steal_frac"] = steal.fraction
    if steal.fraction is not None:
        print(f"{'CPU steal':>22}: {steal.fraction:.1%} of the machine's CPU time during the timed blocks")
    return rows


def _bvh_variants(widths, single: bool):
    out = [(f"bvh-cpu w{w}", {"width": w}) for w in widths]
    if single:
        out.append(("bvh-cpu w2 1-ray", {"width": 2, "packets": False}))
    return out


def bench_throughput(args, out):
    scene = scene_or_blob(Path(args.mesh), 200_000)
    cam = scene.camera.with_resolution(args.size, args.size)
    rays = primary_rays(cam)
    n = len(rays)
    print(f"## primary rays: {scene.name}, {scene.n_triangles} triangles, {n} rays ({cam.width}x{cam.height})")
    calls = {}
    ref = None
    for label, params in _bvh_variants(args.widths, args.with_single):
        r = BvhCpu(**params)
        info = r.build(scene)
        h = r.intersect(rays)
        c = r.intersect(rays, counters=True)
        if ref is None:
            ref = h
        print(f"{label}: build {info.build_s:.2f} s, nodes {info.nodes}, depth {info.max_depth}, "
              f"{info.extra['bytes_per_triangle']:.1f} B/tri, SAH {info.extra['sah_cost']:.1f}, "
              f"nodes/ray {c.nodes.mean():.1f}, tris/ray {c.tris.mean():.1f}, "
              f"prim mismatch vs w2 {int((h.prim != ref.prim).sum())}")
        calls[label] = lambda r=r: r.intersect(rays)
    kd = KdCpu(split="sah")
    info = kd.build(scene)
    kh = kd.intersect(rays)
    print(f"kd-cpu sah: build {info.build_s:.2f} s, hit/miss mismatch vs bvh-cpu {int((kh.hit != ref.hit).sum())}")
    calls["kd-cpu sah"] = lambda: kd.intersect(rays)
    trace_mi, mi_desc = mitsuba_tracer(scene, rays)
    if trace_mi is not None:
        pi = trace_mi()
        mhit = np.isfinite(np.array(pi.t))
        print(f"# {mi_desc}; hit/miss mismatch vs bvh-cpu: {int((mhit != ref.hit).sum())} of {n}")
        calls["mitsuba"] = trace_mi
        # the whole hit record (t, prim, barycentrics, validity; rays with maxt), as bvh-cpu
        # returns it: the like-for-like figure
        calls["mitsuba hits"] = mitsuba_tracer(scene, rays, outputs="hits")[0]
    else:
        print(f"# {mi_desc}")
    if args.threads:
        out["throughput_threads"] = _per_thread(calls, n, args)
    rows = _rounds(calls, n, args.repeats, args.settle)
    best_label = max((k for k in rows if k.startswith("bvh-cpu")), key=lambda k: rows[k]["mrays_per_s"])
    best = rows[best_label]["mrays_per_s"]
    ratios = {"best_bvh": best_label, "bvh_over_kd": best / rows["kd-cpu sah"]["mrays_per_s"]}
    print(f"best bvh-cpu ({best_label}) / kd-cpu sah = {ratios['bvh_over_kd']:.2f} (target >= 1.0)")
    if "mitsuba" in rows:
        ratios["bvh_over_mitsuba"] = best / rows["mitsuba"]["mrays_per_s"]
        ratios["bvh_over_mitsuba_hits"] = best / rows["mitsuba hits"]["mrays_per_s"]
        print(f"best bvh-cpu ({best_label}) / mitsuba = {ratios['bvh_over_mitsuba']:.2f}, / mitsuba with the "
              f"whole hit record = {ratios['bvh_over_mitsuba_hits']:.2f} (target >= 1.0)")
    out["throughput"] = {"scene": scene.name, "triangles": scene.n_triangles, "rays": n, **rows, **ratios}


def _per_thread(calls: dict, n: int, args) -> dict:
    """The throughput comparison again at each of ``--threads`` thread counts, set for numba's
    renderers (``numba.set_num_threads``) and Mitsuba (``drjit.set_thread_count``) alike: a
    per-core ratio apart from how each side scales to all cores. The default counts are put
    back afterwards."""
    import numba

    try:
        import drjit as dr
    except ImportError:
        dr = None
    default = numba.get_num_threads()
    dr_default = dr.thread_count() if dr is not None else 0
    res = {}
    try:
        for nt in args.threads:
            numba.set_num_threads(min(nt, numba.config.NUMBA_NUM_THREADS))
            if dr is not None:
                dr.set_thread_count(nt)
            print(f"## {nt} thread(s)")
            rows = _rounds(calls, n, args.repeats, args.settle)
            bvh = max(rows[k]["mrays_per_s"] for k in rows if k.startswith("bvh-cpu"))
            if "mitsuba" in rows:
                rows["bvh_over_mitsuba"] = bvh / rows["mitsuba"]["mrays_per_s"]
                print(f"best bvh-cpu / mitsuba at {nt} thread(s) = {rows['bvh_over_mitsuba']:.2f}")
            res[str(nt)] = rows
    finally:
        numba.set_num_threads(default)
        if dr is not None:
            dr.set_thread_count(dr_default)
    return res


def _mitsuba_occluded(scene, rays):
    """Mitsuba ``llvm_ad_rgb``'s ``ray_test`` (Embree's BVH inside, Dr.Jit's own threads) on
    ``rays`` made resident once: (a call timing the test alone, its answers, a description), or
    (None, None, why it is absent). The ``mitsuba`` renderer's own preparation (tmin emulated as
    it does) and ``occluded_prepared``, so its answers are the renderer's."""
    try:
        from renderers.mitsuba import Mitsuba

        m = Mitsuba(variant="llvm_ad_rgb")
        info = m.build(scene)
        prep = m.prepare(rays)
        answers = m.fetch_occluded(m.occluded_prepared(prep))
    except Exception as exc:  # noqa: BLE001 - report why Mitsuba is absent, keep benchmarking
        return None, None, f"mitsuba unavailable: {type(exc).__name__}: {exc}"
    return (lambda: m.occluded_prepared(prep)), answers, \
        f"mitsuba {info.extra.get('variant')} ray_test, {info.extra.get('threads')} threads"


def _occluded_ratios(rows: dict) -> dict:
    """The shadow-ray ratios of one set of rows: best bvh-cpu and kd-cpu against Embree (the
    targets; also against Embree without its robust flag) and against Mitsuba's ray_test."""
    best_label = max((x for x in rows if x.startswith("bvh-cpu")), key=lambda x: rows[x]["mrays_per_s"])
    bvh, kd = rows[best_label]["mrays_per_s"], rows["kd-cpu sah"]["mrays_per_s"]
    out = {"best_bvh": best_label}
    for key, ref in (("embree", "embree"), ("embree_fast", "embree robust=False"),
                     ("mitsuba", "mitsuba ray_test")):
        if ref in rows:
            out[f"bvh_over_{key}"] = bvh / rows[ref]["mrays_per_s"]
            out[f"kd_over_{key}"] = kd / rows[ref]["mrays_per_s"]
    return out


def _occluded_per_thread(calls: dict, scene, sh, k: int, args) -> dict:
    """The shadow-ray comparison again at each of ``--threads`` thread counts: numba's threads
    (``numba.set_num_threads``), Dr.Jit's (``drjit.set_thread_count``) and an ``embree``
    renderer of that many workers (``threads=1`` traces in the calling thread, so no Python
    thread pool is in its way). A per-core comparison of the structures, apart from how each
    side's threading scales: on machines of many cores the ``embree`` renderer's Python pool,
    not Embree, bounds its all-thread figure. Defaults are put back afterwards."""
    import numba

    from renderers.embree import Embree

    try:
        import drjit as dr
    except ImportError:
        dr = None
    default = numba.get_num_threads()
    dr_default = dr.thread_count() if dr is not None else 0
    res = {}
    try:
        for nt in args.threads:
            numba.set_num_threads(min(nt, numba.config.NUMBA_NUM_THREADS))
            if dr is not None:
                dr.set_thread_count(nt)
            e = Embree(threads=nt)
            e.build(scene)
            here = {x: f for x, f in calls.items() if not x.startswith("embree")}
            here["embree"] = lambda e=e: e.occluded(sh)
            print(f"## {nt} thread(s)")
            rows = _rounds(here, k, args.repeats, args.settle)
            e.close()
            rows.update(_occluded_ratios(rows))
            print(f"kd-cpu sah / embree at {nt} thread(s) = {rows['kd_over_embree']:.2f}, best bvh-cpu / "
                  f"embree = {rows['bvh_over_embree']:.2f}")
            res[str(nt)] = rows
    finally:
        numba.set_num_threads(default)
        if dr is not None:
            dr.set_thread_count(dr_default)
    return res


def bench_occluded(args, out):
    from renderers.embree import Embree

    scene = scene_or_blob(Path(args.mesh), 200_000)
    cam = scene.camera.with_resolution(args.size, args.size)
    rays = primary_rays(cam)
    base = BvhCpu()
    base.build(scene)
    sh = shadow_rays(scene, rays, base.intersect(rays)).batch
    k = len(sh)
    print(f"## shadow rays: {scene.name}, {k} rays from {len(rays)} primary rays")
    calls = {}
    answers = {}
    for w in args.widths:
        r = BvhCpu(width=w)
        r.build(scene)
        answers[f"bvh-cpu w{w}"] = r.occluded(sh)
        calls[f"bvh-cpu w{w}"] = lambda r=r: r.occluded(sh)
    # kd-cpu (SAH) beside them: the shadow-ray target is for both of raybench's structures.
    kd = KdCpu(split="sah")
    kd.build(scene)
    answers["kd-cpu sah"] = kd.occluded(sh)
    calls["kd-cpu sah"] = lambda: kd.occluded(sh)
    for label, params in (("embree", {}), ("embree robust=False", {"robust": False})):
        e = Embree(threads=0, **params)
        e.build(scene)
        answers[label] = np.asarray(e.occluded(sh))
        calls[label] = lambda e=e: e.occluded(sh)
    # Embree again, inside Mitsuba: its threads are native, so on machines of many cores it
    # is the all-core Embree figure the embree renderer's Python pool cannot give
    trace_mi, mi_answers, mi_desc = _mitsuba_occluded(scene, sh)
    print(f"# {mi_desc}")
    if trace_mi is not None:
        answers["mitsuba ray_test"] = mi_answers
        calls["mitsuba ray_test"] = trace_mi
    first = answers[f"bvh-cpu w{args.widths[0]}"]
    for label, a in answers.items():
        print(f"{label}: occluded {a.mean():.3f}, mismatch vs bvh-cpu w{args.widths[0]} {int((a != first).sum())}")
    per_thread = _occluded_per_thread(calls, scene, sh, k, args) if args.threads else None
    rows = _rounds(calls, k, args.repeats, args.settle)
    ratios = _occluded_ratios(rows)
    msg = (f"best bvh-cpu ({ratios['best_bvh']}) / embree = {ratios['bvh_over_embree']:.2f}, / embree "
           f"robust=False = {ratios['bvh_over_embree_fast']:.2f}; kd-cpu sah / embree = "
           f"{ratios['kd_over_embree']:.2f}, / embree robust=False = {ratios['kd_over_embree_fast']:.2f}")
    if "kd_over_mitsuba" in ratios:
        msg += (f"; / mitsuba ray_test: kd-cpu {ratios['kd_over_mitsuba']:.2f}, best bvh-cpu "
                f"{ratios['bvh_over_mitsuba']:.2f}")
    print(msg + " (target >= 0.8)")
    out["occluded"] = {"rays": k, **rows, **ratios}
    if per_thread is not None:
        out["occluded_threads"] = per_thread


def bench_build(args, out):
    scene = from_spec(f"blob:{args.triangles}")
    v, f = scene.vertices, scene.faces
    m = len(f)
    print(f"## build: blob, {m} triangles, {os.cpu_count()} CPUs")
    small = from_spec("blob:2000")
    BvhCpu(width=4).build(small)  # compile / load the numba caches
    build_kdtree(small.vertices, small.faces, split="sah")
    wall = {"bvh-cpu w2": [], "bvh-cpu w4": [], "bvh-cpu w8": [], "kd sah": []}
    info = {}
    for _ in range(args.build_repeats):
        for w in (2, 4, 8):
            r = BvhCpu(width=w)
            t0 = time.perf_counter()
            info[w] = r.build(scene)
            wall[f"bvh-cpu w{w}"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        tree = build_kdtree(v, f, split="sah")
        wall["kd sah"].append(time.perf_counter() - t0)
    rows = {}
    for label, ts in wall.items():
        nbytes = tree.nbytes if label == "kd sah" else info[int(label[-1])].accel_bytes
        rows[label] = {"median_s": statistics.median(ts), "best_s": min(ts), "bytes_per_tri": nbytes / m}
        print(f"{label:>12}: build {statistics.median(ts):.3f} s median, {min(ts):.3f} best, "
              f"{nbytes / m:.1f} bytes/triangle")
    for w in (2, 4, 8):
        sp = rows["kd sah"]["median_s"] / rows[f"bvh-cpu w{w}"]["median_s"]
        rows[f"speedup_w{w}"] = sp
        print(f"kd sah build / bvh-cpu w{w} build = {sp:.2f} (target >= 3)")
    out["build"] = {"triangles": m, **rows}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("throughput", "occluded", "build", "all"))
    ap.add_argument("--mesh", default=str(MESHES / "dragon_res2.ply.gz"))
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--widths", type=lambda s: [int(x) for x in s.split(",")], default=[2, 4, 8])
    ap.add_argument("--with-single", action="store_true", help="add bvh-cpu width 2 without packets")
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--settle", type=float, default=0.3)
    ap.add_argument("--triangles", type=int, default=1_000_000)
    ap.add_argument("--build-repeats", type=int, default=3)
    ap.add_argument("--threads", type=lambda s: [int(x) for x in s.split(",")], default=None,
                    help="throughput and occluded: also compare at these thread counts, e.g. 1,2 "
                         "(numba, Mitsuba and Embree alike), before the all-threads comparison")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    out = {"argv": sys.argv, "cpu_count": os.cpu_count(), "loadavg": os.getloadavg()}
    for what in (("throughput", "occluded", "build") if args.what == "all" else (args.what,)):
        {"throughput": bench_throughput, "occluded": bench_occluded, "build": bench_build}[what](args, out)
    out["loadavg_after"] = os.getloadavg()
    print(f"# load average before {out['loadavg']}, after {out['loadavg_after']}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
