"""The shared pipeline's cost against the renderer's: ``shadow_rays`` + ``shade`` (compiled, and
the numpy formulation they replaced) beside kd-cpu's ``intersect`` + ``occluded``.

Why a script, not a suite: it times the pipeline's compiled kernels against the numpy formulation
they replaced, which no renderer runs; the pipeline target is configs/targets.yaml's
pipeline_share.

    python benchmarks/bench_pipeline.py [--mesh ../shared/meshes/dragon_res2.ply.gz] [--size 512]
                                        [--cornell-size 500] [--repeats 15] [--json out.json]

Prints one Markdown table per scene (median ms of every phase, numpy and numba side by side)
and the ratio (shadow_rays + shade) / (intersect + occluded) for each implementation, with the
targets: <= 0.25 on the dragon at 512², <= 1 on the Cornell box at 500².

Why a script and not a suite: it times the functions *inside* one pass of the pipeline
(intersect, shadow rays, occluded, shade), and compares two implementations of two of them in
the same process; a suite cell records one renderer's ``intersect_s``/``occluded_s`` and the
pass as a whole, and its per-cell columns cannot split the pass or hold an implementation that
is not the pipeline's.

Choices and reasons:
- kd-cpu with its default parameters, built once per scene; rays are
  ``harness.pipeline.primary_rays`` of the scene's camera at the requested size.
- The numpy formulation is the reference kept in ``tests/harness/test_pipeline_numba.py``
  (imported from there, so there is one copy); both implementations run on the same hits and
  the same occlusion, and the script checks that their shadow rays and images are identical
  before timing.
- Rounds: each round runs one pass with the compiled pipeline, then one with the numpy one,
  each phase timed with ``time.perf_counter``; medians over ``--repeats`` rounds, so load from
  other processes on a shared machine falls on both alike. A warm-up pass first (numba's
  compile or cache load excluded). The renderer's phases are timed in both passes (the same
  calls), and the ratios use the medians over all of them.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from harness import pipeline  # noqa: E402
from harness.run import machine  # noqa: E402
from renderers.kd_cpu import KdCpu  # noqa: E402
from scenes import library  # noqa: E402

MESHES = ROOT.parent / "shared" / "meshes"
REFERENCE = ROOT / "tests" / "harness" / "test_pipeline_numba.py"
TARGETS = {"dragon": 0.25, "cornell": 1.0}
PHASES = ("intersect_s", "shadow_rays_s", "occluded_s", "shade_s")


def load_reference():
    """(ref_shadow_rays, ref_shade): the numpy formulation, from the test module that keeps it."""
    spec = importlib.util.spec_from_file_location("_pipeline_reference", REFERENCE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.ref_shadow_rays, mod.ref_shade


def one_pass(scene, renderer, rays, make_shadows, shade):
    """Phase times (s) of one pass: intersect, shadow rays, occluded, shade; and the image."""
    t0 = time.perf_counter()
    hits = renderer.intersect(rays)
    t1 = time.perf_counter()
    shadows = make_shadows(scene, rays, hits)
    t2 = time.perf_counter()
    occ = renderer.occluded(shadows.batch) if len(shadows) else np.zeros(0, bool)
    t3 = time.perf_counter()
    image = shade(scene, hits, shadows, occ)
    t4 = time.perf_counter()
    return dict(zip(PHASES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3))), hits, shadows, image


def bench_scene(label, scene, repeats, ref_shadow_rays, ref_shade):
    renderer = KdCpu()
    info = renderer.build(scene)
    rays = pipeline.primary_rays(scene.camera)
    impls = {"numba": (pipeline.shadow_rays, pipeline.shade), "numpy": (ref_shadow_rays, ref_shade)}
    # warm-up (numba compile or cache load), and the identity check
    outs = {k: one_pass(scene, renderer, rays, *fns) for k, fns in impls.items()}
    (_, hits, sh_new, img_new), (_, _, sh_ref, img_ref) = outs["numba"], outs["numpy"]
    same = (all(np.array_equal(getattr(sh_new, f), getattr(sh_ref, f))
                for f in ("ray_index", "light_index", "cos_theta", "dist2"))
            and all(np.array_equal(getattr(sh_new.batch, f), getattr(sh_ref.batch, f))
                    for f in ("origins", "directions", "tmin", "tmax"))
            and np.array_equal(img_new, img_ref))
    times = {k: {p: [] for p in PHASES} for k in impls}
    for _ in range(repeats):
        for k, fns in impls.items():
            ph, *_ = one_pass(scene, renderer, rays, *fns)
            for p in PHASES:
                times[k][p].append(ph[p])
    med = {k: {p: statistics.median(v) for p, v in t.items()} for k, t in times.items()}
    # the renderer's phases are the same calls in both passes: pool them
    renderer_s = {p: statistics.median(times["numba"][p] + times["numpy"][p]) for p in ("intersect_s", "occluded_s")}
    res = {"scene": scene.name, "triangles": scene.n_triangles, "rays": len(rays),
           "hits": int(hits.hit.sum()), "shadow_rays": len(sh_new), "build_s": info.build_s,
           "identical": bool(same), "median_s": med, "renderer_median_s": renderer_s}
    tracing = renderer_s["intersect_s"] + renderer_s["occluded_s"]
    for k in impls:
        res[f"ratio_{k}"] = (med[k]["shadow_rays_s"] + med[k]["shade_s"]) / tracing
    target = TARGETS[label]
    print(f"\n### {label}: {scene.name}, {scene.n_triangles} triangles, {scene.camera.width}×{scene.camera.height}"
          f" = {len(rays)} rays, {res['hits']} hits, {len(sh_new)} shadow rays; kd-cpu (defaults), "
          f"{repeats} rounds; numba output identical to numpy: {'yes' if same else 'NO'}\n")
    print("| phase | numpy (ms) | numba (ms) | numpy / numba |")
    print("|---|---:|---:|---:|")
    for p in PHASES:
        a, b = med["numpy"][p] * 1e3, med["numba"][p] * 1e3
        print(f"| {p[:-2]} | {a:.2f} | {b:.2f} | {a / b:.1f} |" if p in ("shadow_rays_s", "shade_s")
              else f"| {p[:-2]} (kd-cpu) | {a:.2f} | {b:.2f} | |")
    pipe = {k: (med[k]["shadow_rays_s"] + med[k]["shade_s"]) * 1e3 for k in impls}
    print(f"| shadow_rays + shade | {pipe['numpy']:.2f} | {pipe['numba']:.2f} | {pipe['numpy'] / pipe['numba']:.1f} |")
    print(f"| intersect + occluded (kd-cpu, both passes) | {tracing * 1e3:.2f} | {tracing * 1e3:.2f} | |")
    print(f"| **(shadow_rays + shade) / (intersect + occluded)** | {res['ratio_numpy']:.3f} | "
          f"{res['ratio_numba']:.3f} | target <= {target} |")
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", default=str(MESHES / "dragon_res2.ply.gz"), help="the dragon (skipped if absent)")
    ap.add_argument("--size", type=int, default=512, help="dragon image side in pixels")
    ap.add_argument("--cornell-size", type=int, default=500, help="Cornell box image side in pixels")
    ap.add_argument("--repeats", type=int, default=15, help="rounds (one numba and one numpy pass each)")
    ap.add_argument("--scenes", default="dragon,cornell", help="comma-separated: dragon, cornell")
    ap.add_argument("--json", default=None, help="also write the figures here")
    args = ap.parse_args(argv)
    unknown = set(args.scenes.split(",")) - set(TARGETS)
    if unknown:
        ap.error(f"--scenes: unknown {sorted(unknown)} (known: {', '.join(TARGETS)})")
    ref_shadow_rays, ref_shade = load_reference()
    # date, commit and machine identify the run when its JSON is published
    out = {"argv": sys.argv if argv is None else argv,
           "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "commit": machine.git_commit(),
           "machine": machine.label(), "cpu_count": os.cpu_count(), "loadavg": os.getloadavg(), "scenes": {}}
    for label in args.scenes.split(","):
        if label == "dragon":
            if not Path(args.mesh).exists():
                print(f"# {args.mesh} missing: dragon skipped")
                continue
            scene = library.build_scene(file=args.mesh, width=args.size, height=args.size)
        else:
            scene = library.build_scene(generator="cornell", width=args.cornell_size, height=args.cornell_size)
        out["scenes"][label] = bench_scene(label, scene, args.repeats, ref_shadow_rays, ref_shade)
    out["loadavg_after"] = os.getloadavg()
    print(f"\n# load average before {out['loadavg']}, after {out['loadavg_after']}; {os.cpu_count()} CPUs")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
