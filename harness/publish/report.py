"""``raybench report``: Markdown and self-contained HTML reports from one or several result stores.

    build_report(["results/quick", "results/gpu"], "reports/quick") -> Path of index.html

Output folder: ``index.html`` (Jinja2, autoescaped), ``README.md`` (GitHub Markdown),
``charts/*.png|svg`` and ``images/*.png``, all referenced by relative paths so the folder works
from the file system, on GitHub and when copied elsewhere.

The pieces live beside it: ``tables`` (the table model, formatting and the per-cell tables),
``paper`` (the paper's Tables 1 and 2 beside ours), ``claims`` (the paper's claims with a
verdict per machine, which open the paper section), ``structures`` (which counting structure
wins on which scene for camera and shadow rays, and the counters behind it), ``scaling`` (the
scaling section: traversal per phase, build, bytes per triangle and rays per joule against
triangle count, fitted per structure), ``images`` (image grids), ``charts``
(matplotlib figures) and ``templates/`` (the HTML). This module loads stores, prepares one
frame for all of them, and writes the folder.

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
- Levels of detail (``harness.publish.lod``) get a section of their own: the coarsest level
  within the suite's FLIP budget per scene, and each level's error and cost. Their levels are
  also ordinary scenes in every other table (``dragon@lod0.25``).
- Images are copied beside the HTML rather than embedded as base64: a suite has dozens of
  512x512 images and the README needs files anyway.
"""
from __future__ import annotations

import datetime as _dt
import html
import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from harness.analyze.gate import STEAL_WARN
from harness.publish import charts, claims, fronts, paper_data, scaling, structures
from harness.publish.images import image_grids
from harness.publish.lod import lod_tables
from harness.publish.paper import table2_rows, table1, table2
from harness.publish.tables import (AGREE_COLUMNS, MAIN_COLUMNS, NOT_OK_ORDER, OK,
                                    Machine, Table, TCell, Footnotes, kv_cell, md_escape, natural_key, order_variants,
                                    agreement_table, devices_table, fmt, main_table, md_table, noisy_table, problems_table,
                                    is_cpu_opencl_device, numeric)
from harness.store import results as store_io
from harness.errors import UserError

# The paper's Table 1 sweeps the KD-tree's depth: rows whose sweep axis is this parameter give
# its columns (``max_depth_param``). Which parameter a suite sweeps is the suite's (``sweep:``)
# or, where it names none, the one numeric parameter that takes MIN_SWEEP_POINTS or more values
# among a renderer's cells: the report knows no renderer's parameters.
SWEEP_PARAM = "max_depth"
MIN_SWEEP_POINTS = 3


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


def _strip_sweep(label: str, axis: str | None = SWEEP_PARAM) -> str:
    """'kd-cpu[split=median,max_depth=8]' -> 'kd-cpu[split=median]'; 'x[max_depth=2]' -> 'x'."""
    name, sep, rest = label.partition("[")
    if not axis or not sep or not rest.endswith("]"):
        return label
    kept = [kv for kv in rest[:-1].split(",") if kv and not kv.startswith(f"{axis}=")]
    return f"{name}[{','.join(kept)}]" if kept else name


def _suite_facts(runs: dict[str, dict]) -> tuple[dict[str, int], dict[str, str]]:
    """From the run records: each renderer's place in its suite's list (the first suite that
    lists it, runs in start order), and each suite's named sweep axis (``sweep:``)."""
    order: dict[str, int] = {}
    sweeps: dict[str, str] = {}
    for info in sorted(runs.values(), key=lambda i: str(i.get("started_at") or "")):
        conf = info.get("suite_config") or {}
        for entry in conf.get("renderers") or []:
            name = entry.get("name") if isinstance(entry, dict) else None
            if isinstance(name, str) and name not in order:
                order[name] = len(order)
        if isinstance(conf.get("sweep"), str) and isinstance(conf.get("suite"), str):
            sweeps[conf["suite"]] = conf["sweep"]
    return order, sweeps


def _sweep_axis(params: pd.Series, varying: list[str], named: str | None) -> str | None:
    """The parameter a renderer's cells sweep: the suite's named one where they vary it, else
    the one numeric varying parameter with MIN_SWEEP_POINTS or more values, else none."""
    if named in varying:
        return named
    numeric_axes = []
    for k in varying:
        given = params.map(lambda p: p.get(k) is not None)  # cells left at the default are no sweep point
        values = pd.to_numeric(params.map(lambda p: p.get(k)), errors="coerce")
        if values[given].notna().all() and values.nunique() >= MIN_SWEEP_POINTS:
            numeric_axes.append(k)
    return numeric_axes[0] if len(numeric_axes) == 1 else None


def _flat_run(run: dict) -> dict:
    """runs/<id>.json nests the machine description under "machine" (harness.run.machine.FIELDS);
    lift it beside the run's own keys (suite, suite_hash, started_at, ...)."""
    inner = run.get("machine")
    if isinstance(inner, dict):
        return {**inner, **{k: v for k, v in run.items() if k != "machine"}}
    return dict(run)


def _row_facts(runs: dict[str, dict], run_id, machine_id) -> dict:
    """The facts of the machine that ran a row: ``machines[machine_id]`` of its run (one per
    worker of a distributed run) over the run's own keys, else the run's (flattened) machine."""
    run = dict(runs.get(run_id) or {})
    per = (run.get("machines") or {}).get(machine_id) if isinstance(machine_id, str) else None
    return {**run, **per} if isinstance(per, dict) else run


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
        if is_cpu_opencl_device(dev):
            continue
        name = dev.split(": ", 1)[-1].strip()
        if name not in counts:
            out.append(name)
    return list(dict.fromkeys(out))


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
    # different machines, so the key also carries the non-CPU OpenCL devices of the machine that
    # ran the row: its own facts (a distributed run lists one per worker) else its run's.
    mids = df["machine_id"] if "machine_id" in df else pd.Series([None] * len(df), index=df.index)
    pairs = list(zip(df["run_id"], mids))
    accel = {p: " + ".join(_accelerators(_row_facts(runs, *p))) for p in dict.fromkeys(pairs)}
    df["machine_key"] = [m if not accel[p] else f"{m} + {accel[p]}" for m, p in zip(machine.astype(str), pairs)]

    machines: dict[str, Machine] = {}
    for key, grp in df.groupby("machine_key", sort=False):
        m_pairs = dict.fromkeys(zip(grp["run_id"], mids.loc[grp.index]))
        m_runs = [_row_facts(runs, r, mid) for r, mid in m_pairs if r in runs]
        cpu = next((r["cpu_model"] for r in m_runs if r.get("cpu_model")), "unknown")
        cores = next((str(r["cores"]) for r in m_runs if r.get("cores")), "")
        accel = list(dict.fromkeys(a for r in m_runs for a in _accelerators(r)))
        machines[key] = Machine(key, key, cpu, cores, accel, next((r.get("os", "") for r in m_runs), ""), m_runs)
    df["machine_label"] = df["machine_key"].map(lambda k: machines[k].label)

    # Several runs of one cell on one machine: keep the latest row (stores are in run order).
    df["params_dict"] = df["params"].map(_params)
    df["params_key"] = df["params_dict"].map(lambda p: json.dumps(p, sort_keys=True, default=str))
    # Ray sets (``ray_set``): a store from before them traced camera rays only.
    df["ray_set"] = df["ray_set"].fillna("primary").astype(str) if "ray_set" in df else "primary"
    key = ["machine_key", "suite", "scene", "renderer", "params_key", "width", "height", "ray_set"]
    # Every run's samples of a cell stay beside its latest row (``runs_samples``: run_id ->
    # traverse samples): a ratio between two cells stored by several runs gets its interval over
    # runs (harness.analyze.compare.across_runs).
    history = {}
    samples_col = df["traverse_samples_s"] if "traverse_samples_s" in df else pd.Series([None] * len(df))
    for k, idx in df.groupby(key, dropna=False, sort=False).groups.items():
        history[k] = {str(df.at[i, "run_id"]): list(samples_col.at[i]) for i in idx
                      if samples_col.at[i] is not None and not (isinstance(samples_col.at[i], float))
                      and df.at[i, "status"] == OK}
    df["runs_samples"] = [history.get(tuple(r)) for r in df[key].itertuples(index=False, name=None)]
    before = len(df)
    df = df.drop_duplicates(subset=key, keep="last").reset_index(drop=True)
    if len(df) < before:
        notes.append(f"{before - len(df)} older rows of cells re-run on the same machine were left out "
                     "(the latest row of each cell is shown).")

    notes += _steal_note(df)

    # Variant labels: renderer plus the parameters that vary among its cells.
    order, named_sweeps = _suite_facts(runs)
    df["suite_rank"] = df["renderer"].map(order).astype(float)
    df["variant"] = df["renderer"].astype(str)
    df["sweep_base"] = df["variant"]
    df["sweep_param"] = None
    df["sweep_value"] = np.nan
    for renderer, grp in df.groupby("renderer"):
        keys = sorted({k for p in grp["params_dict"] for k in p})
        varying = [k for k in keys if grp["params_dict"].map(lambda p: json.dumps(p.get(k), default=str)).nunique() > 1]
        suites = grp["suite"].dropna().astype(str).unique() if "suite" in grp else []
        named = next((named_sweeps[s] for s in suites if s in named_sweeps), None)
        axis = _sweep_axis(grp["params_dict"], varying, named)
        base_keys = [k for k in varying if k != axis]
        df.loc[grp.index, "variant"] = grp["params_dict"].map(
            lambda p: f"{renderer}[{kv_cell(p, varying)}]" if varying else renderer)
        df.loc[grp.index, "sweep_base"] = grp["params_dict"].map(
            lambda p: f"{renderer}[{kv_cell(p, base_keys)}]" if base_keys else renderer)
        if axis is not None:
            df.loc[grp.index, "sweep_param"] = axis
            df.loc[grp.index, "sweep_value"] = pd.to_numeric(grp["params_dict"].map(lambda p: p.get(axis)),
                                                             errors="coerce")
    if "label" in df:
        user = df["label"].notna() & (df["label"].astype(str) != "")
        # A YAML label names the variant; the runner's own '<renderer>[...]' labels match ours.
        df.loc[user, "variant"] = df.loc[user, "label"].astype(str)
        df.loc[user, "sweep_base"] = [_strip_sweep(lbl, axis) for lbl, axis in
                                      zip(df.loc[user, "label"].astype(str), df.loc[user, "sweep_param"])]
    counts = df.groupby("sweep_base")["sweep_value"].nunique()
    sweeps = set(counts[counts >= MIN_SWEEP_POINTS].index)
    df["sweep"] = df["sweep_base"].isin(sweeps) & df["sweep_value"].notna()
    # the paper's Table 1 axis; null for other sweeps
    df["max_depth_param"] = df["sweep_value"].where(df["sweep_param"] == SWEEP_PARAM)

    ok = df["status"] == OK
    df["time_ms"] = (numeric(df, "render_s") * 1000).where(ok)
    df["traverse_ms"] = (numeric(df, "traverse_s") * 1000).where(ok)
    # The structure's own speed; stores from before the phases were timed have only end to end.
    df["speed_mrays"] = numeric(df, "traverse_mrays_per_s").fillna(numeric(df, "mrays_per_s")).where(ok)
    total_rays = numeric(df, "rays").fillna(0) + numeric(df, "shadow_rays").fillna(0)
    df["us_per_ray"] = (numeric(df, "trace_s") / total_rays.replace(0, np.nan) * 1e6).where(ok)
    df["bytes_per_tri"] = (numeric(df, "accel_bytes") / numeric(df, "triangles").replace(0, np.nan)).where(ok)
    # object dtype: pandas would otherwise infer a string column and turn None into NaN (truthy).
    df["paper_scene"] = pd.Series([paper_data.paper_scene(s, t) for s, t in zip(df["scene"], numeric(df, "triangles"))],
                                  index=df.index, dtype=object)
    df["triangles"] = numeric(df, "triangles")
    df["scene_name"] = df["scene"]
    # Tables are keyed by (scene, variant, machine). Stores of several suites, or of one suite
    # re-run at another resolution, can hold the same scene name twice with different content:
    # name such scenes apart rather than show one and silently drop the other.
    if df["suite"].nunique() > 1:
        df["scene"] = df["scene"].astype(str) + " (" + df["suite"].astype(str) + ")"
    res = df["width"].astype("string").fillna("?") + "x" + df["height"].astype("string").fillna("?")
    multi_res = df.assign(_res=res).groupby("scene")["_res"].transform("nunique") > 1
    df.loc[multi_res, "scene"] = df.loc[multi_res, "scene"].astype(str) + " @" + res[multi_res]
    dup = df.duplicated(["machine_key", "scene", "variant", "ray_set"], keep=False)
    if dup.any():  # two parameter sets under one YAML label
        df.loc[dup, "variant"] = df.loc[dup, "variant"] + " #" + df[dup].groupby(
            ["machine_key", "scene", "variant", "ray_set"]).cumcount().add(1).astype(str)
    return df, machines, notes


def _steal_note(df: pd.DataFrame) -> list[str]:
    """A note naming the ok cells timed while the host's hypervisor took more than
    ``STEAL_WARN`` of the CPU time (``steal_frac``): their speeds reflect the host's other
    guests as much as the renderer. None for stores without the column."""
    if "steal_frac" not in df:
        return []
    steal = numeric(df, "steal_frac").where(df["status"] == OK)
    busy = df[steal > STEAL_WARN]
    if busy.empty:
        return []
    worst = steal[busy.index].max()
    names = ", ".join(f"{r['scene']} / {r.get('label') or r['renderer']} ({steal[i]:.0%})"
                      for i, r in busy.sort_values("steal_frac", ascending=False).head(5).iterrows())
    more = f" and {len(busy) - 5} more" if len(busy) > 5 else ""
    return [f"{len(busy)} of {int(steal.notna().sum())} cells were timed while the host took more than "
            f"{STEAL_WARN:.0%} of the CPU time (CPU steal, up to {worst:.0%}): {names}{more}. Their "
            "speeds depend on the host's other work; re-run them on a quiet machine to compare."]


# --------------------------------------------------------------------------- markdown


def render_markdown(ctx: dict) -> str:
    out = [f"# {ctx['title']}", "", ctx["summary"], ""]
    if ctx.get("answer") is not None:
        t = ctx["answer"]
        out += [f"## {t.title}", "", t.caption, "", md_table(t), ""]
    out += ["## Machines, versions and suites", ""]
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
            heads.append(md_escape(tile["label"] + (" (reference)" if tile["reference"] else "")))
            # <img width> keeps a row of 512-pixel tiles readable on GitHub (Markdown has no size).
            imgs.append(f'<img src="{tile["image"]}" width="160" alt="{alt}">' if tile["image"]
                        else md_escape(f"{tile['status']}: {tile['error']}" if tile["status"] != OK else "no image"))
            flips.append(f'<img src="{tile["flip"]}" width="160" alt="FLIP {alt}"><br>{tile["stats"]}'
                         if tile["flip"] else md_escape(tile["stats"] or "–"))
        if heads:
            out += ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads), "| " + " | ".join(imgs) + " |",
                    "| " + " | ".join(flips) + " |", ""]
    if ctx["footnotes"]:
        out += ["## Errors and notes", ""]
        out += [f"{i}. {md_escape(text)}" for i, text in enumerate(ctx["footnotes"], 1)]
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


# --------------------------------------------------------------------------- the output folder
#
# A report owns only what it wrote: ``.raybench-report.json`` (the manifest) lists those files.
# The report is made in a temporary folder inside the output folder and each file is then
# ``os.replace``-d into place (a symlink at a target is replaced, not followed); the files the
# previous report listed and this one did not write are removed, and nothing else is. A folder
# that is not empty and holds no manifest is someone else's: refused unless ``force``. A folder
# written by raybench before manifests existed (its index.html says "Generated by raybench
# report") is adopted: its files are written over and nothing is removed. A store (or a folder
# inside one) is never a report's folder, with or without ``force``.

MANIFEST = ".raybench-report.json"
MANIFEST_FORMAT = 1
_LEGACY_MARK = "Generated by raybench report at"


def _safe_relative(rel: Any) -> bool:
    if not isinstance(rel, str) or not rel or "\\" in rel:
        return False
    parts = Path(rel).parts
    return not Path(rel).is_absolute() and all(p not in ("", ".", "..") for p in parts)


def _targets_table(frames: list[pd.DataFrame], runs: dict[str, dict]) -> Table | None:
    """The suite's targets judged over every run of the stores (``raybench targets``'s table),
    or None where no run's suite declares targets."""
    from harness.analyze import compare, targets

    declared = targets.stored_targets(runs)
    if not declared:
        return None
    verdicts = targets.evaluate(pd.concat(frames, ignore_index=True), declared)
    head = targets.header(compare.CONFIDENCE)
    rows = [[TCell(c, "rowhead" if i == 0 else ("num" if i in (4, 5, 6) else "")) for i, c in enumerate(cells)]
            for cells in targets.table_rows(verdicts)]
    return Table("targets", "Targets: met, missed or undecided over runs", [("", h) for h in head], rows,
                 "Each target is a ratio of two cells' metric, taken in every run of the store (each run "
                 "a fresh set of processes: raybench run SUITE --runs N); median of the runs' ratios, "
                 f"its distribution-free {compare.CONFIDENCE:.0%} interval (order statistics; five runs "
                 "decide at 90 %), and met when the whole interval clears the bound, missed when the whole "
                 "interval is on the wrong side, undecided otherwise. The same table as `raybench targets STORE`.")



def read_manifest(out: Path) -> list[str] | None:
    """The files the report in ``out`` wrote, from its manifest (None when there is none)."""
    path = out / MANIFEST
    if not path.exists() and not path.is_symlink():
        return None
    fix = (f"Remove {path} if that folder is not a raybench report, or give another folder with -o")
    try:
        if path.is_symlink() or not path.is_file():
            raise ValueError("not a regular file")
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: not a readable report manifest ({' '.join(str(exc).split())[:120]}). {fix}.") from None
    files = data.get("files") if isinstance(data, dict) else None
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT or not isinstance(files, list) \
            or not all(_safe_relative(f) for f in files):
        raise UserError(f"{path}: not a raybench report manifest (format {MANIFEST_FORMAT}, a list of files inside "
                        f"the folder). {fix}.")
    return list(files)


def _is_legacy_report(out: Path) -> bool:
    index = out / "index.html"
    try:
        return index.is_file() and not index.is_symlink() and _LEGACY_MARK in index.read_text(
            encoding="utf-8", errors="replace")[-4096:]
    except OSError:
        return False


def _inside(path: Path, folder: Path) -> bool:
    try:
        return path.resolve().is_relative_to(folder.resolve())
    except OSError:
        return False


def claim_output(out: Path, stores: list[Path], force: bool = False) -> list[str]:
    """The files of ``out`` the report may replace or remove (its manifest's list; [] for a new
    or empty folder, an adopted old report or ``force``); UserError for a folder that is a
    store, lies inside one, or is not empty and not a report's (see the section comment)."""
    if out.exists() and not out.is_dir():
        raise UserError(f"-o {out}: is a file, not a folder; give the folder the report goes in.")
    for store in stores:
        if _inside(out, store):
            raise UserError(f"-o {out}: is inside the results store {store}; a report never writes into a store. "
                            "Give another folder, e.g. -o reports/<name>.")
    if (out / store_io.CELLS).exists() or (out / "runs").is_dir():
        raise UserError(f"-o {out}: holds a results store ({store_io.CELLS} or runs/); a report never writes "
                        "into a store. Give another folder, e.g. -o reports/<name>.")
    owned = read_manifest(out)
    if owned is not None:
        return owned
    if not out.exists() or not any(out.iterdir()) or _is_legacy_report(out) or force:
        return []
    raise UserError(f"-o {out}: the folder is not empty and holds no raybench report ({MANIFEST}), so a report "
                    "would write over files that are not its own. Give a new or empty folder, or pass --force "
                    "to write the report's files into it (nothing else there is removed).")


def _commit(staging: Path, out: Path, owned: list[str], stores: list[Path]) -> list[str]:
    """Move every file of ``staging`` to the same place in ``out``, then remove the files of
    ``owned`` that this report did not write; the manifest lists the new set. Returns it."""
    from harness.store import safe_io

    new = sorted(p.relative_to(staging).as_posix() for p in staging.rglob("*") if p.is_file())
    # Listed first as owned (old and new), so a report stopped half way still owns what it moved.
    safe_io.write_json(out / MANIFEST, {"format": MANIFEST_FORMAT, "made_by": "raybench report",
                                        "files": sorted(set(owned) | set(new))})
    for rel in new:
        parts = Path(rel).parts
        dest = safe_io.ensure_dir(out, *parts[:-1]) / parts[-1]
        if any(_inside(dest, s) for s in stores):
            raise UserError(f"{dest}: lies inside a results store given to the report; a report never writes "
                            "into a store. Give another folder with -o.")
        if dest.is_dir() and not dest.is_symlink():
            raise UserError(f"{dest}: is a folder where the report writes a file. Move it away, or give another "
                            "folder with -o.")
        os.replace(staging / rel, dest)
    stale = sorted(set(owned) - set(new))
    for rel in stale:
        path = out / rel
        if not _inside(path.parent, out) or any(_inside(path, s) for s in stores):
            continue  # a listed file whose folder now leads elsewhere is not the report's any more
        if path.is_symlink() or path.is_file():
            path.unlink()
        for parent in path.parents:  # folders the report's files leave empty go too
            if parent == out or not parent.is_relative_to(out):
                break
            try:
                parent.rmdir()
            except OSError:
                break
    safe_io.write_json(out / MANIFEST, {"format": MANIFEST_FORMAT, "made_by": "raybench report", "files": new})
    return new


EMBED_TYPES = {".png": "image/png", ".svg": "image/svg+xml"}
EMBED_MAX_BYTES = 4 << 20  # a larger file stays a link, so one image cannot bloat the page


def data_uri(folder: Path, rel) -> str:
    """``rel`` (a chart or image path relative to the report folder) as a base64 data URI, or
    ``rel`` itself where it is not a file of the folder, not a PNG/SVG, or too large."""
    import base64

    if not rel:
        return rel
    path = (folder / str(rel)).resolve()
    kind = EMBED_TYPES.get(path.suffix.lower())
    if kind is None or not path.is_relative_to(folder.resolve()) or not path.is_file() \
            or path.stat().st_size > EMBED_MAX_BYTES:
        return rel
    return f"data:{kind};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def build_report(paths: list[str | Path], out_dir: str | Path, title: str | None = None,
                 force: bool = False, linked: bool = False) -> Path:
    """Write index.html, README.md, charts/ and images/ into ``out_dir``; returns index.html.

    The folder keeps everything the report did not write (see ``claim_output``); ``force``
    writes into a folder that is not empty and not a report's. index.html embeds its charts
    and images as data URIs (one file to mail or copy), unless ``linked``: then it links the
    files beside it, as README.md always does."""
    if not paths:
        raise UserError("raybench report: no results given; pass one or more store folders, "
                        "e.g. raybench report results/quick -o reports/quick.")
    out = Path(out_dir)
    stores = [store_io.cells_path(p).parent for p in paths]
    owned = claim_output(out, stores, force)
    from harness.store import safe_io

    safe_io.ensure_dir(out)
    staging = Path(tempfile.mkdtemp(prefix=".report-", suffix=safe_io.TEMP_MARK, dir=out))
    try:
        index = _build_into(paths, staging, out / "images", title, linked)
        _commit(staging, out, owned, stores)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out / index.name


def _build_into(paths: list[str | Path], out: Path, published: Path, title: str | None,
                linked: bool = False) -> Path:
    """The report's files, written into the fresh folder ``out``; ``published``: the images of
    the report this one replaces (reused by name where a store has none)."""
    import jinja2

    frames, runs = [], {}
    for p in paths:
        df, r = load_store(p)
        # Runs are looked up per store: a copied store can reuse a run id with other contents.
        df["run_id"] = df["store"] + "::" + df["run_id"].astype(str)
        runs.update({f"{Path(p)}::{rid}": dict(info, run_id=rid) for rid, info in r.items()})
        frames.append(df)
    target_table = _targets_table(frames, runs)
    df_all, machines, notes = prepare(frames, runs)
    # The paper's tables, the speed and accuracy tables and the images are about camera rays;
    # the ray sets have their own section (harness.publish.fronts).
    df = df_all[df_all["ray_set"] == "primary"]
    # A published store ships without its images, so re-publishing a report from it keeps the
    # images the folder already has for the same cells (image_grids reuses them by name); the
    # previous report's other files are removed by _commit: stale files linked by nothing would
    # mislead anyone browsing the folder.
    footnotes = Footnotes()
    counts = df_all["status"].value_counts()
    status_text = ", ".join(f"{int(counts[s])} {s}" for s in (OK, *NOT_OK_ORDER) if s in counts)
    suites = sorted(set(df["suite"].dropna().astype(str)))
    title = title or f"raybench report: {', '.join(suites) or 'results'}"

    ok = df[df["status"] == OK]
    t2rows_ok = table2_rows(df)
    t2rows_ok = t2rows_ok[t2rows_ok["status"] == OK]
    # Colours are keyed by this order; sweep points are not in it (one colour per sweep).
    order = order_variants(table2_rows(df))
    chart_dir = out / "charts"
    c_depth = charts.depth_sweep(ok, chart_dir)
    c_err = [charts.speed_vs_error(t2rows_ok, chart_dir, order, e) for e in ("hit_mismatch", "flip_mean")]
    c_bars = charts.throughput_bars(t2rows_ok, chart_dir, order)

    claims_t = claims.claims_table(df, machines)
    tables_paper = ([claims_t] if claims_t else []) + table1(df, machines, footnotes) + [table2(df, machines, footnotes)]
    sections = [
        {"id": "paper", "title": "The paper's tables, reproduced",
         "text": f"Paper: {paper_data.SOURCE}. {paper_data.mapping_text()}",
         "tables": tables_paper, "charts": [c_depth]},
        {"id": "speed", "title": "Speed, memory and work",
         "tables": [main_table(df, machines, footnotes), devices_table(df, machines)],
         "charts": [c_bars]},
        *([st] if (st := structures.section(df, chart_dir, order)) else []),
        scaling.section(table2_rows(df), chart_dir, order, footnotes),
        {"id": "accuracy", "title": "Accuracy", "tables": [agreement_table(df, machines, footnotes)],
         "charts": c_err},
    ]
    lod = lod_tables(df, machines, runs, footnotes)
    if lod:
        sections.append({"id": "lod", "title": "Levels of detail", "tables": lod})
    if fronts.has_ray_sets(df_all):
        sections.append({"id": "fronts", "title": "Speed against error per ray set",
                         "text": fronts.SETS_TEXT, "tables": [fronts.robustness_table(df_all)],
                         "charts": [fronts.fronts_chart(df_all, chart_dir, order)]})
    if target_table is not None:
        sections.append({"id": "targets", "title": "Targets", "tables": [target_table]})
    noisy = noisy_table(df)
    if noisy.rows:
        sections.append({"id": "noisy", "title": "Noisy timings", "tables": [noisy]})
    problems = problems_table(df_all)
    if problems.rows:
        sections.append({"id": "problems", "title": "Cells that did not run ok", "tables": [problems]})
    sections = [{"text": "", "tables": [], "charts": [], **s} for s in sections]
    grids = image_grids(df, machines, out, published if published.is_dir() else None)
    mt, vt = _machines_tables(machines, df_all)
    answer = fronts.answer_table(df_all)
    ctx = {
        "title": title,
        "answer": answer if answer.rows else None,
        "summary": (f"{len(df_all)} cells ({status_text}) from {len(paths)} store(s): "
                    f"{', '.join(str(p) for p in paths)}; suite(s): {', '.join(suites) or 'unknown'}; "
                    f"machine(s): {'; '.join(m.label for m in machines.values())}."),
        "machines_table": mt, "versions_table": vt, "notes": notes, "sections": sections, "grids": grids,
        "footnotes": footnotes.items,
        "generated": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
    }
    env = jinja2.Environment(loader=jinja2.PackageLoader("harness.publish", "templates"),
                             autoescape=True, undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True)
    def embed(rel):  # a file this report wrote, else one of the published report it replaces
        uri = data_uri(out, rel)
        return uri if uri != rel else data_uri(published.parent, rel)

    env.filters["embed"] = (lambda rel: rel) if linked else embed
    index = out / "index.html"
    index.write_text(env.get_template("report.html.j2").render(**ctx), encoding="utf-8")
    (out / "README.md").write_text(render_markdown(ctx), encoding="utf-8")
    return index


__all__ = ["build_report", "claim_output", "load_store", "prepare", "fmt", "Table", "TCell", "MANIFEST"]
