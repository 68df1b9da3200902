"""``raybench show RESULTS``: a store's rows as a table, CSV or JSON.

The store keeps some values in forms that suit parquet, not a reader: ``params`` and
``build_extra`` as JSON text, per-repeat samples as arrays, ``started_at`` as ISO text, an empty
``error`` as ``""``. ``--format json`` and ``csv`` give what a pandas or jq user expects: objects
and arrays as JSON (never a string of JSON inside JSON, never a Python repr in CSV), the start as
a timestamp (ISO 8601, UTC), and null wherever there is no value. The table shows the columns
that fit the terminal, in ``SHOW_COLUMNS`` order, and names the ones it left out.
"""
from __future__ import annotations

import csv
import json
import math
import sys

SHOW_COLUMNS = ["scene", "triangles", "label", "status", "build_s", "build_compile_s", "trace_s", "traverse_s",
                "transfer_s", "mrays_per_s", "traverse_mrays_per_s", "compile_s",
                "nodes_per_ray", "tris_per_ray", "hit_mismatch", "occ_mismatch", "psnr", "error"]
STATUS_STYLE = {"ok": "green", "failed": "red", "crashed": "red", "timeout": "magenta", "skipped": "dim",
                "unavailable": "yellow", "lost": "red"}
# Columns the store holds as JSON text: exported as the objects they encode.
JSON_TEXT_COLUMNS = ("params", "build_extra")
# Text columns where "" means "none": exported as null.
EMPTY_IS_NULL = ("error", "wrong_reason", "noise_reason")
# A table column never gets narrower than this (header fragments of 2-3 letters help nobody).
MIN_WIDTH = 8


def fmt(v) -> str:
    """A cell value for a console table: 3 significant digits, '' for none."""
    if v is None:
        return ""
    if isinstance(v, float):
        if math.isnan(v):
            return ""
        if math.isinf(v):
            return "∞" if v > 0 else "-∞"
        if v == 0:
            return "0"
        return f"{v:.3g}" if abs(v) < 1e4 else f"{v:,.0f}"
    import pandas as pd

    if v is pd.NA:
        return ""
    return str(v)


def plain(v, column: str = ""):
    """A store value as plain JSON data: None for NaN/NA/missing, Python numbers, lists for
    arrays, objects for JSON text columns, ISO 8601 for timestamps."""
    import numpy as np
    import pandas as pd

    if column in JSON_TEXT_COLUMNS and isinstance(v, str):
        try:
            return json.loads(v) if v else None
        except ValueError:
            return v
    if column in EMPTY_IS_NULL and v == "":
        return None
    if isinstance(v, np.ndarray):
        return [plain(x) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, dict):
        return {k: plain(x) for k, x in v.items()}
    if v is None or v is pd.NA or v is pd.NaT:
        return None
    if isinstance(v, pd.Timestamp):
        return v.isoformat()
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return None if math.isnan(f) or math.isinf(f) else f
    return v


def records(df) -> list[dict]:
    """The rows of ``df`` as plain JSON data (``plain``), ``started_at`` parsed as a timestamp."""
    import pandas as pd

    df = df.copy()
    if "started_at" in df.columns:
        df["started_at"] = pd.to_datetime(df["started_at"], utc=True, errors="coerce", format="ISO8601")
    return [{c: plain(v, c) for c, v in rec.items()} for rec in df.to_dict("records")]


def write_json(df, out) -> None:
    json.dump(records(df), out, indent=1, ensure_ascii=False, allow_nan=False)
    out.write("\n")


def write_csv(df, out) -> None:
    """One header line, then one line per row; lists and objects as JSON, null as empty."""
    w = csv.writer(out, lineterminator="\n")
    w.writerow(list(df.columns))
    for rec in records(df):
        w.writerow(["" if v is None else json.dumps(v) if isinstance(v, (list, dict))
                    else str(v).lower() if isinstance(v, bool) else v for v in rec.values()])


def fitting(df, cols: list[str], width: int) -> tuple[list[str], list[str]]:
    """The leading columns of ``cols`` whose table fits ``width`` characters, and the rest.
    A column's width is its widest value or header (at least ``MIN_WIDTH``), plus 3 for its
    border and padding; the first column always stays."""
    kept, left, used = [], [], 1
    for c in cols:
        values = [len(fmt(v)) for v in df[c]] if len(df) else []
        need = max([min(len(c), 24), MIN_WIDTH, *values[:2000]]) + 3
        if c == "error":
            need = min(need, 40)
        if kept and (left or used + need > width):
            left.append(c)
            continue
        kept.append(c)
        used += need
    return kept, left


def cmd_show(args) -> int:
    from harness.errors import UserError
    from harness.store import results

    df = results.load(args.results)
    if not args.all:
        df = results.latest(df)
    if args.columns:
        cols = [c.strip() for c in args.columns.split(",") if c.strip()]
    else:
        cols = list(df.columns) if args.format != "table" else [c for c in SHOW_COLUMNS if c in df.columns]
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise UserError(f"--columns: unknown column {missing[0]!r} (known: {', '.join(df.columns)}).")
    df = df[cols]
    if args.format == "csv":
        write_csv(df, sys.stdout)
        return 0
    if args.format == "json":
        write_json(df, sys.stdout)
        return 0
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console(width=220 if not sys.stdout.isatty() else None)
    left: list[str] = []
    if not args.columns:
        cols, left = fitting(df, cols, console.width)
    table = Table(title=escape(f"{results.cells_path(args.results)}: {len(df)} cells"))
    for c in cols:
        table.add_column(c, overflow="fold", min_width=min(len(c), MIN_WIDTH),
                         max_width=40 if c == "error" else None)
    for rec in df[cols].to_dict("records"):
        cells = [escape(fmt(rec[c])) for c in cols]
        if "status" in cols:
            i = cols.index("status")
            cells[i] = f"[{STATUS_STYLE.get(cells[i], '')}]{cells[i]}[/]"
        table.add_row(*cells)
    console.print(table)
    if left:
        print(f"show: {len(left)} columns left out to fit {console.width} characters: {', '.join(left)} "
              f"(--columns a,b,... to choose, --format csv|json for every column)", file=sys.stderr)
    return 0
