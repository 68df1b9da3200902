"""Regression gate: compare a results store with a baseline store, fail on worse speed or error.

    raybench gate RESULTS --baseline BASELINE [--max-slowdown 0.25] [--max-error-increase 1e-4]

Cells are matched by what they measure — (scene, triangles, renderer, params, width, height) —
not by ``cell_id``, so a baseline from another run, output folder or suite file of the same
matrix still matches. Only the latest row of each cell on each side is compared.

A cell regresses when
- it was ``ok`` in the baseline and is not ``ok`` now (a crash or timeout is the worst slowdown);
- its throughput (``mrays_per_s``, the median over repeats) fell by more than ``max_slowdown``
  (default 25 %: timings on shared 2-core CI machines vary by 10-20 % run to run, so a tighter
  default would fail on noise; tighten it on a quiet machine);
- its error grew: ``hit_mismatch`` or ``occ_mismatch`` by more than ``max_error_increase``
  (absolute fraction of rays), or ``nan_count`` rose at all (NaN is never acceptable).
Cells only on one side are listed as ``new`` / ``gone`` but do not fail the gate; a gate with
no matched cells fails, because it would otherwise pass vacuously.

Like report, the gate reads stored results only and never imports the runner.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from harness.store import results
from harness.errors import UserError

KEY = ["scene", "triangles", "renderer", "params", "width", "height"]


@dataclass(frozen=True)
class Thresholds:
    max_slowdown: float = 0.25
    max_error_increase: float = 1e-4


def _side(df: pd.DataFrame) -> pd.DataFrame:
    df = results.latest(df)
    missing = [k for k in KEY if k not in df.columns]
    if missing:
        raise UserError(f"results store lacks columns {missing}; re-run the suite with this raybench.")
    return df.drop_duplicates(KEY, keep="last").set_index(KEY)


def _num(row: pd.Series, col: str) -> float:
    v = row.get(col)
    try:
        v = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return v


def compare(current: pd.DataFrame, baseline: pd.DataFrame, th: Thresholds = Thresholds()) -> pd.DataFrame:
    """One row per cell on either side: verdict (ok | regressed | new | gone) and reasons."""
    cur, base = _side(current), _side(baseline)
    rows = []
    for key in cur.index.union(base.index):
        label = dict(zip(KEY, key))
        name = (cur.loc[key] if key in cur.index else base.loc[key]).get("label") or label["renderer"]
        out = {"scene": label["scene"], "label": name, "verdict": "ok", "reasons": "",
               "speed_ratio": np.nan, "baseline_mrays": np.nan, "current_mrays": np.nan}
        if key not in base.index:
            out["verdict"] = "new"
            rows.append(out)
            continue
        if key not in cur.index:
            out["verdict"] = "gone"
            rows.append(out)
            continue
        c, b = cur.loc[key], base.loc[key]
        reasons = []
        if b["status"] == "ok" and c["status"] != "ok":
            reasons.append(f"status {b['status']} -> {c['status']}")
        if b["status"] == "ok" and c["status"] == "ok":
            bm, cm = _num(b, "mrays_per_s"), _num(c, "mrays_per_s")
            out.update(baseline_mrays=bm, current_mrays=cm)
            if bm > 0 and np.isfinite(cm):
                out["speed_ratio"] = cm / bm
                if cm < (1.0 - th.max_slowdown) * bm:
                    reasons.append(f"throughput {bm:.3g} -> {cm:.3g} Mrays/s ({cm / bm - 1:+.0%})")
            for col in ("hit_mismatch", "occ_mismatch"):
                be, ce = _num(b, col), _num(c, col)
                if np.isfinite(ce) and ce > (be if np.isfinite(be) else 0.0) + th.max_error_increase:
                    reasons.append(f"{col} {be:.3g} -> {ce:.3g}")
            bn, cn = _num(b, "nan_count"), _num(c, "nan_count")
            if np.isfinite(cn) and cn > (bn if np.isfinite(bn) else 0.0):
                reasons.append(f"nan_count {bn:g} -> {cn:g}")
        if reasons:
            out["verdict"] = "regressed"
            out["reasons"] = "; ".join(reasons)
        rows.append(out)
    return pd.DataFrame(rows)


def gate(current: str | Path, baseline: str | Path, th: Thresholds = Thresholds()) -> tuple[bool, pd.DataFrame]:
    """(passed, comparison table) for two store folders."""
    table = compare(results.load(current), results.load(baseline), th)
    matched = table["verdict"].isin(["ok", "regressed"]).sum()
    if matched == 0:
        raise UserError(f"{current} and {baseline} share no cell (same scene, renderer, params and "
                        "resolution); gate against a baseline of the same suite.")
    return bool((table["verdict"] != "regressed").all()), table


def register(sub) -> None:
    s = sub.add_parser("gate", help="fail (exit 1) when RESULTS is slower or less accurate than BASELINE")
    s.add_argument("results", type=Path)
    s.add_argument("--baseline", type=Path, required=True)
    s.add_argument("--max-slowdown", type=float, default=Thresholds.max_slowdown,
                   help="allowed throughput drop as a fraction (default %(default)s)")
    s.add_argument("--max-error-increase", type=float, default=Thresholds.max_error_increase,
                   help="allowed absolute increase of hit/occlusion mismatch fractions (default %(default)s)")
    s.set_defaults(func=_cmd_gate)


def _cmd_gate(args) -> int:
    from rich.console import Console
    from rich.table import Table

    if not 0 <= args.max_slowdown < 1:
        raise UserError(f"--max-slowdown: expected a fraction in [0, 1), got {args.max_slowdown}")
    passed, table = gate(args.results, args.baseline, Thresholds(args.max_slowdown, args.max_error_increase))
    t = Table(title=f"raybench gate: {args.results} vs {args.baseline}")
    for col in ("scene", "label", "verdict", "speed_ratio", "reasons"):
        t.add_column(col)
    for _, r in table.iterrows():
        style = {"regressed": "red", "ok": "green"}.get(r["verdict"], "yellow")
        ratio = "" if not np.isfinite(r["speed_ratio"]) else f"{r['speed_ratio']:.2f}x"
        t.add_row(str(r["scene"]), str(r["label"]), f"[{style}]{r['verdict']}[/{style}]", ratio, r["reasons"])
    Console(width=160).print(t)
    n_bad = int((table["verdict"] == "regressed").sum())
    print(f"gate: {'passed' if passed else 'FAILED'} ({n_bad} regressed of "
          f"{int(table['verdict'].isin(['ok', 'regressed']).sum())} matched cells)")
    return 0 if passed else 1
