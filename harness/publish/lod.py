"""Levels of detail in a report: per scene, each level's image error against the full mesh beside
its build, memory and traversal cost, and the coarsest level within the suite's FLIP budget.

Rows are the store's levels of detail (``lod`` not null, written for a YAML ``scenes[].lod``);
they are grouped by the scene entry they come from (``lod_of``), suite and machine.

Choices and reasons:
- A level's error is the **worst** ``lod_flip_mean`` over its ok cells (every renderer's image
  against the full mesh's reference image), so the level chosen is good enough whichever of
  the suite's structures draws it. The reference renderer's image alone was rejected: it would
  hide a renderer that draws the coarse mesh worse than the oracle does.
- The chosen level is the smallest fraction whose error is within the budget
  (``lod_flip_budget``, read from the run's stored suite configuration). A level without a
  measured error (its cells failed, or the full reference did not finish) is never chosen.
- Savings are ratios level ÷ full of ``build_s``, ``accel_bytes`` and ``traverse_s`` of the same
  renderer variant on the same machine, measured in one run; a ratio below 1 is what the
  coarser mesh saves. The reference renderer is left out of the savings (it is the judge, not
  a structure the suite compares), but its image counts in the error.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from harness.publish.tables import OK, Machine, Table, TCell, Footnotes, order_variants, status_cell, fmt

# The budget when a run's stored configuration does not name one (the suite key's default).
DEFAULT_FLIP_BUDGET = 0.05


def _num(row, col) -> float:
    v = row.get(col) if row is not None else None
    try:
        v = float(v)
    except (TypeError, ValueError):
        return math.nan
    return v


def _psnr(db: float) -> str:
    """An identical image has infinite PSNR: say so rather than print a blank."""
    return "∞ (identical)" if db == math.inf else fmt(db)


def flip_budget(runs: dict[str, dict], run_ids) -> float:
    """``lod_flip_budget`` of the latest of ``run_ids`` that stored one, else the default."""
    for rid in reversed(list(run_ids)):
        conf = (runs.get(rid) or {}).get("suite_config") or {}
        if conf.get("lod_flip_budget") is not None:
            return float(conf["lod_flip_budget"])
    return DEFAULT_FLIP_BUDGET


def level_errors(group: pd.DataFrame) -> pd.Series:
    """lod fraction -> worst ``lod_flip_mean`` over the level's ok cells (NaN when none measured),
    finest level first."""
    ok = group[group["status"] == OK]
    flips = pd.to_numeric(ok["lod_flip_mean"], errors="coerce")
    worst = flips.groupby(pd.to_numeric(ok["lod"], errors="coerce")).max()
    levels = sorted(pd.to_numeric(group["lod"], errors="coerce").dropna().unique(), reverse=True)
    return worst.reindex(levels)


def choose_level(group: pd.DataFrame, budget: float) -> float | None:
    """The coarsest lod fraction of ``group`` (one scene entry's rows) whose worst FLIP against
    the full mesh is ≤ ``budget``; None when no level has a measured error within it."""
    errors = level_errors(group)
    within = [float(f) for f, e in errors.items() if np.isfinite(e) and e <= budget]
    return min(within) if within else None


def savings(group: pd.DataFrame, level: float) -> list[dict]:
    """Per renderer variant (the reference left out): level ÷ full ratios of build_s,
    accel_bytes and traverse_s, with the absolute values."""
    ok = group[(group["status"] == OK) & (group["role"] != "reference")]
    lods = pd.to_numeric(ok["lod"], errors="coerce")
    out = []
    for v in order_variants(ok):
        full = ok[(ok["variant"] == v) & (lods == 1.0)]
        lev = ok[(ok["variant"] == v) & (lods == level)]
        if full.empty or lev.empty:
            continue
        f, lv = full.iloc[-1], lev.iloc[-1]
        row = {"variant": v}
        for col in ("build_s", "accel_bytes", "traverse_s"):
            a, b = _num(f, col), _num(lv, col)
            row[col] = (b, a)
            row[f"{col}_ratio"] = b / a if np.isfinite(a) and a > 0 and np.isfinite(b) else math.nan
        out.append(row)
    return out


def _groups(df: pd.DataFrame):
    lod = df[pd.to_numeric(df.get("lod"), errors="coerce").notna()] if "lod" in df else df.iloc[0:0]
    for (suite, entry, mkey), grp in lod.groupby(["suite", "lod_of", "machine_key"], sort=False, dropna=False):
        yield suite, entry, mkey, grp


def lod_tables(df: pd.DataFrame, machines: dict[str, Machine], runs: dict[str, dict],
               notes: Footnotes) -> list[Table]:
    """The choice table (one row per scene and renderer) and one level table per scene; [] when
    the stores hold no levels of detail."""
    several_suites = df["suite"].nunique() > 1
    several_machines = len(machines) > 1
    choice_rows, level_tables = [], []
    for suite, entry, mkey, grp in _groups(df):
        title = str(entry) + (f" ({suite})" if several_suites else "") + (
            f" @ {machines[mkey].label}" if several_machines and mkey in machines else "")
        budget = flip_budget(runs, grp["run_id"].dropna())
        errors = level_errors(grp)
        chosen = choose_level(grp, budget)
        lods = pd.to_numeric(grp["lod"], errors="coerce")
        tri_of = {}
        for f in errors.index:
            t = pd.to_numeric(grp.loc[lods == f, "triangles"], errors="coerce").dropna()
            tri_of[f] = float(t.iloc[-1]) if len(t) else math.nan

        rows = []
        for f in errors.index:
            lev = grp[lods == f]
            err = errors[f]
            verdict = ("no error measured" if not np.isfinite(err) else
                       ("chosen" if f == chosen else ("within" if err <= budget else "over")))
            if f == chosen and f == min(errors.index):
                verdict += ", the coarsest level listed"
            for v in order_variants(lev):
                r = lev[lev["variant"] == v].iloc[-1]
                head = [TCell(f"{f:g}", "rowhead"), TCell(fmt(tri_of[f]), "num"), TCell(v, "rowhead")]
                if r["status"] != OK:
                    rows.append(head + [status_cell(r, notes)] + [TCell("", "status-blank")] * 5)
                    continue
                rows.append(head + [
                    TCell(fmt(_num(r, "lod_flip_mean")), "num"), TCell(_psnr(_num(r, "lod_psnr")), "num"),
                    TCell(fmt(_num(r, "build_s") * 1000), "num"),
                    TCell(fmt(_num(r, "accel_bytes") / 2**20), "num"),
                    TCell(fmt(_num(r, "traverse_s") * 1000), "num"),
                    TCell(f"{verdict} (worst {fmt(err)})")])
        level_tables.append(Table(
            f"lod-{len(level_tables)}", f"Levels of detail: {title}",
            [("", "level"), ("", "triangles"), ("", "renderer"), ("vs full mesh", "FLIP mean"),
             ("vs full mesh", "PSNR dB"), ("cost", "build ms"), ("cost", "accel MiB"),
             ("cost", "traverse ms"), ("", f"FLIP budget {fmt(budget)}")], rows,
            "Each level is the scene decimated to that fraction of its triangles (quadric edge "
            "collapse), seen from the full mesh's camera. FLIP mean and PSNR compare each renderer's "
            "image with the full mesh's reference image; a level's error is the worst of its "
            "renderers' (shown in the last column). traverse ms: intersect + occluded on rays in the "
            "renderer's memory (median of repeats)."))

        full_tri = tri_of.get(1.0, math.nan)
        if chosen is None:
            choice_rows.append([TCell(title, "rowhead"), TCell(fmt(budget), "num"),
                                TCell("none within budget"), TCell("–", "num"), TCell("–", "num"),
                                TCell("–"), TCell("–", "num"), TCell("–", "num"), TCell("–", "num")])
            continue
        saved = savings(grp, chosen)
        coarsest = " (the coarsest listed)" if chosen == min(errors.index) else ""
        lead = [TCell(title, "rowhead"), TCell(fmt(budget), "num"), TCell(f"{chosen:g}{coarsest}"),
                TCell(f"{fmt(tri_of[chosen])} of {fmt(full_tri)}", "num"), TCell(fmt(errors[chosen]), "num")]
        if not saved:
            choice_rows.append(lead + [TCell("–"), TCell("–", "num"), TCell("–", "num"), TCell("–", "num")])
        for s in saved:
            choice_rows.append(lead + [TCell(s["variant"], "rowhead")] + [
                TCell(f"{fmt(s[f'{c}_ratio'])}×" if np.isfinite(s[f"{c}_ratio"]) else "–", "num",
                      f"{fmt(s[c][0])} of {fmt(s[c][1])}")
                for c in ("build_s", "accel_bytes", "traverse_s")])
    if not level_tables:
        return []
    choice = Table(
        "lod-choice", "Coarsest level of detail within the FLIP budget",
        [("", "scene"), ("", "FLIP budget"), ("", "level"), ("", "triangles"), ("", "worst FLIP"),
         ("", "renderer"), ("level ÷ full", "build"), ("level ÷ full", "memory"),
         ("level ÷ full", "traverse time")], choice_rows,
        "The smallest fraction of the mesh whose worst FLIP mean against the full mesh's reference "
        "image (over the suite's renderers) is within the suite's lod_flip_budget, and what it costs "
        "relative to the full mesh for each renderer: build_s, accel_bytes and traverse_s ratios "
        "(below 1 is a saving), from the same run.")
    return [choice] + level_tables
