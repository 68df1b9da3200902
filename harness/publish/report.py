"""``raybench report``: Markdown and self-contained HTML reports from one or several result stores.

    build_report(["results/quick", "results/gpu"], "reports/quick") -> Path of index.html

Output folder: ``index.html`` (Jinja2, autoescaped), ``README.md`` (GitHub Markdown),
``charts/*.png|svg`` and ``images/*.png``, all referenced by relative paths so the folder works
from the file system, on GitHub and when copied elsewhere.

Choices and reasons:
- The report reads stores through ``harness.store.results`` (``load``, ``load_runs``) and never imports
  the runner: stages meet through stored data (asv's ``publish`` reads ``results``, not ``runner``).
- One row per cell and machine: several runs of the same cell on the same machine keep the most
  recent row (``results.latest`` order); the number of older rows dropped is printed in the notes.
- Several machines are column groups side by side, so a reader compares machines along a row.
  A machine is the store's ``machine`` label (CPU model and cores) plus any non-CPU OpenCL
  device its run found (``runs/*.json``): the same CPU with an H100 is another machine.
- Several suites (or resolutions) with the same scene name are told apart in the scene label
  (``cornell (paper)``, ``cornell @500x500``) instead of one hiding the other.
- Scenes are matched to the paper's by ``harness.publish.paper_data.paper_scene``; a scene whose mesh
  file was absent and replaced by a generator is labelled ``[stand-in: blob]``.
- Cells that are not ``ok`` stay in every table as their status (hover or footnote: the error),
  and all of them are listed again in "Cells that did not run ok", with error and stderr tail.
- Times in the paper's tables are ``render_s`` (one full pass of the shared pipeline: primary
  rays, shadow rays, shading), in ms, because the paper times whole renders, and beside each the
  traversal alone (``traverse_s``: intersect + occluded on rays already in the renderer's
  memory), because render time on a fast structure is mostly the shared pipeline's and
  transfers, and the structure's own cost is what the comparison is about. Build time is not
  included in either (the paper does not say whether its numbers include it; it is its own
  column). Throughput columns and charts use ``traverse_mrays_per_s``; a store written before
  traversal was timed apart falls back to the end-to-end ``mrays_per_s``.
- A renderer run over ``max_depth`` with ≥ 3 values is a depth sweep: it feeds Table 1 and the
  depth chart; elsewhere (Table 2, charts, image grid) it is represented per scene by its fastest
  depth, marked ``@d<depth>``, which is how the paper's Table 2 reads against its Table 1.
- Images are copied beside the HTML rather than embedded as base64: a suite has dozens of
  512x512 images and the README needs files anyway.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import html
import json
import math
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import pandas as pd

from harness.publish import charts, paper_data
from harness.store import results as store_io
from harness.errors import UserError

OK = "ok"
NOT_OK_ORDER = ("failed", "crashed", "timeout", "unavailable", "skipped")
SWEEP_PARAM = "max_depth"
MIN_SWEEP_POINTS = 3
# Renderers in the paper's order, then the others alphabetically.
RENDERER_ORDER = ("oracle", "naive", "kd-cpu", "opencl", "opencl-kd", "bvh-cpu", "opencl-bvh", "embree",
                  "mitsuba")


# --------------------------------------------------------------------------- loading


def load_store(path: str | Path) -> tuple[pd.DataFrame, dict[str, dict]]:
    """Rows and run descriptions of one store; a missing or empty store is a UserError."""
    root = Path(path)
    cells = store_io.cells_path(root)
    if not cells.exists():
        raise UserError(f"{path}: no cells.parquet found; run raybench run <suite> first.")
    df = store_io.load(cells)
    if df.empty:
        raise UserError(f"{path}: cells.parquet has no cells; run raybench run <suite> first.")
    runs = {rid: _flat_run(r) for rid, r in store_io.load_runs(cells.parent).items()}
    df = df.copy()
    df["store"] = str(root)
    df["store_dir"] = str(cells.parent.resolve())
    return df, runs


def _params(value: Any) -> dict:
    if isinstance(value, dict):
        return value
    if value is None or (isinstance(value, float) and math.isnan(value)) or value == "":
        return {}
    try:
        out = json.loads(value)
    except (TypeError, ValueError):
        return {"params": str(value)}
    return out if isinstance(out, dict) else {"params": out}


def _kv(params: dict, keys: Iterable[str]) -> str:
    return ",".join(f"{k}={params[k]}" for k in keys if k in params)


def _renderer_rank(name: str) -> tuple:
    return (RENDERER_ORDER.index(name) if name in RENDERER_ORDER else len(RENDERER_ORDER), name)


def _natural(text: str) -> tuple:
    """'kd-cpu[max_depth=9]' sorts before 'kd-cpu[max_depth=10]'."""
    return tuple(int(part) if part.isdigit() else part for part in re.split(r"(\d+)", str(text)))


def _strip_sweep(label: str) -> str:
    """'kd-cpu[split=median,max_depth=8]' -> 'kd-cpu[split=median]'; 'x[max_depth=2]' -> 'x'."""
    name, sep, rest = label.partition("[")
    if not sep or not rest.endswith("]"):
        return label
    kept = [kv for kv in rest[:-1].split(",") if kv and not kv.startswith(f"{SWEEP_PARAM}=")]
    return f"{name}[{','.join(kept)}]" if kept else name


def _flat_run(run: dict) -> dict:
    """runs/<id>.json nests the machine description under "machine" (harness.run.machine.FIELDS);
    lift it beside the run's own keys (suite, suite_hash, started_at, ...)."""
    inner = run.get("machine")
    if isinstance(inner, dict):
        return {**inner, **{k: v for k, v in run.items() if k != "machine"}}
    return dict(run)


def _accelerators(run: dict) -> list[str]:
    """GPUs worth naming in a machine label: nvidia-smi's (run.json ``gpus``: 'name, driver,
    memory'), counted ("8x NVIDIA H100 80GB HBM3"), then OpenCL devices that are neither pocl's
    CPU device nor one of those GPUs again."""
    names = [str(g).split(",")[0].strip() for g in (run.get("gpus") or []) if str(g).strip()]
    counts = dict.fromkeys(names, 0)
    for name in names:
        counts[name] += 1
    out = [f"{n}x {name}" if n > 1 else name for name, n in counts.items()]
    for dev in run.get("opencl_devices") or []:
        dev = str(dev)
        if "portable computing language" in dev.lower() or dev.lower().startswith("pocl"):
            continue
        name = dev.split(": ", 1)[-1].strip()
        if name not in counts:
            out.append(name)
    return list(dict.fromkeys(out))


@dataclass
class Machine:
    """One column group: a ``machine`` label and what its runs say about it."""

    key: str
    label: str
    cpu: str = "unknown"
    cores: str = ""
    accelerators: list[str] = field(default_factory=list)
    os: str = ""
    runs: list[dict] = field(default_factory=list)


def prepare(frames: list[pd.DataFrame], runs: dict[str, dict]) -> tuple[pd.DataFrame, dict[str, Machine], list[str]]:
    """Merge stores and add the derived columns the tables and charts use.

    Returns (cells, machines by key, notes).
    """
    notes: list[str] = []
    df = pd.concat(frames, ignore_index=True)
    for col in ("scene", "renderer", "status"):
        if df[col].isna().any():
            raise UserError(f"{df.loc[df[col].isna(), 'store'].iloc[0]}: {int(df[col].isna().sum())} cells "
                            f"have no {col}; the store is damaged, re-run the suite.")
    df["status"] = df["status"].astype(str)
    run_machine = {rid: str(r.get("label") or "") for rid, r in runs.items()}
    machine = df["machine"].astype(object)
    missing = machine.isna() | (machine.astype(str) == "")
    machine[missing] = df.loc[missing, "run_id"].map(lambda r: run_machine.get(r) or "unknown machine")
    # The machine column names the CPU only; two hosts with the same CPU but different GPUs are
    # different machines, so the key also carries the run's non-CPU OpenCL devices.
    run_accel = {rid: " + ".join(_accelerators(r)) for rid, r in runs.items()}
    accel_of_row = df["run_id"].map(lambda r: run_accel.get(r, ""))
    df["machine_key"] = [m if not a else f"{m} + {a}" for m, a in zip(machine.astype(str), accel_of_row)]

    machines: dict[str, Machine] = {}
    for key, grp in df.groupby("machine_key", sort=False):
        m_runs = [dict(runs[r]) for r in dict.fromkeys(grp["run_id"].dropna()) if r in runs]
        cpu = next((r["cpu_model"] for r in m_runs if r.get("cpu_model")), "unknown")
        cores = next((str(r["cores"]) for r in m_runs if r.get("cores")), "")
        accel = list(dict.fromkeys(a for r in m_runs for a in _accelerators(r)))
        machines[key] = Machine(key, key, cpu, cores, accel, next((r.get("os", "") for r in m_runs), ""), m_runs)
    df["machine_label"] = df["machine_key"].map(lambda k: machines[k].label)

    # Several runs of one cell on one machine: keep the latest row (stores are in run order).
    df["params_dict"] = df["params"].map(_params)
    df["params_key"] = df["params_dict"].map(lambda p: json.dumps(p, sort_keys=True, default=str))
    key = ["machine_key", "suite", "scene", "renderer", "params_key", "width", "height"]
    before = len(df)
    df = df.drop_duplicates(subset=key, keep="last").reset_index(drop=True)
    if len(df) < before:
        notes.append(f"{before - len(df)} older rows of cells re-run on the same machine were left out "
                     "(the latest row of each cell is shown).")

    # Variant labels: renderer plus the parameters that vary among its cells.
    df["variant"] = df["renderer"].astype(str)
    df["sweep_base"] = df["variant"]
    df["max_depth_param"] = df["params_dict"].map(lambda p: p.get(SWEEP_PARAM))
    df["max_depth_param"] = pd.to_numeric(df["max_depth_param"], errors="coerce")
    for renderer, grp in df.groupby("renderer"):
        keys = sorted({k for p in grp["params_dict"] for k in p})
        varying = [k for k in keys if grp["params_dict"].map(lambda p: json.dumps(p.get(k), default=str)).nunique() > 1]
        base_keys = [k for k in varying if k != SWEEP_PARAM]
        df.loc[grp.index, "variant"] = grp["params_dict"].map(
            lambda p: f"{renderer}[{_kv(p, varying)}]" if varying else renderer)
        df.loc[grp.index, "sweep_base"] = grp["params_dict"].map(
            lambda p: f"{renderer}[{_kv(p, base_keys)}]" if base_keys else renderer)
    if "label" in df:
        user = df["label"].notna() & (df["label"].astype(str) != "")
        # A YAML label names the variant; the runner's own '<renderer>[...]' labels match ours.
        df.loc[user, "variant"] = df.loc[user, "label"].astype(str)
        df.loc[user, "sweep_base"] = df.loc[user, "label"].astype(str).map(_strip_sweep)
    depth_counts = df.groupby("sweep_base")["max_depth_param"].nunique()
    sweeps = set(depth_counts[depth_counts >= MIN_SWEEP_POINTS].index)
    df["sweep"] = df["sweep_base"].isin(sweeps) & df["max_depth_param"].notna()

    ok = df["status"] == OK
    num = lambda c: pd.to_numeric(df[c], errors="coerce") if c in df else pd.Series(np.nan, index=df.index)
    df["time_ms"] = (num("render_s") * 1000).where(ok)
    df["traverse_ms"] = (num("traverse_s") * 1000).where(ok)
    # The structure's own speed; stores from before the phases were timed have only end to end.
    df["speed_mrays"] = num("traverse_mrays_per_s").fillna(num("mrays_per_s")).where(ok)
    total_rays = num("rays").fillna(0) + num("shadow_rays").fillna(0)
    df["us_per_ray"] = (num("trace_s") / total_rays.replace(0, np.nan) * 1e6).where(ok)
    df["bytes_per_tri"] = (num("accel_bytes") / num("triangles").replace(0, np.nan)).where(ok)
    # object dtype: pandas would otherwise infer a string column and turn None into NaN (truthy).
    df["paper_scene"] = pd.Series([paper_data.paper_scene(s, t) for s, t in zip(df["scene"], num("triangles"))],
                                  index=df.index, dtype=object)
    df["triangles"] = num("triangles")
    df["scene_name"] = df["scene"]
    # Tables are keyed by (scene, variant, machine). Stores of several suites, or of one suite
    # re-run at another resolution, can hold the same scene name twice with different content:
    # name such scenes apart rather than show one and silently drop the other.
    if df["suite"].nunique() > 1:
        df["scene"] = df["scene"].astype(str) + " (" + df["suite"].astype(str) + ")"
    res = df["width"].astype("string").fillna("?") + "x" + df["height"].astype("string").fillna("?")
    multi_res = df.assign(_res=res).groupby("scene")["_res"].transform("nunique") > 1
    df.loc[multi_res, "scene"] = df.loc[multi_res, "scene"].astype(str) + " @" + res[multi_res]
    dup = df.duplicated(["machine_key", "scene", "variant"], keep=False)
    if dup.any():  # two parameter sets under one YAML label
        df.loc[dup, "variant"] = df.loc[dup, "variant"] + " #" + df[dup].groupby(
            ["machine_key", "scene", "variant"]).cumcount().add(1).astype(str)
    return df, machines, notes


# --------------------------------------------------------------------------- tables


@dataclass
class TCell:
    text: str = ""
    cls: str = ""
    title: str = ""
    footnote: int | None = None


@dataclass
class Table:
    """A table both templates can render: ``columns`` are (group, label); consecutive equal
    groups share one header cell; row header columns use group ""."""

    id: str
    title: str
    columns: list[tuple[str, str]]
    rows: list[list[TCell]]
    caption: str = ""
    notes: list[str] = field(default_factory=list)

    @property
    def groups(self) -> list[tuple[str, int]]:
        out: list[list] = []
        for group, _ in self.columns:
            if out and out[-1][0] == group:
                out[-1][1] += 1
            else:
                out.append([group, 1])
        return [(g, n) for g, n in out]

    @property
    def has_groups(self) -> bool:
        return any(g for g, _ in self.columns)


def fmt(x: Any, digits: int = 3) -> str:
    """Numbers for tables: thousands separators for big values, 3 significant digits otherwise."""
    if x is None or (isinstance(x, (float, np.floating)) and not np.isfinite(x)) or x is pd.NA:
        return "–"
    if isinstance(x, str):
        return x
    x = float(x)
    if x == 0:
        return "0"
    ax = abs(x)
    if ax >= 1000:
        return f"{x:,.0f}"
    if ax >= 100:
        return f"{x:.0f}"
    if ax >= 0.001:
        return f"{x:.{digits}g}"
    return f"{x:.2e}"


class _Footnotes:
    """Errors of non-ok cells, numbered once per report."""

    def __init__(self):
        self.items: list[str] = []
        self._index: dict[str, int] = {}

    def add(self, text: str) -> int:
        if text not in self._index:
            self.items.append(text)
            self._index[text] = len(self.items)
        return self._index[text]


def _status_cell(row: pd.Series, notes: _Footnotes) -> TCell:
    err = str(row.get("error") or "").strip()
    text = f"{row['status']}: {err}" if err and not err.startswith(str(row["status"])) else (err or str(row["status"]))
    where = f"{row['renderer']} on {row['scene']} ({row['machine_key']})"
    return TCell(str(row["status"]), f"status status-{row['status']}", text, notes.add(f"{where}: {text}"))


def _value_cell(row: pd.Series | None, col: str, notes: _Footnotes, suffix: str = "") -> TCell:
    if row is None:  # no such cell in the stores: not in the suite, or its run was cut short
        return TCell("not in store", "missing", "no cell for this renderer and scene in the stores")
    if row["status"] != OK:
        return _status_cell(row, notes)
    return TCell(fmt(row.get(col)) + suffix, "num")


def _order_scenes(df: pd.DataFrame) -> list[str]:
    first = df.drop_duplicates("scene").sort_values(["triangles", "scene"], na_position="last")
    return list(first["scene"])


def _order_variants(df: pd.DataFrame) -> list[str]:
    first = df.drop_duplicates("variant")
    pairs = sorted(zip(first["renderer"].astype(str), first["variant"].astype(str)),
                   key=lambda rv: (_renderer_rank(rv[0]), _natural(rv[1])))
    return [v for _, v in pairs]


def _scene_title(scene: str, df: pd.DataFrame) -> str:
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


def table1(df: pd.DataFrame, machines: dict[str, Machine], notes: _Footnotes) -> list[Table]:
    """The paper's Table 1: render ms by max depth and scene, one table per depth sweep."""
    out = []
    sweep = df[df["sweep"]]
    if sweep.empty:
        sweep_bases: list[str] = []
    else:
        sweep_bases = sorted(sweep["sweep_base"].unique(), key=lambda b: _renderer_rank(b.split("[")[0]))
    for base in sweep_bases or [None]:
        rows_df = sweep[sweep["sweep_base"] == base] if base else sweep
        scenes = _order_scenes(rows_df) if base else []
        matched = {rows_df.loc[rows_df["scene"] == s, "paper_scene"].iloc[0] for s in scenes}
        mkeys = [m for m in machines if (rows_df["machine_key"] == m).any()]
        columns: list[tuple[str, str]] = [("", "max depth")]
        getters = []
        for scene in scenes:
            ps = rows_df.loc[rows_df["scene"] == scene, "paper_scene"].iloc[0]
            group = _scene_title(scene, df) + (f" ≙ {ps}" if ps else "")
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
                    row.append(_value_cell(hit.iloc[-1] if len(hit) else None, col, notes))
            rows.append(row)
        title = (f"Table 1: render time by KD-tree max depth — {base}" if base
                 else "Table 1: render time by KD-tree max depth — the paper only")
        caption = ("Ours: render_s of one full pipeline pass (primary + shadow rays + shading) in ms, "
                   "build excluded, and beside it the traversal alone (traverse_s: intersect + occluded "
                   "on rays already in the renderer's memory). Paper: its Table 1 ("
                   + paper_data.MACHINE + "). The paper does not name Table 1's renderer; its numbers "
                   "match its GPU + KD-tree row of Table 2.")
        t = Table(f"table1-{_slug(base or 'paper')}", title, columns, rows, caption)
        if not base:
            t.notes.append("No renderer was run with a max_depth sweep (≥ 3 depths) in these stores; "
                           "run the paper suite to fill this table.")
        out.append(t)
    return out


def _table2_rows(df: pd.DataFrame) -> pd.DataFrame:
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


def table2(df: pd.DataFrame, machines: dict[str, Machine], notes: _Footnotes) -> Table:
    """The paper's Table 2: render ms by renderer and scene, the paper's rows beside ours."""
    t2 = _table2_rows(df)
    scenes = _order_scenes(t2)
    mkeys = list(machines)
    columns: list[tuple[str, str]] = [("", "renderer"), ("", "paper's row")]
    getters = []
    matched = set()
    for scene in scenes:
        ps = t2.loc[t2["scene"] == scene, "paper_scene"].iloc[0]
        matched.add(ps)
        group = _scene_title(scene, df) + (f" ≙ {ps}" if ps else "")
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
    variants = _order_variants(t2)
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
                cell = _value_cell(hit.iloc[-1] if len(hit) else None, col, notes)
                if (col == "time_ms" and len(hit) and hit.iloc[-1]["status"] == OK
                        and pd.notna(hit.iloc[-1].get("best_depth", np.nan))):
                    cell.text += f" @d{int(hit.iloc[-1]['best_depth'])}"
                row.append(cell)
        rows.append(row)
    present = {paper_data.paper_row(r, p) for r, p in zip(t2["renderer"], t2["params_dict"])}
    for ours, paper_row in paper_data.RENDERER_ROWS.items():
        if paper_row in present:
            continue
        need = _kv(paper_data.RENDERER_PARAMS.get(ours, {}), paper_data.RENDERER_PARAMS.get(ours, {}))
        name = f"{ours}[{need}]" if need else ours
        row = [TCell(f"{name} (not in these stores)", "rowhead missing"), TCell(paper_row, "paperrow")]
        for kind, what in getters:
            row.append(TCell(fmt(paper_data.TABLE2_MS[paper_row].get(what)), "num paper") if kind == "paper"
                       else TCell("not in store", "missing"))
        rows.append(row)
    caption = ("Ours: render_s (one full pipeline pass, build excluded) in ms, and the traversal alone "
               "(traverse_s); a depth sweep shows its fastest depth per scene (@d<depth>). Paper: its Table 2 (" + paper_data.MACHINE + "); "
               "'—' where the paper did not run the naive renderer.")
    return Table("table2", "Table 2: render time by renderer and scene", columns, rows, caption)


MAIN_COLUMNS = [("speed_mrays", "traverse Mrays/s"), ("mrays_per_s", "end-to-end Mrays/s"),
                ("traverse_ms", "traverse ms"), ("transfer_ms", "transfer ms"), ("pipeline_ms", "pipeline ms"),
                ("build_ms", "build ms"), ("build_compile_ms", "build compile ms"),
                ("bytes_per_tri", "B/tri"), ("nodes_per_ray", "nodes/ray"), ("tris_per_ray", "tris/ray")]
AGREE_COLUMNS = [("hit_mismatch", "hit mismatch"), ("t_rel_p99", "t rel p99"), ("occ_mismatch", "occ mismatch"),
                 ("psnr", "PSNR dB"), ("flip_mean", "FLIP mean")]


def _per_cell_table(df: pd.DataFrame, machines: dict[str, Machine], notes: _Footnotes, spec, tid: str,
                    title: str, caption: str) -> Table:
    scenes = _order_scenes(df)
    mkeys = list(machines)
    columns = [("", "scene"), ("", "triangles"), ("", "renderer")]
    for m in mkeys:
        group = machines[m].label if len(mkeys) > 1 else ""
        columns += [(group, label) for _, label in spec]
    rows = []
    for scene in scenes:
        sdf = df[df["scene"] == scene]
        for v in _order_variants(sdf):
            vdf = sdf[sdf["variant"] == v]
            tri = vdf["triangles"].dropna()
            row = [TCell(scene, "rowhead"), TCell(fmt(tri.iloc[0]) if len(tri) else "–", "num"),
                   TCell(v, "rowhead")]
            for m in mkeys:
                hit = vdf[vdf["machine_key"] == m]
                r = hit.iloc[-1] if len(hit) else None
                for i, (col, _) in enumerate(spec):
                    if r is not None and r["status"] != OK:
                        row.append(_status_cell(r, notes) if i == 0 else TCell("", "status-blank"))
                    else:
                        cell = (_value_cell(r, col, notes) if r is not None
                                else TCell("not in store" if i == 0 else "", "missing"))
                        remark = str(r.get("notes") or "").strip() if r is not None and i == 0 else ""
                        if remark:  # e.g. why agreement columns are empty: say it, don't just blank them
                            cell.footnote = notes.add(f"{r['variant']} on {r['scene']} ({r['machine_key']}): "
                                                      f"note: {remark}")
                            cell.title = remark
                        row.append(cell)
            rows.append(row)
    return Table(tid, title, columns, rows, caption)


def devices_table(df: pd.DataFrame, machines: dict[str, Machine]) -> Table:
    """What each renderer ran on, per machine (the store's ``device`` column)."""
    mkeys = list(machines)
    rows = []
    for v in _order_variants(df.drop_duplicates("renderer")):
        renderer = df.loc[df["variant"] == v, "renderer"].iloc[0]
        row = [TCell(str(renderer), "rowhead")]
        for m in mkeys:
            devs = df.loc[(df["renderer"] == renderer) & (df["machine_key"] == m), "device"].dropna().astype(str)
            devs = [d for d in dict.fromkeys(devs) if d]
            row.append(TCell(", ".join(devs) if devs else "–"))
        rows.append(row)
    return Table("devices", "Where each renderer ran",
                 [("", "renderer")] + [("", machines[m].label) for m in mkeys], rows,
                 "The store's device column: the backend or OpenCL device each renderer used.")


def main_table(df, machines, notes) -> Table:
    d = df.copy()
    for col in ("build", "trace", "transfer", "pipeline", "build_compile"):
        src = f"{col}_s"
        d[f"{col}_ms"] = pd.to_numeric(d[src], errors="coerce") * 1000 if src in d else np.nan
    return _per_cell_table(
        d, machines, notes, MAIN_COLUMNS, "main", "Speed, memory and work per ray",
        "traverse Mrays/s = (primary + shadow rays) / traverse_s: the structure's own speed, rays "
        "already in the renderer's memory (equal to end to end for renderers that trace numpy "
        "arrays); end-to-end Mrays/s divides by trace_s, numpy in and out (medians of repeats). "
        "transfer ms: rays in and results out; pipeline ms: the shared shading pipeline's own work "
        "in one render pass. build ms: the median of the builds after the first; build compile ms: "
        "the first build's extra cost (JIT compilation). B/tri: acceleration-structure bytes per triangle. nodes/ray, tris/ray: "
        "traversal counters on primary rays (renderers that count).")


def agreement_table(df, machines, notes) -> Table:
    return _per_cell_table(
        df, machines, notes, AGREE_COLUMNS, "agreement", "Agreement with the reference",
        "hit mismatch / occ mismatch: fraction of primary / shadow rays whose hit or occlusion differs "
        "from the reference renderer's; t rel p99: 99th percentile relative hit-distance error; PSNR and "
        "FLIP mean: the image against the reference image.")


def problems_table(df: pd.DataFrame) -> Table:
    bad = df[df["status"] != OK].copy()
    bad["_rank"] = bad["status"].map(lambda s: NOT_OK_ORDER.index(s) if s in NOT_OK_ORDER else -1)
    rows = []
    for _, r in bad.sort_values(["_rank", "scene", "renderer"]).iterrows():
        err = str(r.get("error") or "").strip() or "(no error text recorded)"
        tail = str(r.get("stderr_tail") or "").strip()
        rows.append([TCell(str(r["machine_key"]), "rowhead"), TCell(str(r["scene"])), TCell(str(r["variant"])),
                     TCell(str(r["status"]), f"status status-{r['status']}"), TCell(err, "error", tail)])
    return Table("problems", f"Cells that did not run ok ({len(rows)})",
                 [("", "machine"), ("", "scene"), ("", "renderer"), ("", "status"), ("", "error")], rows,
                 "Every cell whose status is not ok, with its one-line error (the HTML shows the "
                 "stderr tail on hover).")


def slopes_table(fits: list[dict], tid: str, title: str, caption: str) -> Table:
    rows = [[TCell(f["renderer"], "rowhead"), TCell(f["machine"]), TCell(f"{f['slope']:.2f}", "num"),
             TCell(str(f["points"]), "num"), TCell(f"{fmt(f['n_min'])} – {fmt(f['n_max'])}", "num")]
            for f in fits]
    return Table(tid, title, [("", "renderer"), ("", "machine"), ("", "slope"), ("", "points"),
                              ("", "triangles")], rows, caption)


# --------------------------------------------------------------------------- images


_SLUG = re.compile(r"[^A-Za-z0-9._-]+")


def _slug(text: str) -> str:
    return _SLUG.sub("-", str(text)).strip("-")[:80] or "x"


def image_grids(df: pd.DataFrame, machines: dict[str, Machine], out_dir: Path) -> list[dict]:
    """Per scene: one tile per (variant, machine) with its image and FLIP map, copied to images/."""
    t2 = _table2_rows(df)
    img_dir = out_dir / "images"
    grids = []
    several = len(machines) > 1
    for scene in _order_scenes(t2):
        sdf = t2[t2["scene"] == scene]
        refs = set(sdf.loc[sdf["role"] == "reference", "variant"]) if "role" in sdf else set()
        tiles = []
        # The reference first: every FLIP map in the row is measured against it.
        for v in sorted(_order_variants(sdf), key=lambda v: v not in refs):
            for m in machines:
                hit = sdf[(sdf["variant"] == v) & (sdf["machine_key"] == m)]
                if hit.empty:
                    continue
                r = hit.iloc[-1]
                tile = {"label": v + (f" @ {m}" if several else ""), "status": r["status"],
                        "error": str(r.get("error") or ""), "image": None, "flip": None, "missing": [],
                        "reference": r.get("role") == "reference",
                        "stats": (f"PSNR {fmt(r.get('psnr'))} dB · FLIP {fmt(r.get('flip_mean'))}"
                                  if r["status"] == OK else "")}
                for key, col in (("image", "image"), ("flip", "flip_map")):
                    rel = r.get(col)
                    if rel is None or (isinstance(rel, float) and math.isnan(rel)) or not str(rel):
                        continue
                    src = Path(r["store_dir"]) / str(rel)
                    if not src.is_file():
                        tile["missing"].append(f"{col} {rel} not found in {r['store']}")
                        continue
                    img_dir.mkdir(parents=True, exist_ok=True)
                    full = f"{m}_{scene}_{v}"
                    # Slugs are cut for readability; the hash keeps long labels from colliding.
                    digest = hashlib.sha1(full.encode()).hexdigest()[:8]
                    name = f"{_slug(full)[:60]}-{digest}_{key}{src.suffix}"
                    shutil.copyfile(src, img_dir / name)
                    tile[key] = f"images/{name}"
                tiles.append(tile)
        grids.append({"scene": scene, "title": _scene_title(scene, df), "tiles": tiles})
    return grids


# --------------------------------------------------------------------------- markdown


def _md_escape(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def md_table(t: Table) -> str:
    heads = [(f"{g} · {label}" if g else label) for g, label in t.columns]
    lines = ["| " + " | ".join(_md_escape(h) for h in heads) + " |",
             "|" + "|".join("---:" if i and any("num" in r[i].cls for r in t.rows) else "---"
                            for i in range(len(heads))) + "|"]
    for row in t.rows:
        cells = []
        for c in row:
            text = c.text + (f" [{c.footnote}]" if c.footnote else "")
            cells.append(_md_escape(text))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def render_markdown(ctx: dict) -> str:
    out = [f"# {ctx['title']}", "", ctx["summary"], "", "## Machines, versions and suites", ""]
    out.append(md_table(ctx["machines_table"]))
    out += ["", md_table(ctx["versions_table"]), ""]
    for note in ctx["notes"]:
        out += [f"- {note}"]
    out.append("")
    for section in ctx["sections"]:
        out += [f"## {section['title']}", ""]
        if section.get("text"):
            out += [section["text"], ""]
        for t in section.get("tables", []):
            out += [f"### {t.title}", "", t.caption, "", md_table(t), ""]
            out += [f"- {n}" for n in t.notes] + ([""] if t.notes else [])
        for c in section.get("charts", []):
            if c.ok:
                out += [f"### {c.title}", "", f"![{c.title}]({c.files['png']})", "", c.caption,
                        f"([SVG]({c.files['svg']}))", ""]
            else:
                out += [f"### {c.title}", "", f"*{c.note}*", ""]
    out += ["## Images", ""]
    for grid in ctx["grids"]:
        out += [f"### {grid['title']}", ""]
        heads, imgs, flips = [], [], []
        for tile in grid["tiles"]:
            alt = html.escape(tile["label"], quote=True)
            heads.append(_md_escape(tile["label"] + (" (reference)" if tile["reference"] else "")))
            # <img width> keeps a row of 512-pixel tiles readable on GitHub (Markdown has no size).
            imgs.append(f'<img src="{tile["image"]}" width="160" alt="{alt}">' if tile["image"]
                        else _md_escape(f"{tile['status']}: {tile['error']}" if tile["status"] != OK else "no image"))
            flips.append(f'<img src="{tile["flip"]}" width="160" alt="FLIP {alt}"><br>{tile["stats"]}'
                         if tile["flip"] else _md_escape(tile["stats"] or "–"))
        if heads:
            out += ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads), "| " + " | ".join(imgs) + " |",
                    "| " + " | ".join(flips) + " |", ""]
    if ctx["footnotes"]:
        out += ["## Errors and notes", ""]
        out += [f"{i}. {_md_escape(text)}" for i, text in enumerate(ctx["footnotes"], 1)]
        out.append("")
    out += [f"*Generated by `raybench report` at {ctx['generated']}.*", ""]
    return "\n".join(out)


# --------------------------------------------------------------------------- the report


def _machines_tables(machines: dict[str, Machine], df: pd.DataFrame) -> tuple[Table, Table]:
    rows, pkgs = [], {}
    for m in machines.values():
        mruns = m.runs or [{}]
        for r in mruns:
            suite = r.get("suite") or ", ".join(sorted(set(df.loc[df["machine_key"] == m.key, "suite"].dropna())))
            if isinstance(suite, dict):
                suite = suite.get("name", json.dumps(suite))
            rows.append([TCell(m.label, "rowhead"), TCell(m.cpu), TCell(m.cores, "num"),
                         TCell("; ".join(str(g) for g in r.get("gpus") or []) or "none"),
                         TCell(", ".join(r.get("opencl_devices") or []) or "none"),
                         TCell(str(r.get("os", m.os) or "")), TCell(str(suite)),
                         TCell(str(r.get("suite_hash", ""))[:12]), TCell(str(r.get("git_commit", ""))[:19]),
                         TCell(str(r.get("run_id", ""))),
                         TCell(str(r.get("started_at") or r.get("started") or ""))])
            for name, ver in (r.get("packages") or {}).items():
                pkgs.setdefault(name, {})[m.label] = str(ver)
    mt = Table("machines", "Machines and runs",
               [("", "machine"), ("", "CPU"), ("", "cores"), ("", "GPUs (nvidia-smi)"), ("", "OpenCL devices"),
                ("", "OS"), ("", "suite"),
                ("", "suite hash"), ("", "git commit"), ("", "run"), ("", "started")], rows)
    labels = [m.label for m in machines.values()]
    names = sorted(pkgs)
    # One row per machine: a dozen packages read better across than down.
    vrows = [[TCell(lb, "rowhead")] + [TCell(pkgs[n].get(lb, "–")) for n in names] for lb in labels]
    vt = Table("versions", "Package versions", [("", "machine")] + [("", n) for n in names], vrows)
    return mt, vt


def build_report(paths: list[str | Path], out_dir: str | Path, title: str | None = None) -> Path:
    """Write index.html, README.md, charts/ and images/ into ``out_dir``; returns index.html."""
    import jinja2

    if not paths:
        raise UserError("raybench report: no results given; pass one or more store folders, "
                        "e.g. raybench report results/quick -o reports/quick.")
    frames, runs = [], {}
    for p in paths:
        df, r = load_store(p)
        # Runs are looked up per store: a copied store can reuse a run id with other contents.
        df["run_id"] = df["store"] + "::" + df["run_id"].astype(str)
        runs.update({f"{Path(p)}::{rid}": dict(info, run_id=rid) for rid, info in r.items()})
        frames.append(df)
    df, machines, notes = prepare(frames, runs)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for sub in ("charts", "images"):
        # Stale files from an earlier report of other stores would be linked by nothing but
        # would mislead anyone browsing the folder.
        if (out / sub).is_dir():
            shutil.rmtree(out / sub)
    footnotes = _Footnotes()
    counts = df["status"].value_counts()
    status_text = ", ".join(f"{int(counts[s])} {s}" for s in (OK, *NOT_OK_ORDER) if s in counts)
    suites = sorted(set(df["suite"].dropna().astype(str)))
    title = title or f"raybench report: {', '.join(suites) or 'results'}"

    ok = df[df["status"] == OK]
    t2rows_ok = _table2_rows(df)
    t2rows_ok = t2rows_ok[t2rows_ok["status"] == OK]
    # Colours are keyed by this order; sweep points are not in it (one colour per sweep).
    order = _order_variants(_table2_rows(df))
    chart_dir = out / "charts"
    c_depth = charts.depth_sweep(ok, chart_dir)
    c_time, time_fits = charts.time_vs_triangles(t2rows_ok, chart_dir, order)
    c_build, build_fits = charts.build_vs_triangles(t2rows_ok, chart_dir, order)
    c_err = [charts.speed_vs_error(t2rows_ok, chart_dir, order, e) for e in ("hit_mismatch", "flip_mean")]
    c_bars = charts.throughput_bars(t2rows_ok, chart_dir, order)

    tables_paper = table1(df, machines, footnotes) + [table2(df, machines, footnotes)]
    sections = [
        {"id": "paper", "title": "The paper's tables, reproduced",
         "text": f"Paper: {paper_data.SOURCE}. {paper_data.mapping_text()}",
         "tables": tables_paper, "charts": [c_depth]},
        {"id": "speed", "title": "Speed, memory and work",
         "tables": [main_table(df, machines, footnotes), devices_table(df, machines)],
         "charts": [c_bars]},
        {"id": "scaling", "title": "Scaling with triangle count",
         "tables": [t for t in (
             slopes_table(time_fits, "slopes-trace", "Fitted slopes: trace time per ray against N",
                          "log10(µs per ray) = slope · log10(triangles) + c, least squares per renderer.")
             if time_fits else None,
             slopes_table(build_fits, "slopes-build", "Fitted slopes: build time against N",
                          "log10(build ms) = slope · log10(triangles) + c, least squares per renderer.")
             if build_fits else None) if t is not None],
         "charts": [c_time, c_build]},
        {"id": "accuracy", "title": "Accuracy", "tables": [agreement_table(df, machines, footnotes)],
         "charts": c_err},
    ]
    problems = problems_table(df)
    if problems.rows:
        sections.append({"id": "problems", "title": "Cells that did not run ok", "tables": [problems]})
    sections = [{"text": "", "tables": [], "charts": [], **s} for s in sections]
    grids = image_grids(df, machines, out)
    mt, vt = _machines_tables(machines, df)
    ctx = {
        "title": title,
        "summary": (f"{len(df)} cells ({status_text}) from {len(paths)} store(s): "
                    f"{', '.join(str(p) for p in paths)}; suite(s): {', '.join(suites) or 'unknown'}; "
                    f"machine(s): {'; '.join(m.label for m in machines.values())}."),
        "machines_table": mt, "versions_table": vt, "notes": notes, "sections": sections, "grids": grids,
        "footnotes": footnotes.items,
        "generated": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
    }
    env = jinja2.Environment(loader=jinja2.PackageLoader("harness.publish", "templates"),
                             autoescape=True, undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True)
    index = out / "index.html"
    index.write_text(env.get_template("report.html.j2").render(**ctx), encoding="utf-8")
    (out / "README.md").write_text(render_markdown(ctx), encoding="utf-8")
    return index


__all__ = ["build_report", "load_store", "prepare", "fmt", "Table", "TCell"]
