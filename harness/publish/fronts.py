"""Speed against error per scene and ray set: the answer table, the fronts charts and the cost
of robustness, for ``raybench report``.

Input: the report's prepared frame (``harness.publish.report.prepare``), every ray set's rows.

Choices and reasons:
- Only cells of the suite's renderers are compared: the reference (``role = reference``)
  defines the error, so it sits at error 0 by construction and says nothing about a trade-off.
- Speed is the structure's own (``speed_mrays``: traversal Mrays/s, rays already in the
  renderer's memory); error is ``closest_mismatch``: the fraction of the cell's rays whose
  closest hit differs from the reference's beyond a tie (false miss, false hit, or another
  triangle at another t). ``hit_mismatch`` (hit or miss only) was the error first and was
  rejected: a ray through a crack of a closed mesh hits the far wall, so it counted no crack of
  any closed mesh. Rows stored before ``closest_mismatch`` existed fall back to ``hit_mismatch``
  and ``leak`` to ``false_miss``. The Pareto front is taken per scene and ray set: speeds
  differ between scenes and sets by orders of magnitude, and a front across them would only
  pick the easiest.
- A structure is a renderer with its parameters except ``robust``; its fast and robust modes
  are the two values of ``robust``, paired in the cost table (slowdown = fast speed / robust
  speed, measured in one run; leaks removed = leaks (``leak``: rays that went through the
  reference's surface) of fast minus robust, in rays). A renderer without a ``robust``
  parameter is one point and has no row there.
- The "why" sentence quotes the traversal counters (nodes visited and triangles tested per
  ray, on the set's own rays) of the fastest and the most accurate renderer, or says which of
  them does not count; it states measured work, not an explanation the data cannot support.
"""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from harness.analyze import compare

from harness.publish import charts
from harness.publish.tables import OK, TCell, Table, order_scenes, fmt, numeric

SET_ORDER = ("primary", "edges", "vertices", "grazing", "random")
SETS_TEXT = ("Besides the camera's rays (primary), a suite's rays.sets trace rays made to find where a "
             "structure is fast but wrong: edges (from the eye through points on shared edges both of whose "
             "triangles face the eye from one side), vertices (through vertices whose closed fan faces the eye "
             "from one side), grazing (nearly tangent to the surface) and random (diffuse bounces from the "
             "surface: the incoherent workload). Each set is compared with the reference renderer on the same "
             "rays; harness.run.raysets documents how each is made and why it is hard.")
ERROR = "closest_mismatch"
LEAK = "leak"
# Older rows lack the columns above: (column, the one it falls back to).
_FALLBACK = ((ERROR, "hit_mismatch"), (LEAK, "false_miss"))


def _set_rank(name: str) -> tuple:
    return (SET_ORDER.index(name) if name in SET_ORDER else len(SET_ORDER), name)


def front_rows(df: pd.DataFrame) -> pd.DataFrame:
    """Ok cells that are not the reference, with a speed and an error, plus ``structure`` and
    ``mode`` ('fast', 'robust', or '' for renderers without a robust parameter)."""
    ok = df[(df["status"] == OK) & (df["role"].astype(str) != "reference")].copy()
    for col, old in _FALLBACK:  # numeric from here on, for every caller
        ok[col] = numeric(ok, col).fillna(pd.to_numeric(ok[old], errors="coerce"))
    ok = ok[ok["speed_mrays"].notna() & ok[ERROR].notna()]
    ok["ray_set"] = ok["ray_set"].fillna("primary").astype(str)

    def structure(row) -> str:
        p = {k: v for k, v in row["params_dict"].items() if k != "robust"}
        varying = sorted(k for k in p if k in _varying_keys(df, row["renderer"]))
        return row["renderer"] + (f"[{','.join(f'{k}={p[k]}' for k in varying)}]" if varying else "")

    ok["structure"] = [structure(r) for _, r in ok.iterrows()] if len(ok) else []
    ok["mode"] = ok["params_dict"].map(lambda p: "" if "robust" not in p else ("robust" if p["robust"] else "fast"))
    return ok


def _varying_keys(df: pd.DataFrame, renderer: str) -> set[str]:
    grp = df.loc[df["renderer"] == renderer, "params_dict"]
    keys = {k for p in grp for k in p if k != "robust"}
    return {k for k in keys if grp.map(lambda p: repr(p.get(k))).nunique() > 1}


def _panels(rows: pd.DataFrame) -> list[tuple[str, str, pd.DataFrame]]:
    out = []
    for scene in order_scenes(rows):
        sdf = rows[rows["scene"] == scene]
        for rs in sorted(sdf["ray_set"].unique(), key=_set_rank):
            out.append((scene, rs, sdf[sdf["ray_set"] == rs]))
    return out


def _work(row) -> str | None:
    n, t = row.get("nodes_per_ray"), row.get("tris_per_ray")
    if pd.notna(n) and pd.notna(t):
        return f"{n:.0f} nodes and {t:.1f} triangles per ray"
    return None


def _why(fast, acc, pts: pd.DataFrame) -> str:
    wf = _work(fast)
    if pts[ERROR].max() == 0:
        lead = "Every renderer agrees with the reference on these rays, so speed alone decides"
    else:
        lead = f"Errors differ (largest {fmt(pts[ERROR].max())} of the rays)"
    if wf is not None:
        text = f"{lead}; {fast['variant']} visits {wf}"
    else:
        counted = pts[pts["nodes_per_ray"].notna() & pts["tris_per_ray"].notna()]
        if counted.empty:
            return f"{lead}; no renderer here counts its traversal work."
        best = counted.sort_values("speed_mrays", ascending=False).iloc[0]
        text = (f"{lead}; {fast['variant']} does not count its work; the fastest renderer that counts, "
                f"{best['variant']}, visits {_work(best)}")
    wa = _work(acc)
    if acc["variant"] != fast["variant"] and wa is not None:
        text += f", the most accurate ({acc['variant']}) {wa}"
    return text + "."


def flag(v) -> bool:
    """A stored boolean flag (``wrong``, ``noisy``): true only where it is set, never for null."""
    return isinstance(v, (bool, np.bool_)) and bool(v)


def _is_wrong(row) -> bool:
    return flag(row.get("wrong"))


def margin(slow, fast, samples: str = "traverse_samples_s", speed: str = "speed_mrays") -> tuple[compare.Ratio | None, str]:
    """How many times faster ``fast`` traverses than ``slow`` (two rows of one scene and ray
    set: the same rays), with its interval, and a note on how it was made; (None, why) where no
    ratio may be stated. Over runs where both cells were stored by two or more of the same runs,
    else from the latest run's rounds (``harness.analyze.compare``). Device-clock figures are
    never divided by host-clock ones."""
    cf, cs = fast.get("traverse_clock"), slow.get("traverse_clock")
    if isinstance(cf, str) and isinstance(cs, str) and cf != cs:
        return None, f"clocks differ ({fast['variant']}: {cf}, {slow['variant']}: {cs}): not compared"
    hist_f, hist_s = (fast.get("runs_samples") or {}, slow.get("runs_samples") or {}) \
        if samples == "traverse_samples_s" else ({}, {})
    common = [r for r in hist_f if r in hist_s]
    if len(common) >= 2:
        per_run = [compare.within_run(hist_s[r], hist_f[r]).median for r in common]
        return compare.across_runs(per_run), f"over {len(common)} runs"
    same_run = fast.get("run_id") == slow.get("run_id")
    paired = same_run and fast.get("measure") == "rounds" and slow.get("measure") == "rounds"
    r = compare.within_run(_list(slow.get(samples)), _list(fast.get(samples)), paired=paired)
    if not np.isfinite(r.median):  # rows stored before samples: the medians alone
        a, b = pd.to_numeric(slow.get(speed), errors="coerce"), pd.to_numeric(fast.get(speed), errors="coerce")
        if pd.notna(a) and pd.notna(b) and a > 0:
            return compare.Ratio(float(b / a), None, None, 0, "stored medians"), "medians only"
        return None, "no timing"
    return r, ("within one run, paired by round" if paired else "unpaired (not measured in one run's rounds)")


def _list(v):
    return None if v is None or (isinstance(v, float) and not np.isfinite(v)) else list(v)


def answer_rows(df: pd.DataFrame) -> list[dict]:
    """The answer per scene and ray set: the fastest renderer that is not wrong, the runner-up,
    the ratio between them with its interval and verdict, the error of each, the most accurate,
    the Pareto set of the cells that are not wrong, and the wrong cells left out."""
    rows_df = front_rows(df)
    out = []
    for scene, rs, pts in _panels(rows_df):
        wrong = pts[[_is_wrong(r) for _, r in pts.iterrows()]]
        good = pts.drop(index=wrong.index)
        n = pd.to_numeric(pts["rays"], errors="coerce").max()
        row: dict = {"scene": scene, "ray_set": rs, "rays": n, "wrong": list(wrong["variant"].astype(str)),
                     "noisy": [str(r["variant"]) for _, r in pts.iterrows() if flag(r.get("noisy"))]}
        if good.empty:
            out.append(dict(row, fastest=None, runner_up=None, ratio=None, verdict="no cell that is not wrong",
                            pareto=""))
            continue
        ranked = good.sort_values(["speed_mrays", ERROR], ascending=[False, True])
        fast = ranked.iloc[0]
        second = ranked.iloc[1] if len(ranked) > 1 else None
        acc = good.sort_values([ERROR, "speed_mrays"], ascending=[True, False]).iloc[0]
        front = good[charts.pareto_front(good["speed_mrays"], good[ERROR])].sort_values("speed_mrays", ascending=False)
        ratio, how = margin(second, fast) if second is not None else (None, "one renderer")
        if ratio is None:
            verdict = how
        else:
            d = compare.decide(ratio)
            verdict = ("decided" if d == "faster" else "undecided") + f" ({how})"
        out.append(dict(row, fastest=str(fast["variant"]), fastest_mrays=fast["speed_mrays"],
                        fastest_error=fast[ERROR], fastest_leak=fast[LEAK], fastest_false_hit=fast["false_hit"],
                        runner_up=None if second is None else str(second["variant"]),
                        runner_up_mrays=None if second is None else second["speed_mrays"],
                        runner_up_error=None if second is None else second[ERROR],
                        ratio=ratio, decided=ratio is not None and compare.decide(ratio) == "faster",
                        verdict=verdict, accurate=str(acc["variant"]), accurate_error=acc[ERROR],
                        accurate_mrays=acc["speed_mrays"], pareto=", ".join(front["variant"].astype(str)),
                        why=_why(fast, acc, good)))
    return out


def answer_table(df: pd.DataFrame) -> Table:
    """Per scene and ray set: winner and runner-up with the margin between them (its 90 %
    interval, decided or undecided), the error of each, the most accurate, the Pareto set, the
    wrong cells left out and one sentence on the counters."""
    rows = []
    for a in answer_rows(df):
        head = [TCell(a["scene"], "rowhead"), TCell(a["ray_set"], "rowhead"), TCell(fmt(a["rays"]), "num")]
        left_out = ", ".join(a["wrong"]) or "–"
        if a["fastest"] is None:
            rows.append(head + [TCell("–")] * 9 + [TCell(left_out), TCell(a["verdict"])])
            continue
        name = a["fastest"] if a["decided"] or a["runner_up"] is None else f"{a['fastest']} (undecided)"
        ratio = "–" if a["ratio"] is None else a["ratio"].text()
        rows.append(head + [
            TCell(name), TCell(fmt(a["fastest_mrays"]), "num"),
            TCell(a["runner_up"] or "–"), TCell(fmt(a["runner_up_mrays"]), "num"),
            TCell(ratio, "num"), TCell(a["verdict"]),
            TCell(f"{fmt(a['fastest_error'])} / {fmt(a['runner_up_error'])}", "num"),
            TCell(f"{a['accurate']} ({fmt(a['accurate_error'])})"),
            TCell(a["pareto"]), TCell(left_out), TCell(a["why"])])
    return Table("answer", "The answer: fastest with its margin, most accurate and the Pareto set, per scene and ray set",
                 [("", "scene"), ("", "ray set"), ("", "rays"), ("fastest", "renderer"), ("fastest", "Mrays/s"),
                  ("runner-up", "renderer"), ("runner-up", "Mrays/s"),
                  ("margin", "fastest / runner-up (90 % interval)"), ("margin", "verdict"),
                  ("closest-hit mismatch", "fastest / runner-up"), ("", "most accurate (mismatch)"),
                  ("", "Pareto set (fastest first)"), ("", "wrong (left out)"), ("", "why (counters)")], rows,
                 "Traversal Mrays/s (rays already in the renderer's memory). Margin: how many times faster the "
                 "fastest traverses the same rays than the runner-up, the median with its distribution-free 90 % "
                 "interval (harness.analyze.compare): over runs where the store holds two or more runs of both "
                 "cells, else over the rounds of one run, each round's pair of timings taken back to back; "
                 "decided where the interval excludes a tie, else the winner is marked undecided. Device-clock "
                 "and host-clock figures are never divided. Closest-hit mismatch: the fraction of the set's rays "
                 "whose closest hit differs from the reference renderer's beyond a tie; the reference itself is "
                 "left out. Wrong: cells whose answers are beyond the suite's tolerance (NaN rays, hit or "
                 "occlusion mismatch; harness.analyze.quality): never fastest, never in the Pareto set. Pareto "
                 "set: no other renderer is both faster and more accurate. Ray sets: primary = camera rays and "
                 "their shadow rays; edges, vertices, grazing, random = harness.run.raysets.")


def robustness_table(df: pd.DataFrame) -> Table:
    """Per scene, ray set and structure: what the robust mode costs and what it removes."""
    rows_df = front_rows(df)
    rows = []
    for scene, rs, pts in _panels(rows_df):
        for structure, grp in pts.groupby("structure", sort=False):
            fast, rob = grp[grp["mode"] == "fast"], grp[grp["mode"] == "robust"]
            if fast.empty or rob.empty:
                continue
            f, r = fast.iloc[-1], rob.iloc[-1]
            n = float(pd.to_numeric(f["n_rays"], errors="coerce"))
            leak_f, leak_r = float(f[LEAK]), float(r[LEAK])
            fh_f, fh_r = float(f["false_hit"]), float(r["false_hit"])
            removed = round((leak_f - leak_r) * n) if math.isfinite(n) else None
            rows.append([TCell(scene, "rowhead"), TCell(rs, "rowhead"), TCell(structure, "rowhead"),
                         TCell(fmt(f["speed_mrays"]), "num"), TCell(fmt(r["speed_mrays"]), "num"),
                         TCell(f"{f['speed_mrays'] / r['speed_mrays']:.2f}×", "num"),
                         TCell(fmt(leak_f), "num"), TCell(fmt(leak_r), "num"),
                         TCell("–" if removed is None else f"{removed:+d}".replace("+", ""), "num"),
                         TCell(fmt(fh_f), "num"), TCell(fmt(fh_r), "num")])
    return Table("robustness", "Cost of robustness and what it buys, per structure",
                 [("", "scene"), ("", "ray set"), ("", "structure"), ("traverse Mrays/s", "fast"),
                  ("traverse Mrays/s", "robust"), ("", "slowdown"), ("leak", "fast"),
                  ("leak", "robust"), ("", "leaks removed (rays)"), ("false hit", "fast"),
                  ("false hit", "robust")], rows,
                 "Each structure's fast (robust: false) and robust (robust: true) cells of one run. slowdown = fast "
                 "traversal Mrays/s / robust; leak = rays that went through the reference's surface (missed it, "
                 "or hit another triangle farther along); leaks removed = leaks of fast minus robust, in rays "
                 "(negative: the robust mode leaks more); rates are fractions of the set's rays.")


def fronts_chart(df: pd.DataFrame, out_dir: Path, variants_order: list[str]) -> charts.Chart:
    """Traversal Mrays/s against closest-hit mismatch, one panel per scene × ray set, fast modes
    hollow, robust modes filled, colour per structure, Pareto front ringed and joined."""
    chart = charts.Chart("fronts", "Speed against error per scene and ray set, fast and robust modes",
                         "One panel per scene and ray set. Colour: structure; hollow: fast mode (robust: false), "
                         "filled: robust mode, square: no robust parameter. Ringed points joined by the line are "
                         "the panel's Pareto front. x: closest-hit mismatch (the fraction of rays whose closest hit "
                         "differs from the reference's beyond a tie); y: traversal Mrays/s.")
    rows = front_rows(df)
    if rows.empty:
        chart.note = "Skipped: no ok cell besides the reference has both a traversal speed and an error."
        return chart
    panels = _panels(rows)
    sets = sorted(rows["ray_set"].unique(), key=_set_rank)
    scenes = order_scenes(rows)
    nrows, ncols = len(scenes), len(sets)
    structures = list(dict.fromkeys(rows.sort_values("variant", key=lambda s: s.map(
        lambda v: variants_order.index(v) if v in variants_order else len(variants_order)))["structure"]))
    colour = {s: charts.PALETTE[i % len(charts.PALETTE)] for i, s in enumerate(structures)}
    height = 3.4 * nrows + 1.4
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.9 * ncols + 0.6, height), squeeze=False)
    for ax in axes.flat:
        ax.set_visible(False)
    for scene, rs, pts in panels:
        ax = axes[scenes.index(scene), sets.index(rs)]
        ax.set_visible(True)
        err = pts[ERROR]
        front = charts.pareto_front(pts["speed_mrays"], err)
        for (_, row), on in zip(pts.iterrows(), front):
            c = colour[row["structure"]]
            marker = "s" if row["mode"] == "" else "o"
            ax.scatter(float(row[ERROR]), row["speed_mrays"], s=42, zorder=3, marker=marker,
                       facecolors="none" if row["mode"] == "fast" else c, edgecolors=c, linewidths=1.5)
            if on:
                ax.scatter(float(row[ERROR]), row["speed_mrays"], s=120, zorder=2, marker="o",
                           facecolors="none", edgecolors="black", linewidths=1.0)
        fp = pts[front].assign(_e=err[front]).sort_values("_e")
        ax.plot(fp["_e"], fp["speed_mrays"], color="black", linewidth=1, alpha=0.6, zorder=1)
        charts.log_axes(ax, "y")
        xmax = float(err.max())
        ax.set_xlim(-0.04 * xmax, 1.08 * xmax) if xmax > 0 else ax.set_xlim(-0.05, 1.0)
        if xmax == 0:
            ax.text(0.5, 0.5, "every renderer: error 0", transform=ax.transAxes, ha="center", color="#555555")
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 3))
        ax.set_title(f"{scene} · {rs} ({int(pd.to_numeric(pts['rays']).max()):,} rays)", fontsize=10)
        ax.set_xlabel("closest-hit mismatch", fontsize=9)
        ax.set_ylabel("traverse Mrays/s", fontsize=9)
    handles = [plt.Line2D([], [], linestyle="", marker="o", markersize=7, color=colour[s]) for s in structures]
    handles += [plt.Line2D([], [], linestyle="", marker="o", markersize=7, markerfacecolor="none", color="#333"),
                plt.Line2D([], [], linestyle="", marker="o", markersize=7, color="#333")]
    labels = structures + ["fast mode", "robust mode"]
    fig.legend(handles, labels, loc="lower center", ncol=min(5, len(labels)), bbox_to_anchor=(0.5, 0.0))
    fig.suptitle(chart.title, fontsize=12, y=1 - 0.1 / height)
    legend_rows = math.ceil(len(labels) / 5)
    fig.subplots_adjust(left=0.06, right=0.98, top=1 - 0.7 / height,
                        bottom=(0.7 + 0.3 * legend_rows) / height, hspace=0.6, wspace=0.4)
    chart.files = charts.save_figure(fig, out_dir, chart.name)
    return chart


def has_ray_sets(df: pd.DataFrame) -> bool:
    return bool((df["ray_set"].fillna("primary").astype(str) != "primary").any())


__all__ = ["answer_table", "robustness_table", "fronts_chart", "front_rows", "has_ray_sets"]
