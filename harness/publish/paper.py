"""The paper's Tables 1 and 2 beside ours (render time and traversal time), from a prepared
report frame (``harness.publish.report.prepare``)."""
from __future__ import annotations

import numpy as np
import pandas as pd

from harness.publish import paper_data
from harness.publish.tables import (CLOCK_CAPTION, OK, Machine, Table, TCell, Footnotes, kv_cell, order_scenes,
                                     order_variants, renderer_rank, slug, value_cell, clock_mark, fmt)


def scene_title(scene: str, df: pd.DataFrame) -> str:
    """'dragon-tiny (11,102 tris)'; a scene whose mesh file was absent says what replaced it, so
    a procedural stand-in is never read as the paper's dragon."""
    rows = df[df["scene"] == scene]
    tri = rows["triangles"].dropna()
    title = f"{scene} ({int(tri.iloc[0]):,} tris)" if len(tri) else scene
    sources = rows["scene_source"].dropna().astype(str) if "scene_source" in rows else pd.Series(dtype=str)
    fallback = [src for src in dict.fromkeys(sources) if src.startswith("fallback:")]
    if fallback:
        title += f" [stand-in: {fallback[0].split(':', 1)[1]}]"
    return title


def table1(df: pd.DataFrame, machines: dict[str, Machine], notes: Footnotes) -> list[Table]:
    """The paper's Table 1: render ms by max depth and scene, one table per depth sweep."""
    out = []
    sweep = df[df["sweep"]]
    if sweep.empty:
        sweep_bases: list[str] = []
    else:
        first = sweep.drop_duplicates("sweep_base").set_index("sweep_base")
        ranks = first["suite_rank"] if "suite_rank" in first else {}
        sweep_bases = sorted(sweep["sweep_base"].unique(),
                             key=lambda b: renderer_rank(b.split("[")[0], ranks.get(b) if len(ranks) else None))
    for base in sweep_bases or [None]:
        rows_df = sweep[sweep["sweep_base"] == base] if base else sweep
        scenes = order_scenes(rows_df) if base else []
        matched = {rows_df.loc[rows_df["scene"] == s, "paper_scene"].iloc[0] for s in scenes}
        mkeys = [m for m in machines if (rows_df["machine_key"] == m).any()]
        columns: list[tuple[str, str]] = [("", "max depth")]
        getters = []
        for scene in scenes:
            ps = rows_df.loc[rows_df["scene"] == scene, "paper_scene"].iloc[0]
            group = scene_title(scene, df) + (f" ≙ {ps}" if ps else "")
            if ps in paper_data.TABLE1_SCENES:
                columns.append((group, "paper ms"))
                getters.append(("paper", ps))
            for m in mkeys:
                who = f"{machines[m].label} " if len(mkeys) > 1 else "ours "
                columns.append((group, who + "ms"))
                getters.append(("ours", (scene, m, "time_ms")))
                columns.append((group, who + "traverse ms"))
                getters.append(("ours", (scene, m, "traverse_ms")))
        for ps in paper_data.TABLE1_SCENES:
            if ps not in matched:
                columns.append((f"{ps} (paper only)", "paper ms"))
                getters.append(("paper", ps))
        depths = sorted(set(paper_data.TABLE1_MS) | set(int(d) for d in rows_df["max_depth_param"].dropna()))
        rows = []
        for d in depths:
            row = [TCell(str(d), "rowhead")]
            for kind, what in getters:
                if kind == "paper":
                    row.append(TCell(fmt(paper_data.TABLE1_MS.get(d, {}).get(what)), "num paper"))
                else:
                    scene, m, col = what
                    hit = rows_df[(rows_df["scene"] == scene) & (rows_df["machine_key"] == m)
                                  & (rows_df["max_depth_param"] == d)]
                    r = hit.iloc[-1] if len(hit) else None
                    row.append(value_cell(r, col, notes, clock_mark(r, col)))
            rows.append(row)
        title = (f"Table 1: render time by KD-tree max depth — {base}" if base
                 else "Table 1: render time by KD-tree max depth — the paper only")
        caption = ("Ours: render_s of one full pipeline pass (primary + shadow rays + shading) in ms, "
                   "build excluded, and beside it the traversal alone (traverse_s: intersect + occluded "
                   "on rays already in the renderer's memory; " + CLOCK_CAPTION + ") Paper: its Table 1 ("
                   + paper_data.MACHINE + "). The paper does not name Table 1's renderer; its numbers "
                   "are consistent with its GPU + KD-tree row of Table 2, not its CPU KD-tree row (no single "
                   "depth reproduces all three of that row's cells). Depths: raybench's root is depth 0; the "
                   "paper does not define its numbering (if its root is depth 1, its row d is our row d − 1).")
        t = Table(f"table1-{slug(base or 'paper')}", title, columns, rows, caption)
        if not base:
            t.notes.append("No renderer was run with a max_depth sweep (≥ 3 depths) in these stores; "
                           "run the paper suite to fill this table.")
        out.append(t)
    return out


def table2_rows(df: pd.DataFrame) -> pd.DataFrame:
    """One row per (variant, scene, machine): non-sweep cells as they are, each sweep reduced to
    its fastest ok depth per scene (or its first row when none is ok, so failures stay visible)."""
    plain = df[~df["sweep"]]
    picked = []
    for _, grp in df[df["sweep"]].groupby(["sweep_base", "scene", "machine_key"], sort=False):
        good = grp[(grp["status"] == OK) & grp["time_ms"].notna()]
        row = (good.loc[good["time_ms"].idxmin()] if len(good) else grp.iloc[0]).copy()
        row["variant"] = f"{row['sweep_base']} best max_depth"
        row["best_depth"] = row["max_depth_param"]
        picked.append(row)
    if picked:
        return pd.concat([plain, pd.DataFrame(picked)], ignore_index=True)
    return plain.copy()


def table2(df: pd.DataFrame, machines: dict[str, Machine], notes: Footnotes) -> Table:
    """The paper's Table 2: render ms by renderer and scene, the paper's rows beside ours."""
    t2 = table2_rows(df)
    scenes = order_scenes(t2)
    mkeys = list(machines)
    columns: list[tuple[str, str]] = [("", "renderer"), ("", "paper's row")]
    getters = []
    matched = set()
    for scene in scenes:
        ps = t2.loc[t2["scene"] == scene, "paper_scene"].iloc[0]
        matched.add(ps)
        group = scene_title(scene, df) + (f" ≙ {ps}" if ps else "")
        if ps:
            columns.append((group, "paper ms"))
            getters.append(("paper", ps))
        for m in mkeys:
            if (t2["machine_key"] == m).any():
                who = f"{machines[m].label} " if len(mkeys) > 1 else "ours "
                columns.append((group, who + "ms"))
                getters.append(("ours", (scene, m, "time_ms")))
                columns.append((group, who + "traverse ms"))
                getters.append(("ours", (scene, m, "traverse_ms")))
    for ps in paper_data.SCENES:
        if ps not in matched:
            columns.append((f"{ps} (paper only)", "paper ms"))
            getters.append(("paper", ps))
    variants = order_variants(t2)
    rows = []
    for v in variants:
        vrows = t2[t2["variant"] == v]
        paper_row = paper_data.paper_row(str(vrows["renderer"].iloc[0]), vrows["params_dict"].iloc[0])
        row = [TCell(v, "rowhead"), TCell(paper_row or "—", "paperrow")]
        for kind, what in getters:
            if kind == "paper":
                val = paper_data.TABLE2_MS[paper_row].get(what) if paper_row else None
                row.append(TCell(fmt(val) if paper_row else "", "num paper"))
            else:
                scene, m, col = what
                hit = vrows[(vrows["scene"] == scene) & (vrows["machine_key"] == m)]
                r = hit.iloc[-1] if len(hit) else None
                cell = value_cell(r, col, notes, clock_mark(r, col))
                if (col == "time_ms" and len(hit) and hit.iloc[-1]["status"] == OK
                        and pd.notna(hit.iloc[-1].get("best_depth", np.nan))):
                    cell.text += f" @d{int(hit.iloc[-1]['best_depth'])}"
                row.append(cell)
        rows.append(row)
    present = {paper_data.paper_row(r, p) for r, p in zip(t2["renderer"], t2["params_dict"])}
    for ours, paper_row in paper_data.RENDERER_ROWS.items():
        if paper_row in present:
            continue
        need = kv_cell(paper_data.RENDERER_PARAMS.get(ours, {}), paper_data.RENDERER_PARAMS.get(ours, {}))
        name = f"{ours}[{need}]" if need else ours
        row = [TCell(f"{name} (not in these stores)", "rowhead missing"), TCell(paper_row, "paperrow")]
        for kind, what in getters:
            row.append(TCell(fmt(paper_data.TABLE2_MS[paper_row].get(what)), "num paper") if kind == "paper"
                       else TCell("not in store", "missing"))
        rows.append(row)
    caption = ("Ours: render_s (one full pipeline pass, build excluded) in ms, and the traversal alone "
               "(traverse_s; " + CLOCK_CAPTION + "); a depth sweep shows its fastest depth per scene (@d<depth>). Paper: its Table 2 (" + paper_data.MACHINE + "); "
               "'—' where the paper did not run the naive renderer.")
    return Table("table2", "Table 2: render time by renderer and scene", columns, rows, caption)
