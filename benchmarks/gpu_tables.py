"""Markdown tables of the GPU suites, read from their stores: traversal throughput per ray set ×
structure × image size, and ratios between structures with bootstrap intervals.

Why a script, not a suite: it sets several GPU suites' stores (three image sizes) side by side in
one table; every figure it prints is read from those stores.

    python benchmarks/gpu_tables.py reports/gpu/store/gpu-raysets-512 reports/gpu/store/gpu-raysets \\
        reports/gpu/store/gpu-raysets-2048 --ratios reports/gpu/store/gpu --bench reports/gpu/raw/X.json

Each figure comes from a store's ``cells.parquet`` (the latest ``ok`` row of each cell) and its
``runs/*.json`` (date, commit, machine); every throughput is named with its clock
(``traverse_clock``: ``device`` = OpenCL profiling events or Dr.Jit's kernel history, ``host`` =
wall time). A table never sets a device figure beside a host one without saying so in its cell.

Choices and reasons:
- Throughput: ``traverse_mrays_per_s`` (rays of the cell, camera rays and their shadow rays
  for ``primary``) and, for camera cells, the closest-hit phase alone
  (``rays / traverse_intersect_s``), the figure ``bench_opencl.py`` times.
- Ratios A/B: median of A's timed samples over median of B's (``traverse_samples_s``, same
  rays, same run); the interval is a percentile bootstrap (each side resampled on its own,
  ``--boot`` resamples, fixed seed), 95 %. Against a target the verdict is ``met`` when the
  interval's low end reaches it, ``missed`` when its high end stays below, else ``undecided``.
  Paired per-round ratios were considered (the runner's rounds interleave the cells), but a
  round is not a matched unit on a GPU that runs one cell at a time, so the sides are resampled
  independently.
- Counters (nodes, boxes, triangles per ray) are the untimed counter pass of each cell, on the
  cell's own rays (camera rays only for ``primary``).
- ``--bench``: ``bench_opencl.py``'s JSON of the same machine; its kernel-clock Mrays/s at the
  suite's size is set beside the suite's closest-hit phase (the cross-check of the suites).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

STRUCT_ORDER = ("opencl-kd", "opencl-bvh", "opencl-cwbvh", "mitsuba")
SET_ORDER = ("primary", "shadow", "random", "ao")


def load_store(path: Path) -> tuple[pd.DataFrame, list[dict]]:
    cells = pd.read_parquet(path / "cells.parquet")
    runs = [json.loads(p.read_text()) for p in sorted((path / "runs").glob("*.json"))]
    ok = cells[cells["status"] == "ok"].copy()
    # the latest row of each cell (a resumed or re-run cell keeps its older rows in the store)
    ok = ok.sort_values("started_at").groupby("cell_id", as_index=False).tail(1)
    return ok, runs


def run_facts(runs: list[dict]) -> str:
    out = []
    for r in runs:
        m = r.get("machine") or {}
        gpus = m.get("gpus") or m.get("nvidia_smi") or ""
        if isinstance(gpus, list):
            gpus = "; ".join(map(str, gpus))
        out.append(f"run {r.get('run_id', '?')} started {r.get('started_at', '?')}, commit "
                   f"`{m.get('git_commit', '?')}`, machine {m.get('label') or m.get('name', '?')}"
                   + (f" ({gpus})" if gpus else ""))
    return "; ".join(out)


def samples(row, column: str = "traverse_samples_s") -> np.ndarray:
    value = row.get(column) if hasattr(row, "get") else row[column]
    if value is None or (np.isscalar(value) and pd.isna(value)):
        return np.zeros(0)
    s = np.asarray(value, dtype=float)
    return s[np.isfinite(s) & (s > 0)]


def boot_ratio(a: np.ndarray, b: np.ndarray, n: int, seed: int = 1) -> tuple[float, float, float]:
    """Median(b)/median(a) as a speed ratio of A over B (times: lower is faster), and its 95 %
    percentile-bootstrap interval."""
    rng = np.random.default_rng(seed)
    point = float(np.median(b) / np.median(a))
    ra = np.median(rng.choice(a, size=(n, a.size)), axis=1)
    rb = np.median(rng.choice(b, size=(n, b.size)), axis=1)
    lo, hi = np.percentile(rb / ra, [2.5, 97.5])
    return point, float(lo), float(hi)


def verdict(lo: float, hi: float, target: float) -> str:
    return "met" if lo >= target else "missed" if hi < target else "undecided"


def structure(row) -> str:
    return row["renderer"]


def fmt(x, nd=3) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "–"
    return f"{x:,.{nd}g}" if abs(x) < 1000 else f"{x:,.0f}"


def gpu_rows(ok: pd.DataFrame) -> pd.DataFrame:
    return ok[ok["renderer"].isin(STRUCT_ORDER) & (ok["role"] != "reference")]


def throughput_table(stores: list[tuple[str, pd.DataFrame, list[dict]]]) -> list[str]:
    """One table per ray set: rows = structure, columns = the stores' sizes, Mrays/s (clock)."""
    lines = []
    sizes = []
    for name, ok, _ in stores:
        g = gpu_rows(ok)
        sizes.append((name, int(g["width"].max()) if len(g) else 0))
    labels = []
    for struct in STRUCT_ORDER:
        for _, ok, _ in stores:
            g = gpu_rows(ok)
            labels += [lb for lb in sorted(set(g.loc[g["renderer"] == struct, "label"])) if lb not in labels]
    for rs in SET_ORDER:
        rows = []
        for struct in labels:
            cells = []
            found = False
            for (name, ok, _), (_, w) in zip(stores, sizes):
                g = gpu_rows(ok)
                if rs == "shadow":
                    sel = g[(g["label"] == struct) & (g["ray_set"] == "primary")]
                else:
                    sel = g[(g["label"] == struct) & (g["ray_set"] == rs)]
                if sel.empty:
                    cells.append("–")
                    continue
                r = sel.iloc[0]
                found = True
                clock = r["traverse_clock"]
                if rs == "primary":
                    v = r["rays"] / r["traverse_intersect_s"] / 1e6
                elif rs == "shadow":
                    v = r["shadow_rays"] / r["traverse_occluded_s"] / 1e6 if r["shadow_rays"] else float("nan")
                else:
                    v = r["traverse_mrays_per_s"]
                cells.append(f"{fmt(v)} ({'dev' if clock == 'device' else clock})")
            if found:
                r0 = None
                for _, ok, _ in stores:
                    g = gpu_rows(ok)
                    s = g[g["label"] == struct]
                    if len(s):
                        r0 = s.iloc[0]
                        break
                bpt = r0["accel_bytes"] / r0["triangles"] if r0 is not None and pd.notna(r0["accel_bytes"]) else float("nan")
                label = r0["label"] if r0 is not None else struct
                rows.append(f"| {label} | {fmt(bpt)} | " + " | ".join(cells) + " |")
        if not rows:
            continue
        what = {"primary": "camera rays, closest hit (rays / traverse_intersect_s)",
                "shadow": "the camera hits' shadow rays, any hit (shadow_rays / traverse_occluded_s)",
                "random": "random set: cosine-hemisphere bounces from surface points, closest hit (traverse_mrays_per_s)",
                "ao": "ao set: short occlusion rays, tmax 5 % of the scene's diagonal, any hit (traverse_mrays_per_s)"}[rs]
        lines += [f"### {rs}: {what}", "",
                  "| structure | accel bytes / triangle | " + " | ".join(f"Mrays/s @ {w}² ({n})" for n, w in sizes) + " |",
                  "|---|---:|" + "---:|" * len(sizes), *rows, ""]
    return lines


TARGETS = (("opencl-cwbvh", "opencl-bvh", "random", 1.5), ("opencl-cwbvh", "opencl-bvh", "primary", 1.0),
           ("opencl-cwbvh", "mitsuba", "primary", 2.0), ("opencl-cwbvh", "mitsuba", "random", 1.5),
           ("opencl-bvh", "mitsuba", "primary", None), ("opencl-kd", "mitsuba", "primary", None),
           ("opencl-cwbvh", "opencl-bvh", "ao", None), ("opencl-bvh", "opencl-kd", "random", None))


def one_label(g: pd.DataFrame) -> pd.DataFrame:
    """One entry per renderer for the ratios: opencl-kd's SAH tree (its default) where a suite
    sweeps the split, else the renderer's only entry."""
    keep = []
    for name, sel in g.groupby("renderer"):
        labels = sorted(set(sel["label"]))
        pick = next((lb for lb in labels if "split=sah" in lb), labels[0])
        keep.append(sel[sel["label"] == pick])
    return pd.concat(keep) if keep else g


def ratio_table(name: str, ok: pd.DataFrame, n_boot: int) -> list[str]:
    g = one_label(gpu_rows(ok))
    lines = [f"| A / B | ray set | A Mrays/s | B Mrays/s | clocks | A/B median [95 % interval] | target | verdict |",
             "|---|---|---:|---:|---|---|---:|---|"]
    for a, b, rs, target in TARGETS:
        ra, rb = g[(g["renderer"] == a) & (g["ray_set"] == rs)], g[(g["renderer"] == b) & (g["ray_set"] == rs)]
        if ra.empty or rb.empty:
            lines.append(f"| {a} / {b} | {rs} | – | – | – | not run | {target or ''} | not run |")
            continue
        ra, rb = ra.iloc[0], rb.iloc[0]
        ca, cb = ra["traverse_clock"], rb["traverse_clock"]
        if ca != cb:  # a device time against a host time is no ratio of the structures
            ratio, v = "–", "clocks differ: not compared"
        else:
            point, lo, hi = boot_ratio(samples(ra), samples(rb), n_boot)
            ratio, v = f"{point:.2f}× [{lo:.2f}, {hi:.2f}]", verdict(lo, hi, target) if target else ""
        lines.append(f"| {a} / {b} | {rs}{' (+ shadow rays)' if rs == 'primary' else ''} | "
                     f"{fmt(ra['traverse_mrays_per_s'])} | {fmt(rb['traverse_mrays_per_s'])} | {ca} / {cb} | "
                     f"{ratio} | {f'≥ {target}×' if target else ''} | {v} |")
    # The camera rays alone (closest hit): from the phase's own samples where the store has
    # them (traverse_intersect_samples_s); rows stored before have the phase's median only, and
    # their ratios say so and have no interval.
    for a, b, target in (("opencl-cwbvh", "opencl-bvh", 1.0), ("opencl-cwbvh", "mitsuba", 2.0),
                         ("opencl-bvh", "mitsuba", None), ("opencl-kd", "mitsuba", None)):
        ra, rb = g[(g["renderer"] == a) & (g["ray_set"] == "primary")], g[(g["renderer"] == b) & (g["ray_set"] == "primary")]
        if ra.empty or rb.empty:
            continue
        ra, rb = ra.iloc[0], rb.iloc[0]
        ca, cb = ra["traverse_clock"], rb["traverse_clock"]
        va, vb = ra["rays"] / ra["traverse_intersect_s"] / 1e6, rb["rays"] / rb["traverse_intersect_s"] / 1e6
        sa, sb = samples(ra, "traverse_intersect_samples_s"), samples(rb, "traverse_intersect_samples_s")
        if ca != cb:
            ratio, v = "–", "clocks differ: not compared"
        elif len(sa) and len(sb):
            point, lo, hi = boot_ratio(sa, sb, n_boot)
            ratio, v = f"{point:.2f}× [{lo:.2f}, {hi:.2f}]", verdict(lo, hi, target) if target else ""
        else:
            ratio = f"{va / vb:.2f}× (medians)"
            v = (("met" if va / vb >= target else "missed") + " on the medians (no interval)") if target else ""
        lines.append(f"| {a} / {b} | primary, camera rays alone | {fmt(va)} | {fmt(vb)} | {ca} / {cb} | {ratio} | "
                     f"{f'≥ {target}×' if target else ''} | {v} |")
    # memory: accel_bytes counts nodes and the triangle-index array alike for the OpenCL BVHs
    ra, rb = g[g["renderer"] == "opencl-cwbvh"], g[g["renderer"] == "opencl-bvh"]
    if len(ra) and len(rb) and pd.notna(ra.iloc[0]["accel_bytes"]) and pd.notna(rb.iloc[0]["accel_bytes"]):
        x = ra.iloc[0]["accel_bytes"] / rb.iloc[0]["accel_bytes"]
        lines.append(f"| opencl-cwbvh / opencl-bvh | accel_bytes (nodes + triangle index) | "
                     f"{fmt(ra.iloc[0]['accel_bytes'])} B | {fmt(rb.iloc[0]['accel_bytes'])} B | – | {x:.2f}× | ≤ 0.6× | "
                     f"{'met' if x <= 0.6 else 'missed'} |")
    return lines


def counters_table(ok: pd.DataFrame) -> list[str]:
    g = one_label(gpu_rows(ok))
    lines = ["| structure | ray set | nodes / ray | boxes / ray | triangles / ray | accel bytes | nodes | max depth |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for rs in SET_ORDER:
        for struct in STRUCT_ORDER:
            sel = g[(g["renderer"] == struct) & (g["ray_set"] == rs)]
            if sel.empty:
                continue
            r = sel.iloc[0]
            lines.append(f"| {r['label']} | {rs} | {fmt(r.get('nodes_per_ray'))} | {fmt(r.get('boxes_per_ray'))} | "
                         f"{fmt(r.get('tris_per_ray'))} | {fmt(r.get('accel_bytes'))} | {fmt(r.get('nodes'))} | "
                         f"{fmt(r.get('max_depth'))} |")
    return lines


def bench_table(ok: pd.DataFrame, bench: dict) -> list[str]:
    """The suite's closest-hit phase at its size beside bench_opencl.py's kernel figure."""
    g = one_label(gpu_rows(ok))
    cam = g[g["ray_set"] == "primary"]
    lines = ["| renderer | size | suite traverse_mrays_per_s (camera + shadow) | suite closest-hit phase Mrays/s | "
             "bench_opencl kernel Mrays/s | suite closest-hit / bench | within 15 % |",
             "|---|---:|---:|---:|---:|---:|---|"]
    bench_name = {"opencl-kd": "opencl-kd", "opencl-bvh": "opencl-bvh", "opencl-cwbvh": "opencl-cwbvh",
                  "mitsuba": "mitsuba-device-hits"}
    for struct in STRUCT_ORDER:
        sel = cam[cam["renderer"] == struct]
        if sel.empty:
            continue
        r = sel.iloc[0]
        size = int(r["width"])
        row = next((x for x in bench.get("rows", []) if x["renderer"] == bench_name[struct] and x["size"] == size), None)
        phase = r["rays"] / r["traverse_intersect_s"] / 1e6
        if row is None or "kernel_mrays_per_s" not in row:
            lines.append(f"| {r['label']} | {size} | {fmt(r['traverse_mrays_per_s'])} ({r['traverse_clock']}) | "
                         f"{fmt(phase)} ({r['traverse_clock']}) | not run | – | – |")
            continue
        k = row["kernel_mrays_per_s"]
        lines.append(f"| {r['label']} | {size} | {fmt(r['traverse_mrays_per_s'])} ({r['traverse_clock']}) | "
                     f"{fmt(phase)} ({r['traverse_clock']}) | {fmt(k)} (device) | {phase / k:.2f} | "
                     f"{'yes' if abs(phase / k - 1) <= 0.15 else 'no'} |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stores", nargs="*", type=Path, help="stores for the throughput tables (one size each)")
    ap.add_argument("--ratios", type=Path, action="append", default=[],
                    help="store whose cells give the ratio and counter tables (repeatable)")
    ap.add_argument("--bench", type=Path, help="bench_opencl.py JSON of the same machine")
    ap.add_argument("--boot", type=int, default=4000)
    ap.add_argument("-o", "--output", type=Path)
    args = ap.parse_args(argv)
    lines = []
    loaded = []
    for p in args.stores:
        ok, runs = load_store(p)
        loaded.append((p.name, ok, runs))
    if loaded:
        lines += ["## Throughput per ray set × structure × size (device clock unless marked)", ""]
        lines += [f"- `{n}`: {run_facts(r)}" for n, _, r in loaded] + [""]
        lines += throughput_table(loaded)
    for p in args.ratios:
        ok, runs = load_store(p)
        lines += [f"## Ratios and counters: `{p.name}`", "", f"- {run_facts(runs)}", ""]
        lines += ratio_table(p.name, ok, args.boot) + [""] + counters_table(ok) + [""]
        if args.bench:
            lines += ["### The suite against bench_opencl.py", ""]
            lines += bench_table(ok, json.loads(args.bench.read_text())) + [""]
    text = "\n".join(lines) + "\n"
    if args.output:
        args.output.write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
