"""``raybench suites``: the bundled suites, their size, and how long they last took here.

    raybench suites [--format table|json]

A bundled suite is a YAML file of the package ``harness.suites`` (the checkout's configs/), run
by name: ``raybench run paper``. The cell count is the expanded matrix (``raybench list``).
The time column is measured, never estimated: the wall time of the latest complete run of the
same suite (same suite hash, nothing resumed or filtered out, finished) in the store the suite
writes to from this folder (``results/<suite>`` unless the suite says otherwise), made on a
machine with this machine's label (CPU model and core count). A guess from cell counts was
rejected: cells differ by orders of magnitude (a 1k-triangle cell against an 871k one).
"""
from __future__ import annotations

import json
import sys
from datetime import datetime


def last_full_run(store, suite_hash: str, cells: int, machine_label: str) -> dict | None:
    """The latest finished, complete run of the suite with ``suite_hash`` in ``store`` made on a
    machine labelled ``machine_label``: ``{"seconds", "date", "run_id"}``, or None."""
    from harness.store import results

    best = None
    for run_id, info in results.load_runs(store).items():
        if (info.get("status") != "finished" or info.get("suite_hash") != suite_hash
                or info.get("cells_resumed") or info.get("cells_planned") != cells
                or (info.get("machine") or {}).get("label") != machine_label):
            continue
        try:
            t0 = datetime.fromisoformat(info["started_at"])
            t1 = datetime.fromisoformat(info["finished_at"])
        except (KeyError, TypeError, ValueError):
            continue
        if best is None or t1 > best[0]:
            best = (t1, {"seconds": (t1 - t0).total_seconds(), "date": t1.date().isoformat(), "run_id": run_id})
    return None if best is None else best[1]


def suite_rows() -> list[dict]:
    """One dict per bundled suite: name, suite key, file, cells, scenes, configurations, last run."""
    from harness.run import config, machine, runner

    here = machine.label()
    rows = []
    for name, path in config.bundled_suites().items():
        suite = config.load_suite(path)
        plan = runner.expand(suite)
        configs = len({(c.renderer, c.label) for c in plan.cells})
        rows.append({"name": name, "suite": suite.suite, "file": str(path), "cells": len(plan.cells),
                     "scenes": len(plan.scenes), "configurations": configs,
                     "store": str(suite.output_dir()),
                     "last_run": last_full_run(suite.output_dir(), runner.suite_hash(suite), len(plan.cells), here)})
    return rows


def cmd_suites(args) -> int:
    rows = suite_rows()
    if args.format == "json":
        print(json.dumps(rows, indent=1))
        return 0
    from rich.console import Console
    from rich.table import Table

    from harness.run import machine

    table = Table(title=f"bundled suites (raybench run NAME); last run: on {machine.label()}, from this folder")
    for col in ("name", "suite", "cells", "scenes", "configurations", "last full run here"):
        table.add_column(col, justify="right" if col in ("cells", "scenes", "configurations") else "left")
    for r in rows:
        last = r["last_run"]
        when = f"{last['seconds']:.0f} s ({last['date']}, {r['store']})" if last else "—"
        table.add_row(r["name"], r["suite"], str(r["cells"]), str(r["scenes"]), str(r["configurations"]), when)
    Console(width=200 if not sys.stdout.isatty() else None).print(table)
    if rows:
        print(f"files: {rows[0]['file'].rsplit('/', 1)[0]}/")
    return 0


def register(subparsers) -> None:
    s = subparsers.add_parser("suites", help="list the bundled suites: cells, and the last complete run here")
    s.add_argument("--format", choices=["table", "json"], default="table")
    s.set_defaults(func=cmd_suites)
