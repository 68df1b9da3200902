"""Hard-case table: every available renderer on every case of ``scenes.hardcases``.

``run_hardcases(renderers=None, cases=None) -> pandas.DataFrame`` (one row per case x renderer)
and ``format_table(df)`` (the case x renderer table of leak / false-hit / NaN rates / t error).
From a shell: ``python -m harness.run.hardcases [--renderer NAME ...] [--case NAME ...]``.

Choices and reasons:

- Ground truth is the float64 ``oracle`` through the registry (this module never imports a
  renderer); the cases' closed-form expectations (``must_hit``, ``must_miss``, ``t_exact``) are
  checked *as well*, so a wrong oracle shows up as oracle rows with non-zero closed-form columns.
- Each renderer runs in its own subprocess (``isolate=True``, the default): some backends abort
  the process (LLVM, OpenCL drivers), and one crash must cost one row, not the table.
- Column meanings (fractions of the case's rays unless stated):
  ``leak`` rays that went through the surface: the oracle hits and the renderer misses, or
  returns a farther triangle that is no tie (``harness.analyze.metrics``: on a closed mesh a
  crack shows as the far wall, never as a miss); ``leak_edge`` false misses within 1e-4
  (barycentric) of an edge;
  ``false_hit``; ``nan`` rays with NaN/inf outputs (count); ``prim_mismatch``; ``t_rel_p99`` and
  ``t_rel_max`` relative t error vs the oracle; ``closed_leak`` misses among ``must_hit`` rays
  (fraction of those); ``closed_false_hit`` hits among ``must_miss`` rays; ``t_exact_rel_max``
  vs the closed-form t; ``t_ideal_rel_p50/p99`` (case 6) vs the unrounded float64 mesh and rays,
  i.e. float32 storage loss plus arithmetic; ``occ_mismatch`` occluded() vs the oracle's occluded() on the case rays.
  Shadow cases add ``acne_<method>`` (blocked although the light is visible) and
  ``leak_<method>`` (passes although the plate blocks), fractions of that method's shadow rays,
  for the two ``harness.pipeline.offset_origins`` methods.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import traceback

import numpy as np

from harness.analyze import metrics
from harness import pipeline, registry
from harness.contract import Hits, RayBatch
from scenes import hardcases

REFERENCE = "oracle"
OFFSETS = pipeline.OFFSET_METHODS  # ("scale-aware", "epsilon")


def case_batch(case: hardcases.HardCase) -> RayBatch:
    """The case's rays as a RayBatch (copied, so a renderer that mutates rays cannot leak it)."""
    return RayBatch(*(np.array(a, copy=True) for a in case.rays))


def _closed_form(case: hardcases.HardCase, hits: Hits) -> dict:
    e = case.expect
    hit = (hits.prim >= 0) & ~metrics.nan_rays(hits)
    out = {}
    mh = e.get("must_hit")
    out["closed_leak"] = float(np.mean(~hit[mh])) if mh is not None and mh.any() else float("nan")
    mm = e.get("must_miss")
    out["closed_false_hit"] = float(np.mean(hit[mm])) if mm is not None and mm.any() else float("nan")
    te = e.get("t_exact")
    if te is not None:
        k = ~np.isnan(te) & hit
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = np.abs(hits.t[k].astype(np.float64) - te[k]) / np.abs(te[k])
        out["t_exact_rel_max"] = float(rel.max()) if k.any() else float("nan")
    else:
        out["t_exact_rel_max"] = float("nan")
    ti = e.get("t_ideal")
    if ti is not None:
        k = np.isfinite(ti) & hit
        rel = np.abs(hits.t[k].astype(np.float64) - ti[k]) / np.abs(ti[k])
        out["t_ideal_rel_p50"] = float(np.median(rel)) if k.any() else float("nan")
        out["t_ideal_rel_p99"] = float(np.percentile(rel, 99)) if k.any() else float("nan")
    return out


def _shadow_rates(case: hardcases.HardCase, rend, rays: RayBatch, hits: Hits) -> dict:
    out = {}
    truth = case.expect["shadow_blocked"]
    for method in OFFSETS:
        sh = pipeline.shadow_rays(case.scene, rays, hits, method)
        occ = np.asarray(rend.occluded(sh.batch), bool) if len(sh) else np.zeros(0, bool)
        t = truth[sh.ray_index]
        key = method.replace("-", "_")
        n = max(len(sh), 1)
        out[f"acne_{key}"] = float(np.count_nonzero(occ & ~t)) / n
        out[f"leak_{key}"] = float(np.count_nonzero(~occ & t)) / n
        out[f"shadow_rays_{key}"] = int(len(sh))
    return out


def evaluate_renderer(name: str, params: dict | None = None, cases: list[str] | None = None) -> list[dict]:
    """Rows for renderer ``name`` on ``cases`` (default: all), in this process."""
    cases = list(cases or hardcases.HARD_CASES)
    avail = registry.probe(name) if name != REFERENCE else registry.probe(REFERENCE)
    base = {"renderer": name, "params": json.dumps(params or {}, sort_keys=True)}
    if not avail.available:
        return [{**base, "case": c, "status": "unavailable", "error": avail.describe()} for c in cases]
    ref = registry.create(REFERENCE)
    rend = ref if name == REFERENCE and not params else registry.create(name, params)
    rows = []
    for cname in cases:
        case = hardcases.get_case(cname)
        row = {**base, "case": cname, "group": case.group, "n_rays": len(case.rays), "status": "ok", "error": ""}
        try:
            rays = case_batch(case)
            ref.build(case.scene)
            ref_hits = ref.intersect(rays)
            ref_occ = ref.occluded(rays)
            if rend is not ref:
                rend.build(case.scene)
            hits = rend.intersect(rays)
            occ = np.asarray(rend.occluded(rays), bool)
            m = metrics.ray_agreement(case.scene, rays, ref_hits, hits)
            row.update(leak=m["leak"], leak_edge=m["false_miss_edge"], false_hit=m["false_hit"],
                       nan=m["nan_count"], prim_mismatch=m["prim_mismatch"], prim_tie=m["prim_tie"],
                       t_rel_p99=m["t_rel_p99"], t_rel_max=m["t_rel_max"])
            row.update(_closed_form(case, hits))
            row["occ_mismatch"] = metrics.occlusion_agreement(ref_occ, occ)["occ_mismatch"]
            if case.kind == "shadow":
                row.update(_shadow_rates(case, rend, rays, hits))
        except Exception as exc:  # one failing case is one failed row, never a lost table
            row.update(status="failed", error=f"{type(exc).__name__}: {exc}"[:300])
            traceback.print_exc(file=sys.stderr)
        rows.append(row)
    rend.close()
    if ref is not rend:
        ref.close()
    return rows


def run_hardcases(renderers=None, cases: list[str] | None = None, isolate: bool = True):
    """DataFrame of every renderer (default: all registered) on every hard case.

    renderers : list of names or (name, params) pairs; cases : list of case names (default all).
    isolate : run each renderer in a subprocess (a crash becomes a ``crashed`` row).
    """
    import pandas as pd

    specs = [(r, {}) if isinstance(r, str) else (r[0], dict(r[1])) for r in (renderers or registry.names())]
    cases = list(cases or hardcases.HARD_CASES)
    rows: list[dict] = []
    for name, params in specs:
        if not isolate:
            rows += evaluate_renderer(name, params, cases)
            continue
        cmd = [sys.executable, "-m", "harness.run.hardcases", "--one", name, "--params", json.dumps(params),
               "--json", *sum((["--case", c] for c in cases), [])]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        line = next((ln for ln in reversed(proc.stdout.splitlines()) if ln.startswith("[")), None)
        if proc.returncode != 0 or line is None:
            tail = (proc.stderr.strip().splitlines() or ["no output"])[-1][:300]
            rows += [{"renderer": name, "params": json.dumps(params, sort_keys=True), "case": c,
                      "status": "crashed", "error": f"exit {proc.returncode}: {tail}"} for c in cases]
        else:
            rows += json.loads(line)
    return pd.DataFrame(rows)


def _pct(x) -> str:
    if x is None or (isinstance(x, float) and np.isnan(x)):
        return "-"
    return "0" if x == 0 else (f"{100 * x:.2g}%" if x >= 1e-4 else f"{100 * x:.1e}%")


def format_table(df) -> str:
    """Case x renderer table; each cell ``leak / false-hit / NaN count / t_rel_max``."""
    import pandas as pd

    def cell(r) -> str:
        if r.get("status") != "ok":
            return str(r.get("status"))
        terr = r.get("t_rel_max")
        terr = "-" if terr is None or np.isnan(terr) else f"{terr:.0e}"
        return f"{_pct(r['leak'])}/{_pct(r['false_hit'])}/{int(r['nan'])}/{terr}"

    df = df.copy()
    df["label"] = df["renderer"] + np.where(df["params"].isin(["{}", ""]), "", " " + df["params"])
    df["cell"] = [cell(r) for r in df.to_dict("records")]
    tab = df.pivot_table(index="case", columns="label", values="cell", aggfunc="first", sort=False)
    lines = ["cells: leak / false hit / NaN rays / max relative t error, all vs the float64 oracle",
             tab.to_string()]
    if "closed_leak" in df:
        closed = df.pivot_table(index="case", columns="label", values="closed_leak", aggfunc="first", sort=False)
        lines += ["", "closed-form leak rate (misses among rays that must hit):",
                  closed.map(_pct).to_string()]
    if "t_ideal_rel_p99" in df:
        ideal = df[df["t_ideal_rel_p99"].notna()]
        if len(ideal):
            tab = ideal.pivot_table(index="case", columns="label", values="t_ideal_rel_p99", aggfunc="first",
                                    sort=False)
            lines += ["", "case 6: p99 relative t error vs the unrounded float64 mesh and rays "
                      "(float32 storage + arithmetic):", tab.map(lambda x: f"{x:.1e}").to_string()]
    shadow_cols = [c for c in df.columns if c.startswith(("acne_", "leak_")) and c != "leak_edge"]
    if shadow_cols:
        sh = df[df["status"].eq("ok") & df[shadow_cols[0]].notna()]
        if len(sh):
            sh = sh.set_index(["case", "label"])[sorted(shadow_cols)].map(_pct)
            lines += ["", "shadow cases: acne / leak rate per offset method:", sh.to_string()]
    return "\n".join(lines)


def store_table(root) -> str:
    """Case × renderer table (leak / false hit / NaN rays) of a ``configs/hardcases.yaml`` store.

    Reads the results store only (like report and gate): leak = the ``leak`` column, the
    fraction of the case's rays that went through the surface (missed, or a farther triangle
    that is no tie; rows stored before that column existed fall back to false_miss); cells that
    are not ok show their status.
    """
    import pandas as pd

    from harness.store import results

    df = results.latest(results.load(root))
    df = df[df["role"] != "reference"] if "role" in df else df
    if df.empty:
        return "(no cells)"

    def cell(r) -> str:
        if r["status"] != "ok":
            return str(r["status"])
        nan = int(r["nan_count"]) if pd.notna(r["nan_count"]) else 0
        leak = r.get("leak")
        leak = r["false_miss"] if leak is None or pd.isna(leak) else leak
        return f"{_pct(leak)}/{_pct(r['false_hit'])}/{nan}"

    df = df.assign(value=df.apply(cell, axis=1), label=df["label"].fillna(df["renderer"]))
    order = list(dict.fromkeys(df["scene"]))
    table = df.pivot_table(index="scene", columns="label", values="value", aggfunc="last", sort=False)
    table = table.reindex(order)[list(dict.fromkeys(df["label"]))]
    return ("cells: leak / false hit / NaN rays, vs the suite's reference\n"
            + table.to_string())


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m harness.run.hardcases", description=__doc__.splitlines()[0])
    ap.add_argument("--renderer", action="append", help="renderer name (repeatable; default all)")
    ap.add_argument("--case", action="append", help="case name (repeatable; default all)")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    ap.add_argument("--params", default="{}", help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--csv", help="also write the rows to this CSV file")
    ap.add_argument("--store", help="tabulate a results store of configs/hardcases.yaml instead of running")
    args = ap.parse_args(argv)
    if args.store:
        print(store_table(args.store))
        return
    if args.one:
        rows = evaluate_renderer(args.one, json.loads(args.params), args.case)
        print(json.dumps(rows, default=float), flush=True)
        return
    df = run_hardcases(args.renderer, args.case)
    if args.csv:
        df.to_csv(args.csv, index=False)
    print(format_table(df))


if __name__ == "__main__":
    main()
