"""Rebuild a result store from a cell table exported with ``raybench show STORE --format csv --all``.

Why a script, not a suite: it is a tool, not a measurement: it rebuilds a store from the cell CSV
a GPU run sends back.

    python benchmarks/store_from_csv.py CELLS.csv STORE --run-json FACTS.json

Device runs whose stores did not come back whole (only their cell CSV) are published this way,
so ``raybench report`` can regenerate their reports. The rows go through
``harness.store.results.append`` (the runner's own writer: schema, migration, column checks);
empty CSV fields become nulls. ``--run-json`` gives the run's machine facts (``runs/<id>.json``:
label, cpu_model, cores, gpus, opencl_devices, git_commit, ...), taken from the run's own log,
because the CSV has no run description; the file records where its facts came from.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from harness.store import results  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("csv")
    ap.add_argument("store")
    ap.add_argument("--run-json", required=True, help="the run's machine facts (JSON object)")
    args = ap.parse_args(argv)
    df = pd.read_csv(args.csv)
    if df["run_id"].nunique() != 1:
        print(f"store_from_csv: {args.csv} holds {df['run_id'].nunique()} runs; split it per run first",
              file=sys.stderr)
        return 2
    store = Path(args.store)
    if results.cells_path(store).exists():
        print(f"store_from_csv: {store} already holds a store; pass a new folder", file=sys.stderr)
        return 2
    rows = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}
            for r in df.to_dict("records")]
    results.append(store, rows)
    rid = str(df["run_id"].iloc[0])
    facts = json.loads(Path(args.run_json).read_text())
    results.write_run(store, rid, {"run_id": rid, "suite": str(df["suite"].iloc[0]),
                                   "started_at": str(df["started_at"].min()), **facts,
                                   "imported_from": f"{args.csv} (raybench show --format csv --all)"})
    print(f"{store}: {len(rows)} rows of run {rid}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
