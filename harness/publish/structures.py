"""Which acceleration structure wins on which scene, and why: the structures section of
``raybench report``.

Input: the report's prepared frame (``harness.publish.report.prepare``), camera-ray rows.

Choices and reasons:
- A structure here is a renderer variant that counts its traversal work (``nodes_per_ray``
  and ``tris_per_ray``: kd-cpu, bvh-cpu, their OpenCL twins, any plugin that counts). The
  counters are what turn "A is faster than B" into "A is faster because it visits fewer nodes
  or tests fewer triangles"; renderers that do not count (Embree, Mitsuba) stay in the speed
  table, where they anchor the figures. The section appears where a scene has two such
  structures on one machine.
- Primary and shadow rays are ranked apart: closest hit and any hit reward different trees
  (an any-hit query stops at the first blocker, so a tree with large leaves loses less there).
  Their speeds divide the phase's rays by the phase's traversal time (``traverse_intersect_s``,
  ``traverse_occluded_s``, rays already in the renderer's memory); rows stored before those
  columns existed fall back to the end-to-end phase times where the renderer has no transfer
  (``transfer_s`` 0: numpy renderers, whose two figures are the same), else stay empty.
- The answer table has one row per scene and machine: the fastest structure for each ray
  kind, the runner-up and the ratio between them, the counters of both, the fastest build and
  the smallest structure. The "why" sentence states measured work (nodes visited, triangles
  tested per camera ray) and whether the winner did less of it, never a cause the data cannot
  show. The detail table lists every structure with the columns the answer draws on, and the
  agreement with the reference beside them, so a fast structure that is wrong is visible.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from harness.analyze import compare
from harness.publish import charts, fronts
from harness.publish.tables import (OK, TCell, Table, order_scenes, order_variants, clock_mark, fmt,
                                    numeric)

MIN_STRUCTURES = 2
KINDS = (("primary", "rays", "traverse_intersect_s", "intersect_s"),
         ("shadow", "shadow_rays", "traverse_occluded_s", "occluded_s"))


def structure_rows(df: pd.DataFrame) -> pd.DataFrame:
    """Ok camera-ray cells of counting, non-reference renderers, with ``primary_mrays``,
    ``shadow_mrays`` and ``build_ms``; only (scene, machine) groups with two or more."""
    d = df[(df["status"] == OK) & (df["role"].astype(str) != "reference")
           & (df["ray_set"].astype(str) == "primary")].copy()
    d = d[numeric(d, "nodes_per_ray").notna() & numeric(d, "tris_per_ray").notna()]
    # Wrong cells (harness.analyze.quality) are never a winner: they stay in the detail table only.
    d["is_wrong"] = [fronts.flag(w) for w in (d["wrong"] if "wrong" in d else [None] * len(d))]
    if d.empty:
        return d
    numpy_side = numeric(d, "transfer_s").fillna(0).eq(0)
    for kind, rays_col, trav_col, e2e_col in KINDS:
        secs = numeric(d, trav_col).fillna(numeric(d, e2e_col).where(numpy_side))
        rays = numeric(d, rays_col)
        d[f"{kind}_mrays"] = (rays / secs.where(secs > 0) / 1e6).where(rays > 0)
    d["build_ms"] = numeric(d, "build_s") * 1000
    d["nodes_per_ray"] = numeric(d, "nodes_per_ray")
    d["tris_per_ray"] = numeric(d, "tris_per_ray")
    d["boxes_per_ray"] = numeric(d, "boxes_per_ray")
    n = d.groupby(["scene", "machine_key"])["variant"].transform("nunique")
    return d[n >= MIN_STRUCTURES]


def _work(row) -> str:
    return f"{row['nodes_per_ray']:.1f} nodes, {row['tris_per_ray']:.1f} triangles"


def _why(first, second) -> str:
    """One sentence on the counters of the fastest and the runner-up (camera rays)."""
    less_nodes = first["nodes_per_ray"] < second["nodes_per_ray"]
    less_tris = first["tris_per_ray"] < second["tris_per_ray"]
    if less_nodes and less_tris:
        verdict = "less work on both counts"
    elif less_nodes or less_tris:
        verdict = "fewer nodes, more triangles" if less_nodes else "fewer triangles, more nodes"
    else:
        verdict = "no less work per ray: each unit of work is cheaper (node layout, packets, backend)"
    return (f"{first['variant']}: {_work(first)} per ray; {second['variant']}: {_work(second)}; "
            f"{verdict}.")


def _ranked(pts: pd.DataFrame, col: str) -> pd.DataFrame:
    return pts[pts[col].notna() & ~pts["is_wrong"]].sort_values(col, ascending=False)


SAMPLES = {"primary": "traverse_intersect_samples_s", "shadow": "traverse_occluded_samples_s"}


def _margin_text(first, second, kind: str) -> tuple[str, bool]:
    """``1.53× kd-cpu (1.41–1.66)`` and whether the interval decides (fronts.margin)."""
    r, how = fronts.margin(second, first, samples=SAMPLES[kind], speed=f"{kind}_mrays")
    if r is None:
        return f"– ({how})", False
    return f"{r.text()} over {second['variant']}", compare.decide(r) == "faster"


def _by_scene(rows_df: pd.DataFrame):
    """(scene, its rows), scenes by triangle count."""
    for scene in order_scenes(rows_df):
        yield scene, rows_df[rows_df["scene"] == scene]


def answer_table(rows_df: pd.DataFrame, several_machines: bool) -> Table:
    """One row per scene and machine; ``rows_df`` from :func:`structure_rows`."""
    rows = []
    for scene, sdf in _by_scene(rows_df):
        for mkey in dict.fromkeys(sdf["machine_key"]):
            pts = sdf[sdf["machine_key"] == mkey]
            head = [TCell(scene, "rowhead"), TCell(fmt(pts["triangles"].iloc[0]), "num")]
            if several_machines:
                head.append(TCell(str(pts["machine_label"].iloc[0]), "rowhead"))
            cells, ranked = [], {}
            for kind in ("primary", "shadow"):
                rk = ranked[kind] = _ranked(pts, f"{kind}_mrays")
                if rk.empty:
                    cells += [TCell("–"), TCell("–", "num"), TCell("–", "num")]
                    continue
                first = rk.iloc[0]
                ratio, decided = _margin_text(first, rk.iloc[1], kind) if len(rk) > 1 else ("–", True)
                name = str(first["variant"]) + ("" if decided else " (undecided)")
                cells += [TCell(name), TCell(fmt(first[f"{kind}_mrays"]), "num"), TCell(ratio, "num")]
            rk = ranked["primary"]
            why = _why(rk.iloc[0], rk.iloc[1]) if len(rk) > 1 else "–"
            b = pts[pts["build_ms"].notna()].sort_values("build_ms")
            m = pts[pts["bytes_per_tri"].notna()].sort_values("bytes_per_tri")
            cells += [TCell(why),
                      TCell(f"{b.iloc[0]['variant']} ({fmt(b.iloc[0]['build_ms'])} ms)" if len(b) else "–"),
                      TCell(f"{m.iloc[0]['variant']} ({fmt(m.iloc[0]['bytes_per_tri'])})" if len(m) else "–")]
            rows.append(head + cells)
    columns = [("", "scene"), ("", "triangles")] + ([("", "machine")] if several_machines else [])
    for kind in ("primary rays", "shadow rays"):
        columns += [(kind, "fastest"), (kind, "Mrays/s"), (kind, "against the next")]
    columns += [("", "why (counters, camera rays)"), ("", "fastest build"), ("", "smallest (B/tri)")]
    return Table("structures", "Which structure wins on which scene, and why", columns, rows,
                 "Structures: the renderers that count their traversal work (nodes visited and triangles "
                 "tested per ray), each parameter set its own structure. Mrays/s: the phase's rays over its "
                 "traversal time (rays already in the renderer's memory; camera rays by intersect, shadow rays "
                 "by occluded, medians of repeats); against the next: how many times faster the fastest traverses "
                 "than the runner-up, the median with its distribution-free 90 % interval over the rounds of one "
                 "run (each round's pair of timings taken back to back; harness.analyze.compare), the winner "
                 "marked undecided where the interval spans a tie. Wrong cells are never a winner. Why: the counters of the two fastest on camera rays. Build: median "
                 "of the builds after the first; B/tri: structure bytes per triangle. Renderers that do not "
                 "count (Embree, Mitsuba) are in the speed table.")


DETAIL = [("primary_mrays", "primary Mrays/s"), ("shadow_mrays", "shadow Mrays/s"), ("nodes_per_ray", "nodes/ray"),
          ("boxes_per_ray", "boxes/ray"), ("tris_per_ray", "tris/ray"), ("build_ms", "build ms"), ("bytes_per_tri", "B/tri"),
          ("hit_mismatch", "hit mismatch"), ("occ_mismatch", "occ mismatch")]


def detail_table(rows_df: pd.DataFrame, several_machines: bool) -> Table:
    rows = []
    for scene, sdf in _by_scene(rows_df):
        for v in order_variants(sdf):
            for _, r in sdf[sdf["variant"] == v].iterrows():
                head = [TCell(scene, "rowhead"), TCell(fmt(r["triangles"]), "num"), TCell(v, "rowhead")]
                if several_machines:
                    head.append(TCell(str(r["machine_label"])))
                mark = clock_mark(r, "speed_mrays")
                rows.append(head + [TCell(fmt(r.get(c)) + (mark if c.endswith("_mrays") and pd.notna(r.get(c))
                                                           else ""), "num") for c, _ in DETAIL])
    columns = ([("", "scene"), ("", "triangles"), ("", "structure")]
               + ([("", "machine")] if several_machines else []) + [("", label) for _, label in DETAIL])
    return Table("structures-detail", "Every structure, per scene", columns, rows,
                 "The figures behind the table above, one row per structure and scene. (dev): timed by the "
                 "device's own clock. boxes/ray: bounding-box tests per camera ray, for structures that test "
                 "boxes (a BVH2 one per node visited, a wide BVH one per child slot of each node visited; a "
                 "KD-tree's steps are split planes, its nodes/ray). hit / occ mismatch: fraction of camera / "
                 "shadow rays whose hit or occlusion differs from the reference renderer's.")


CHART_ROWS = (("primary_mrays", "camera rays, Mrays/s"), ("shadow_mrays", "shadow rays, Mrays/s"),
              ("nodes_per_ray", "nodes visited per ray"), ("tris_per_ray", "triangles tested per ray"))


def structures_chart(data: pd.DataFrame, out_dir, variants_order: list[str]) -> charts.Chart:
    """Grouped bars per scene, one bar per structure: speed for camera and shadow rays above,
    the counters that explain it below, on shared scenes so a column reads top to bottom."""
    import matplotlib.pyplot as plt

    chart = charts.Chart("structures", "Structures per scene: speed and the work behind it",
                         "Higher is better in the top two rows, lower in the bottom two; log scales. "
                         "Counters are on camera rays.")
    if data.empty:
        chart.note = "Skipped: no scene has two structures that count their work."
        return chart
    several = data["machine_label"].nunique() > 1
    data = data.assign(_tag=[charts.variant_tag(v, m, several) for v, m in zip(data["variant"], data["machine_label"])])
    scenes = list(dict.fromkeys(data.sort_values(["triangles", "scene"])["scene"]))
    order = [v for v in variants_order if (data["variant"] == v).any()]
    tags = list(dict.fromkeys(t for v in order for t in data.loc[data["variant"] == v, "_tag"]))
    styles = charts.Styles(tags)
    fig_w = min(16.0, max(10.0, 0.9 * len(scenes) * max(1.0, len(tags) * 0.3) + 4))
    fig, axes = plt.subplots(len(CHART_ROWS), 1, figsize=(fig_w, 2.6 * len(CHART_ROWS) + 1.0), sharex=True,
                             squeeze=False)
    for ax, (col, label) in zip(axes[:, 0], CHART_ROWS):
        charts.grouped_bars(ax, data, "_tag", tags, scenes, col, styles)
        charts.log_axes(ax, "y")
        ax.set_ylabel(label, fontsize=10)
    axes[-1, 0].set_xticks(np.arange(len(scenes)))
    axes[-1, 0].set_xticklabels(scenes, rotation=15, ha="right")
    axes[-1, 0].set_xlabel("scene (by triangle count)")
    axes[0, 0].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))
    axes[0, 0].set_title(chart.title)
    height = 2.6 * len(CHART_ROWS) + 1.0
    fig.subplots_adjust(left=0.08, right=0.76, top=1 - 0.5 / height, bottom=1.0 / height, hspace=0.18)
    chart.files = charts.save_figure(fig, out_dir, chart.name)
    return chart


def section(df: pd.DataFrame, out_dir, variants_order: list[str]) -> dict | None:
    """The report section, or None where no scene has two counting structures."""
    rows_df = structure_rows(df)
    if rows_df.empty:
        return None
    several = rows_df["machine_label"].nunique() > 1
    return {"id": "structures", "title": "Acceleration structures: which wins where, and why",
            "tables": [answer_table(rows_df, several), detail_table(rows_df, several)],
            "charts": [structures_chart(rows_df, out_dir, variants_order)]}
