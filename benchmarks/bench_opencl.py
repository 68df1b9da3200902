"""Throughput of ``opencl`` and ``opencl-kd`` (and, side by side on the same rays, ``kd-cpu`` and
Mitsuba) on one mesh, primary rays from the default camera, at several square resolutions.

Why a script, not a suite: it is the independent cross-check of the GPU suites: the same kernels
timed by code of its own.

    python benchmarks/bench_opencl.py --mesh ../shared/meshes/dragon_res2.ply.gz \
        --sizes 512 --renderers opencl-kd,kd-cpu,opencl --device cpu

Imports the renderer classes directly (no registry, no entry points), so it runs from a plain
checkout with ``PYTHONPATH=<repo root>`` (the offline GPU machine, see benchmarks/gpu_run.sh).

configs/gpu_throughput.yaml measures these renderers through the runner at one resolution; this
script stays for several image sizes in one run (a suite has one resolution) and for the kernel
time of OpenCL's profiling events beside the wall time the suite's ``traverse_s`` records.

Choices and reasons:
- Rays: ``harness.pipeline.primary_rays`` of the mesh's default camera (bounding sphere, 45°
  fov) at each size; every renderer traces the same RayBatch.
- Timing: one warm-up call (kernels compiled, buffers allocated), then ``--repeats`` calls of
  ``intersect``; the median wall time gives Mrays/s. For the OpenCL renderers the kernel-only
  time (profiling event) is reported too, so launch/transfer overhead is visible.
- ``opencl`` (brute force) is O(rays × triangles); ``--brute-rays`` caps it to an evenly strided
  subset of the rays, reported as such (``rays`` in its row), and its Mrays/s is over that subset.
- Mitsuba on device-resident rays is timed twice per call: the host's wall time around the
  trace, and the device's clock, the sum of ``execution_time`` over the call's kernels in
  Dr.Jit's kernel history (read here directly, not through the renderer), the counterpart of
  the OpenCL kernels' profiling events; the ratios compare kernel with kernel.
- Agreement: at the smallest size both lists share, ``opencl-kd`` against ``kd-cpu`` (hit mismatch, prim
  mismatch, max relative t difference on common hits), when both ran.
- ``--json PATH`` writes every row plus the device facts; ``--markdown PATH`` a short write-up.
"""
from __future__ import annotations

import argparse
import gzip
import itertools
import json
import os
import platform
import statistics
import sys
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from harness.contract import RayBatch  # noqa: E402
from harness.pipeline import primary_rays  # noqa: E402

MESH_CANDIDATES = (ROOT / ".gpu" / "dragon_res2.ply.gz", ROOT.parent / "shared" / "meshes" / "dragon_res2.ply.gz",
                   Path("/work/shared/meshes/dragon_res2.ply.gz"))


def _read_ascii_ply(path: Path):
    """(vertices (n,3) float32, faces (m,3) int32) of an ASCII triangle PLY (optionally .gz).

    A fallback for machines without trimesh: only the PLY flavour of the Stanford meshes."""
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as fh:
        n_v = n_f = None
        n_props = 0
        in_vertex = False
        for line in fh:
            words = line.split()
            if not words:
                continue
            if words[0] == "format" and words[1] != "ascii":
                raise ValueError(f"{path}: only ASCII PLY is handled without trimesh")
            if words[0] == "element":
                in_vertex = words[1] == "vertex"
                if in_vertex:
                    n_v = int(words[2])
                elif words[1] == "face":
                    n_f = int(words[2])
            elif words[0] == "property" and in_vertex:
                n_props += 1
            elif words[0] == "end_header":
                break
        v = np.loadtxt(fh, max_rows=n_v, dtype=np.float64, ndmin=2)[:, :3]
        f = np.loadtxt(fh, max_rows=n_f, dtype=np.int64, ndmin=2)
    if not np.all(f[:, 0] == 3):
        raise ValueError(f"{path}: non-triangle faces")
    return v.astype(np.float32), np.ascontiguousarray(f[:, 1:4], np.int32)


def load_scene(path: Path, width: int = 512, height: int = 512):
    """The mesh as a Scene with the default camera; scenes.loaders if it can, else our PLY reader."""
    try:
        from scenes.loaders import load_mesh
        return load_mesh(path, width=width, height=height)
    except ImportError:  # no trimesh on this machine
        from scenes.loaders import mesh_scene
        v, f = _read_ascii_ply(path)
        return mesh_scene(path.name.split(".")[0], v, f, width=width, height=height)


def make_renderer(name: str, device: str):
    if name == "opencl":
        from renderers.opencl import OpenCL
        return OpenCL(device=device)
    if name == "opencl-kd":
        from renderers.opencl_kd import OpenCLKd
        return OpenCLKd(device=device)
    if name == "opencl-kd-rows":  # tiles off: one ray per work-item in scanline order
        from renderers.opencl_kd import OpenCLKd
        return OpenCLKd(device=device, tiles=False)
    if name == "opencl-kd-1ray":  # the one-ray kernel where auto would pick packets (CPU devices)
        from renderers.opencl_kd import OpenCLKd
        return OpenCLKd(device=device, packets="off")
    if name == "opencl-kd-median":
        from renderers.opencl_kd import OpenCLKd
        return OpenCLKd(device=device, split="median")
    if name == "opencl-bvh":
        from renderers.opencl_bvh import OpenCLBvh
        return OpenCLBvh(device=device)
    if name == "opencl-cwbvh":
        from renderers.opencl_cwbvh import OpenCLCwbvh
        return OpenCLCwbvh(device=device)
    if name == "bvh-cpu":
        from renderers.bvh_cpu import BvhCpu
        return BvhCpu()
    if name == "kd-cpu":
        from renderers.kd_cpu import KdCpu
        return KdCpu()
    if name == "kd-cpu-1ray":  # kd-cpu's single-ray path: one ray at a time, as a work-item is
        from renderers.kd_cpu import KdCpu
        return KdCpu(packets=False)
    if name == "mitsuba":
        from renderers.mitsuba import Mitsuba
        return Mitsuba(variant="cuda_ad_rgb" if device in ("gpu", "auto") else "llvm_ad_rgb")
    if name == "embree":
        from renderers.embree import Embree
        return Embree()
    raise SystemExit(f"unknown renderer {name!r}")


def time_intersect(r, rays: RayBatch, repeats: int) -> dict:
    r.intersect(rays)  # warm-up: lazy compiles, buffer allocation
    walls, kernels = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        hits = r.intersect(rays)
        walls.append(time.perf_counter() - t0)
        lt = getattr(r, "last_timing", None)
        if lt:
            kernels.append(lt["kernel_s"])
    wall = statistics.median(walls)
    row = {"rays": len(rays), "intersect_s": wall, "intersect_min_s": min(walls),
           "mrays_per_s": len(rays) / wall / 1e6, "hit_fraction": float(hits.hit.mean())}
    if kernels:
        k = statistics.median(kernels)
        row.update(kernel_s=k, kernel_mrays_per_s=len(rays) / k / 1e6, last_timing=dict(r.last_timing))
    return row, hits


def agreement(ref, hits) -> dict:
    both = ref.hit & hits.hit
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.abs(hits.t[both].astype(np.float64) - ref.t[both]) / np.maximum(np.abs(ref.t[both]), 1e-30)
    return {"rays": int(len(ref)), "hit_mismatch": int(np.sum(ref.hit != hits.hit)),
            "prim_mismatch": int(np.sum(both & (ref.prim != hits.prim))),
            "t_rel_max": float(rel.max()) if rel.size else 0.0,
            "nan_count": int(np.isnan(hits.t).sum() + np.isnan(hits.u).sum() + np.isnan(hits.v).sum())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", default=None, help="mesh file (default: the dragon, res2)")
    ap.add_argument("--sizes", default="512", help="comma-separated square resolutions")
    ap.add_argument("--renderers", default="opencl-kd,kd-cpu,opencl")
    ap.add_argument("--cpu-sizes", default=None,
                    help="sizes for kd-cpu/embree (default: all); kd-cpu is the agreement reference")
    ap.add_argument("--device", default="auto", help="OpenCL device (auto | gpu | cpu | name)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--brute-rays", type=int, default=4096, help="ray cap for opencl (brute force)")
    ap.add_argument("--wg-sweep", default="", help="comma-separated work-group sizes to try for "
                    "opencl-kd at the largest size (e.g. 32,64,128,256)")
    ap.add_argument("--json", default=None, help="write results here")
    ap.add_argument("--markdown", default=None, help="write a short write-up (for reports/) here")
    args = ap.parse_args(argv)

    mesh = Path(args.mesh) if args.mesh else next((p for p in MESH_CANDIDATES if p.exists()), None)
    if mesh is None or not mesh.exists():
        print(f"bench_opencl: mesh not found ({args.mesh or ', '.join(map(str, MESH_CANDIDATES))}); "
              "pass --mesh PATH", file=sys.stderr)
        return 2
    sizes = [int(s) for s in args.sizes.split(",") if s]
    cpu_sizes = [int(s) for s in args.cpu_sizes.split(",")] if args.cpu_sizes else sizes
    names = [n for n in args.renderers.split(",") if n]
    t0 = time.perf_counter()
    scene = load_scene(mesh)
    print(f"mesh {mesh} : {scene.n_triangles} triangles, loaded in {time.perf_counter() - t0:.1f} s", flush=True)
    out = {"mesh": str(mesh), "triangles": int(scene.n_triangles), "host": platform.node(),
           "python": sys.version.split()[0], "builds": {}, "rows": [], "agreement": {}, "errors": {}}

    try:
        import renderers._opencl as ocl
        out["opencl_devices"] = [ocl.device_label(p, d) for p, d in ocl.all_devices()]
        out["icd"] = ocl.ICD_NOTE
    except Exception as exc:  # no pyopencl here: the other renderers still run
        out["opencl_devices"], out["icd"] = [], None
        out["errors"]["opencl"] = f"{type(exc).__name__}: {exc}"
    print("OpenCL devices:", "; ".join(out["opencl_devices"]) or "none", flush=True)

    rays_by_size = {s: primary_rays(scene.camera.with_resolution(s, s)) for s in sorted(set(sizes) | set(cpu_sizes))}
    common = sorted(set(sizes) & set(cpu_sizes))
    agree_size = common[0] if common else min(sizes)
    hits_512 = {}
    for name in names:
        r = None
        try:
            t0 = time.perf_counter()
            r = make_renderer(name, args.device)
            info = r.build(scene)
            build_wall = time.perf_counter() - t0
        except Exception as exc:  # report and go on: one missing backend must not stop the run
            out["errors"][name] = f"{type(exc).__name__}: {exc}"
            print(f"{name}: build failed: {out['errors'][name]}", flush=True)
            traceback.print_exc(limit=3)
            continue
        b = info.as_dict()
        b["build_wall_s"] = build_wall
        out["builds"][name] = b
        ex = b.get("extra", {})
        print(f"{name}: build {build_wall:.2f} s (compile {b.get('compile_s')}, upload {ex.get('upload_s')}, "
              f"depth {b.get('max_depth')}, nodes {b.get('nodes')}) on {ex.get('device', ex.get('variant', 'cpu'))}",
              flush=True)
        for s in (cpu_sizes if name in ("kd-cpu", "kd-cpu-1ray", "bvh-cpu", "embree") else sizes):
            rays = rays_by_size[s]
            subset = False
            if name == "opencl" and len(rays) > args.brute_rays:
                rays = rays.subset(np.linspace(0, len(rays) - 1, args.brute_rays).astype(np.int64))
                subset = True
            try:
                row, hits = time_intersect(r, rays, args.repeats if name != "opencl" else 1)
            except Exception as exc:
                out["errors"][f"{name}@{s}"] = f"{type(exc).__name__}: {exc}"
                print(f"{name} @ {s}²: failed: {exc}", flush=True)
                break
            row.update(renderer=name, size=s, subset=subset)
            out["rows"].append(row)
            kern = f", kernel-only {row['kernel_mrays_per_s']:.4f}" if "kernel_mrays_per_s" in row else ""
            print(f"{name:>10} @ {s}²: {row['mrays_per_s']:10.4f} Mrays/s ({row['rays']} rays"
                  f"{' (subset)' if subset else ''}, {row['intersect_s'] * 1e3:.1f} ms{kern})", flush=True)
            if s == agree_size and not subset:
                hits_512[name] = hits
        if name == "opencl-kd" and args.wg_sweep:
            big = rays_by_size[max(sizes)]
            for wg in [int(w) for w in args.wg_sweep.split(",") if w]:
                # Same built tree, another launch shape: set the launch's local size directly
                # rather than rebuilding the tree for each value.
                r._local = wg
                try:
                    row, _ = time_intersect(r, big, args.repeats)
                except Exception as exc:
                    print(f"opencl-kd wg {wg}: failed: {exc}", flush=True)
                    continue
                row.update(renderer="opencl-kd", size=max(sizes), work_group_size=wg, sweep=True)
                out.setdefault("wg_sweep", []).append(row)
                print(f"  opencl-kd wg {wg:4d} @ {max(sizes)}²: {row['mrays_per_s']:10.2f} Mrays/s "
                      f"(kernel-only {row.get('kernel_mrays_per_s', float('nan')):.2f})", flush=True)
        if name == "opencl-kd":
            try:
                counted = r.intersect(rays_by_size[agree_size], counters=True)
                out["opencl_kd_counters"] = c = {
                    "size": agree_size, "nodes_per_ray": float(counted.nodes.mean()),
                    "tris_per_ray": float(counted.tris.mean()), "nodes_p99": float(np.percentile(counted.nodes, 99)),
                    "tris_p99": float(np.percentile(counted.tris, 99))}
                print(f"  opencl-kd counters @ {agree_size}²: {c}", flush=True)
            except Exception as exc:
                print(f"opencl-kd counters failed: {exc}", flush=True)
        r.close()
    if "mitsuba" in names:
        # Device-resident Mitsuba: the rays are made on the device once and each call times
        # the trace alone (ray_intersect_preliminary, eval, sync), the counterpart of
        # opencl-kd's kernel-only time. The "mitsuba" rows above go through numpy both ways.
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from bench_kd import mitsuba_tracer
        variant = "cuda_ad_rgb" if args.device in ("gpu", "auto") else "llvm_ad_rgb"
        # Two rows per size: "mitsuba-device" evaluates t and prim only; "mitsuba-device-hits"
        # the whole hit record (t, prim, barycentrics, validity, rays with maxt), as the renderer
        # and the OpenCL kernels produce it: the like-for-like figure for the kernels.
        rows_of = (("mitsuba-device", "t,prim"), ("mitsuba-device-hits", "hits"))
        for s, (row_name, outputs) in itertools.product(sizes, rows_of):
            try:
                trace, desc = mitsuba_tracer(scene, rays_by_size[s], variant, outputs)
                if trace is None:
                    raise RuntimeError(desc)
                trace()
                trace()
                walls, kernels = [], []
                dr = sys.modules["drjit"]
                dr.set_flag(dr.JitFlag.KernelHistory, True)
                for _ in range(max(args.repeats, 5)):
                    dr.kernel_history_clear()
                    t0 = time.perf_counter()
                    trace()
                    walls.append(time.perf_counter() - t0)
                    # execution_time is in ms; reading the history empties it
                    kernels.append(sum(float(k.get("execution_time", 0.0)) for k in dr.kernel_history()) * 1e-3)
                dr.set_flag(dr.JitFlag.KernelHistory, False)
            except Exception as exc:  # noqa: BLE001 - report and go on
                out["errors"][f"{row_name}@{s}"] = f"{type(exc).__name__}: {exc}"
                print(f"{row_name} @ {s}²: failed: {exc}", flush=True)
                break
            wall = statistics.median(walls)
            row = {"renderer": row_name, "size": s, "rays": len(rays_by_size[s]), "intersect_s": wall,
                   "intersect_min_s": min(walls), "mrays_per_s": len(rays_by_size[s]) / wall / 1e6,
                   "subset": False, "note": f"{desc}, rays resident on the device, trace only, outputs {outputs}"}
            k = statistics.median(kernels)
            if k > 0:
                row.update(kernel_s=k, kernel_mrays_per_s=len(rays_by_size[s]) / k / 1e6)
            out["rows"].append(row)
            kern_txt = f", kernel-only {row['kernel_mrays_per_s']:.2f}" if k > 0 else ""
            print(f"{row_name} @ {s}²: {row['mrays_per_s']:10.2f} Mrays/s ({wall * 1e3:.2f} ms{kern_txt}; "
                  f"{desc}; {outputs})", flush=True)
    if "kd-cpu" in hits_512:
        for name in ("opencl-kd", "opencl-kd-rows", "opencl-kd-1ray", "opencl-kd-median", "opencl-bvh",
                     "opencl-cwbvh", "bvh-cpu", "mitsuba"):
            if name in hits_512:
                out["agreement"][f"{name} vs kd-cpu"] = a = agreement(hits_512["kd-cpu"], hits_512[name])
                print(f"agreement {name} vs kd-cpu @ {agree_size}²: {a}", flush=True)
    by = {(r["renderer"], r["size"]): r["mrays_per_s"] for r in out["rows"]}
    ratios = {}
    for s in sizes:
        for a, b in (("opencl-kd", "kd-cpu"), ("opencl-kd", "mitsuba"), ("opencl-kd", "opencl"),
                     ("opencl-kd", "opencl-kd-rows"), ("opencl-kd", "opencl-kd-1ray"),
                     ("opencl-kd", "kd-cpu-1ray"), ("opencl-bvh", "opencl-kd"), ("opencl-bvh", "mitsuba"),
                     ("opencl-cwbvh", "opencl-bvh"), ("opencl-cwbvh", "mitsuba")):
            if (a, s) in by and (b, s) in by:
                ratios[f"{a}/{b}@{s}"] = by[(a, s)] / by[(b, s)]
    # Traversal against traversal: opencl-kd's kernel-only time against device-resident Mitsuba.
    kern = {(r["renderer"], r["size"]): r["kernel_mrays_per_s"] for r in out["rows"]
            if "kernel_mrays_per_s" in r}
    for s in sizes:
        for name in ("opencl-kd", "opencl-bvh", "opencl-cwbvh"):
            for dev in ("mitsuba-device", "mitsuba-device-hits"):
                if (name, s) in kern and (dev, s) in by:
                    ratios[f"{name} kernel/{dev}@{s}"] = kern[(name, s)] / by[(dev, s)]
                if (name, s) in kern and (dev, s) in kern:  # device clock against device clock
                    ratios[f"{name} kernel/{dev} kernel@{s}"] = kern[(name, s)] / kern[(dev, s)]
        if ("opencl-kd", s) in kern and ("opencl", s) in by:
            ratios[f"opencl-kd kernel/opencl@{s}"] = kern[("opencl-kd", s)] / by[("opencl", s)]
        if ("opencl-bvh", s) in kern and ("opencl-kd", s) in kern:
            ratios[f"opencl-bvh kernel/opencl-kd kernel@{s}"] = kern[("opencl-bvh", s)] / kern[("opencl-kd", s)]
        if ("opencl-cwbvh", s) in kern and ("opencl-bvh", s) in kern:
            ratios[f"opencl-cwbvh kernel/opencl-bvh kernel@{s}"] = kern[("opencl-cwbvh", s)] / kern[("opencl-bvh", s)]
    out["ratios"] = ratios
    for k, v in ratios.items():
        print(f"ratio {k}: {v:.2f}x", flush=True)
    out["command"] = " ".join([Path(sys.executable).name, *sys.argv])
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1, default=str))
        print(f"wrote {args.json}", flush=True)
    if args.markdown:
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(markdown(out))
        print(f"wrote {args.markdown}", flush=True)
    return 0


def markdown(out: dict) -> str:
    """A short write-up of one run (for reports/): devices, a throughput table, ratios, agreement."""
    lines = [f"# OpenCL renderers on {out['mesh'].split('/')[-1]} ({out['triangles']} triangles)", "",
             f"Command: `{out.get('command', '')}`  ", f"Host: {out['host']}, Python {out['python']}  ",
             "OpenCL devices: " + ("; ".join(out["opencl_devices"]) or "none") + "  ",
             f"ICD: {out['icd'] or 'registered by the system'}", ""]
    for name, b in out["builds"].items():
        ex = b.get("extra", {})
        facts = ", ".join(f"{k} {ex[k]}" for k in ("device", "driver_version", "compute_units", "opencl_version",
                                                      "variant", "work_group_size", "stack_size") if k in ex)
        lines.append(f"- **{name}**: build {b['build_wall_s']:.2f} s (compile {b.get('compile_s')}, "
                     f"upload {ex.get('upload_s')}), depth {b.get('max_depth')}; {facts}")
        if "kernel" in ex:
            lines.append(f"  - kernel: {ex['kernel']}")
    lines += ["", "| renderer | rays | Mrays/s (intersect wall) | Mrays/s (kernel only) | ms |", "|---|---:|---:|---:|---:|"]
    for r in out["rows"]:
        k = f"{r['kernel_mrays_per_s']:.4g}" if "kernel_mrays_per_s" in r else ""
        note = " (subset)" if r.get("subset") else ""
        lines.append(f"| {r['renderer']} @ {r['size']}² | {r['rays']}{note} | {r['mrays_per_s']:.4g} | {k} | "
                     f"{r['intersect_s'] * 1e3:.2f} |")
    if out.get("wg_sweep"):
        lines += ["", "Work-group sweep (opencl-kd): " + ", ".join(
            f"{r['work_group_size']}: {r['mrays_per_s']:.1f} ({r.get('kernel_mrays_per_s', 0):.1f} kernel)"
            for r in out["wg_sweep"])]
    if out.get("opencl_kd_counters"):
        lines += ["", f"opencl-kd counters: {out['opencl_kd_counters']}"]
    lines += ["", "Ratios: " + (", ".join(f"{k} {v:.2f}x" for k, v in out["ratios"].items()) or "none")]
    for k, v in out["agreement"].items():
        lines.append(f"Agreement {k}: {v}")
    for k, v in out["errors"].items():
        lines.append(f"Error {k}: {v}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
