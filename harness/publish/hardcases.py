"""The hard-case tables of a ``configs/hardcases.yaml`` store, from the store alone.

``store_table(root)``: case × renderer cells of leak / false hit / NaN rays against the suite's
reference, then the closed-form leak rate (misses among rays that must hit: it judges the
reference too), the far and scaled spheres' p99 t error against the unrounded float64 mesh, and
the shadow cases' acne / leak rates of both offset methods — the columns each hardcase cell
stores (``harness.run.hardcases``). Cells that are not ok show their status; the reference is
no column of the first table (it agrees with itself) but is one of the closed-form tables.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from harness.store import results

SHADOW_COLUMNS = ("acne_scale_aware", "leak_scale_aware", "acne_epsilon", "leak_epsilon")


def pct(x) -> str:
    if x is None or (isinstance(x, float) and np.isnan(x)) or x is pd.NA:
        return "-"
    return "0" if x == 0 else (f"{100 * x:.2g}%" if x >= 1e-4 else f"{100 * x:.1e}%")


def _cell(r) -> str:
    if r["status"] != "ok":
        return str(r["status"])
    nan = int(r["nan_count"]) if pd.notna(r.get("nan_count")) else 0
    leak = r.get("leak")
    leak = r.get("false_miss") if leak is None or pd.isna(leak) else leak  # rows stored before 'leak'
    return f"{pct(leak)}/{pct(r.get('false_hit'))}/{nan}"


def _pivot(df: pd.DataFrame, values: str, order: list[str]) -> pd.DataFrame:
    table = df.pivot_table(index="scene", columns="label", values=values, aggfunc="last", sort=False)
    return table.reindex([s for s in order if s in table.index])[
        [c for c in dict.fromkeys(df["label"]) if c in table.columns]]


def store_table(root) -> str:
    df = results.latest(results.load(root))
    if df.empty:
        return "(no cells)"
    df = df.assign(label=df["label"].fillna(df["renderer"]))
    order = list(dict.fromkeys(df["scene"]))
    cells = df[df["role"] != "reference"] if "role" in df else df
    lines = ["cells: leak / false hit / NaN rays, vs the suite's reference"]
    if len(cells):
        lines.append(_pivot(cells.assign(value=cells.apply(_cell, axis=1)), "value", order).to_string())
    ok = df[df["status"] == "ok"]
    if "closed_leak" in ok and ok["closed_leak"].notna().any():
        part = ok[ok["closed_leak"].notna()]
        lines += ["", "closed-form leak rate (misses among rays that must hit; the reference included):",
                  _pivot(part.assign(value=part["closed_leak"].map(pct)), "value", order).to_string()]
    if "t_ideal_rel_p99" in ok and ok["t_ideal_rel_p99"].notna().any():
        part = ok[ok["t_ideal_rel_p99"].notna()]
        lines += ["", "p99 relative t error vs the unrounded float64 mesh and rays (float32 storage + arithmetic):",
                  _pivot(part.assign(value=part["t_ideal_rel_p99"].map(lambda x: f"{x:.1e}")), "value",
                         order).to_string()]
    shadow = [c for c in SHADOW_COLUMNS if c in ok]
    if shadow and ok[shadow[0]].notna().any():
        part = ok[ok[shadow[0]].notna()].set_index(["scene", "label"])[shadow].map(pct)
        lines += ["", "shadow cases: acne / leak rate per offset method:", part.to_string()]
    return "\n".join(lines)
