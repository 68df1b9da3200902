"""Baselines: a store's latest cells as one JSON file the gate compares against.

    raybench baseline RESULTS -o configs/baselines/quick.json [--loose embree --loose mitsuba]

The file is meant to be committed and reviewed: sorted keys, one cell per key
``scene|triangles|label|WxH`` (what the cell measures, not its ``cell_id``, so a
baseline from another output folder or suite file of the same matrix still matches), each with
its status, its deterministic metrics, the tolerance of each, and its raw timing samples
(readable keys; cells are matched by ``measure_key``: what they measure, resolved parameters
included).
At the top: the machine fingerprint, package versions, suite hash and git commit of the run
that made it (from the store's ``runs/<run_id>.json``), so a diff of the file says what moved.

Tolerances (absolute, per metric, editable in the file):
- counts (``hits``, ``occluded``, ``rays``, ``shadow_rays``, ``accel_bytes``, ``nan_count``):
  exact. The rays are fixed by the suite and a renderer's answer for a fixed ray is
  deterministic, so any change is a change of the code.
- ``nodes_per_ray`` / ``tris_per_ray`` / ``boxes_per_ray``: exact. They are float means, but of integer counters
  over a fixed ray set, summed in a fixed order, so they reproduce bit for bit.
- mismatch and leak fractions (``hit_mismatch``, ``occ_mismatch``, ``false_miss``, ...): exact,
  for the same reason: they are counts divided by a fixed ray count.
- renderers given with ``--loose`` (default: embree, mitsuba): hits and occlusions within 0.1 %
  of the rays and fractions within 1e-3. Their traversal is a library's own kernel, and a
  library update may flip a few edge rays; the versions at the top say which library moved.
  (Exact tolerances for them were rejected: the baseline would fail on every library update and
  then be regenerated blindly, which is worse than a small stated tolerance.)
Timing samples are rounded to 6 significant digits: far below run-to-run noise, and it keeps
the file short.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from harness.errors import UserError
from harness.store import results

FORMAT = 1
KEY = ["scene", "triangles", "renderer", "params", "width", "height"]
COUNTS = ("rays", "shadow_rays", "hits", "occluded", "accel_bytes", "nan_count")
MEANS = ("nodes_per_ray", "tris_per_ray", "boxes_per_ray")
FRACTIONS = ("hit_mismatch", "occ_mismatch", "false_miss", "false_hit", "false_miss_edge", "leak",
             "closest_mismatch", "occ_false_block", "occ_false_pass")
DETERMINISTIC = COUNTS + MEANS + FRACTIONS
# Counts where the direction means nothing (a change is a change); for every other metric a
# rise is worse (more work per ray, more bytes, more errors).
UNSIGNED = ("rays", "shadow_rays", "hits", "occluded")
TIMING = ("traverse_s", "build_s")
LOOSE_DEFAULT = ("embree", "mitsuba")
LOOSE_COUNT_FRACTION = 1e-3
LOOSE_FRACTION = 1e-3


def cell_key(row) -> str:
    """``scene|triangles|label|WxH`` (``|<ray set>`` for a ray set's cell): the human-readable
    name of a baseline cell, the key of its file. Cells are *matched* by ``measure_key``, not by
    this: two labels of the same resolved parameters (``bvh-cpu`` and ``bvh-cpu[width=2]``) are
    one cell."""
    label = row.get("label") or row["renderer"]
    key = f"{row['scene']}|{row['triangles']}|{label}|{row['width']}x{row['height']}"
    ray_set = row.get("ray_set")
    if isinstance(ray_set, str) and ray_set not in ("", "primary"):
        key += f"|{ray_set}"
    return key


def _canonical_params(params) -> str:
    if isinstance(params, str):
        try:
            params = json.loads(params)
        except ValueError:
            return params
    return json.dumps(params or {}, sort_keys=True, default=str)


def measure_key(cell: dict, name: str = "") -> tuple:
    """What a cell measures: scene (name and triangle count), ray set, resolution, renderer and
    its *resolved* parameters (defaults filled) — never its label, never its ``cell_id`` (which
    hashes the parameters as written and the suite's repeats). ``name``: the cell's baseline key,
    whose ``|<ray set>`` tail gives the ray set of files written before cells stored it."""
    ray_set = cell.get("ray_set")
    if not ray_set:
        parts = name.split("|")
        ray_set = parts[4] if len(parts) > 4 else "primary"
    return (str(cell["scene"]), cell.get("triangles"), str(ray_set), cell.get("width"), cell.get("height"),
            str(cell["renderer"]), _canonical_params(cell.get("params")))


def _value(v) -> Any:
    """A JSON value of a store cell: None for null/NaN, int for integral counts."""
    if v is None or (isinstance(v, float) and math.isnan(v)) or v is pd.NA:
        return None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating, float)):
        return None if math.isnan(float(v)) else float(v)
    return v


def samples_of(row, metric: str) -> list[float]:
    """The raw samples behind ``metric`` (``traverse_s`` or ``build_s``) of a store row; a
    one-element list of the median for rows stored before samples were."""
    col = {"traverse_s": "traverse_samples_s", "build_s": "build_samples_s"}[metric]
    raw = row.get(col)
    if raw is not None and not (isinstance(raw, float) and math.isnan(raw)) and len(raw):
        vals = [float(x) for x in raw]
        if metric == "build_s" and len(vals) > 1:
            vals = vals[1:]  # the first build pays compilation (build_compile_s), as build_s does
        return vals
    med = _value(row.get(metric))
    return [med] if med is not None else []


def _round(x: float) -> float:
    return float(f"{x:.6g}")


def tolerance_for(renderer: str, rays: int | None, loose: tuple[str, ...]) -> dict[str, float]:
    tol = {m: 0.0 for m in DETERMINISTIC}
    if renderer in loose:
        n = int(rays or 0)
        tol.update(hits=math.ceil(LOOSE_COUNT_FRACTION * n), occluded=math.ceil(LOOSE_COUNT_FRACTION * n))
        tol.update({m: LOOSE_FRACTION for m in FRACTIONS})
    return tol


def from_frame(df: pd.DataFrame, runs: dict[str, dict] | None = None, source: str = "",
               loose: tuple[str, ...] = LOOSE_DEFAULT) -> dict:
    """The baseline dict of a store's rows (latest row per cell)."""
    missing = [k for k in KEY if k not in df.columns]
    if missing:
        raise UserError(f"{source or 'results'}: the store lacks columns {missing}; re-run the suite "
                        "with this raybench.")
    df = results.latest(df)
    df = df.assign(_key=[cell_key(r) for _, r in df.iterrows()]).drop_duplicates("_key", keep="last")
    cells = {}
    for _, row in df.iterrows():
        metrics = {m: _value(row.get(m)) for m in DETERMINISTIC}
        cells[cell_key(row)] = {
            "scene": row["scene"], "triangles": _value(row["triangles"]), "renderer": row["renderer"],
            "params": row["params"], "width": _value(row["width"]), "height": _value(row["height"]),
            "label": row.get("label") or row["renderer"], "status": row["status"],
            "role": row.get("role") if isinstance(row.get("role"), str) else None,
            "ray_set": row.get("ray_set") if isinstance(row.get("ray_set"), str) else "primary",
            "run_id": row.get("run_id"), "cell_id": row.get("cell_id"), "machine": row.get("machine"),
            "metrics": metrics,
            "tolerance": tolerance_for(row["renderer"], metrics["rays"], tuple(loose)),
            "timing": {m: [_round(x) for x in samples_of(row, m)] for m in TIMING},
            "steal_frac": _value(row.get("steal_frac")),
        }
    run_ids = sorted({c["run_id"] for c in cells.values() if c["run_id"]})
    runs = runs or {}
    info = runs.get(run_ids[-1], {}) if run_ids else {}
    mach = dict(info.get("machine") or {})
    machine_labels = sorted({str(c["machine"]) for c in cells.values() if c["machine"]})
    return {
        "format": FORMAT,
        "made_by": "raybench baseline",
        "source": source,
        "created_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "suite": info.get("suite"),
        "suite_hash": info.get("suite_hash"),
        "git_commit": mach.get("git_commit"),
        "runs": run_ids,
        "machine": {k: mach.get(k) for k in ("label", "cpu_model", "cores", "memory_bytes", "os", "python")}
        | {"label": mach.get("label") or (machine_labels[0] if machine_labels else None)},
        "packages": mach.get("packages") or {},
        "cells": cells,
    }


def from_store(root: str | Path, loose: tuple[str, ...] = LOOSE_DEFAULT) -> dict:
    return from_frame(results.load(root), results.load_runs(root), str(root), loose)


def write(data: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    return path


def load(path: str | Path) -> dict:
    """A baseline: a JSON file written by ``write``, or a store folder (made into one)."""
    path = Path(path)
    if path.is_dir() or path.name == results.CELLS:
        return from_store(path)
    if not path.exists():
        raise UserError(f"{path}: no baseline here. Write one with `raybench baseline RESULTS -o {path}`, "
                        "or give a results store folder.")
    regen = f"Regenerate it with `raybench baseline RESULTS -o {path}`."
    try:
        if not path.is_file():
            raise ValueError("not a regular file")
        data = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, ValueError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise UserError(f"{path}: not a baseline JSON file ({' '.join(str(exc).split())[:160]}). {regen}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or "cells" not in data:
        raise UserError(f"{path}: baseline format {data.get('format') if isinstance(data, dict) else '?'} "
                        f"is not {FORMAT}; regenerate it with `raybench baseline RESULTS -o {path}`.")
    _check_cells(path, data["cells"], regen)
    return data


def _check_cells(path: Path, cells: Any, regen: str) -> None:
    """UserError naming the first cell of a baseline file that is not what ``from_frame`` writes
    (the gate reads these keys; a hand-edited file fails here, not in the middle of a verdict)."""
    if not isinstance(cells, dict):
        raise UserError(f"{path}: 'cells' is {type(cells).__name__}, not an object of cells. {regen}")
    shapes = {"status": str, "metrics": dict, "timing": dict, "tolerance": dict}
    for key, cell in cells.items():
        if not isinstance(cell, dict):
            raise UserError(f"{path}: cell {key!r} is {type(cell).__name__}, not an object. {regen}")
        for field, kind in shapes.items():
            if field in cell and not isinstance(cell[field], kind):
                raise UserError(f"{path}: cell {key!r}: {field} is {type(cell[field]).__name__}, not "
                                f"{kind.__name__}. {regen}")
        if not isinstance(cell.get("status"), str):
            raise UserError(f"{path}: cell {key!r} has no status. {regen}")
        for name, samples in (cell.get("timing") or {}).items():
            if not isinstance(samples, list) or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) or x is None for x in samples):
                raise UserError(f"{path}: cell {key!r}: timing {name!r} is not a list of seconds. {regen}")
