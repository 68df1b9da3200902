"""The notebook API: the same runner and store the CLI uses, returning pandas DataFrames.

    >>> from harness.api import run_suite, load_results
    >>> df = run_suite("configs/quick.yaml")                 # or a dict with the YAML's keys
    >>> df.groupby("renderer").mrays_per_s.median()
    >>> everything = load_results("results/quick")          # every run of the store

``run_suite`` returns only the rows of the run it made (typed like the store); use
``load_results`` for the whole append-only history, and ``harness.store.results.latest`` for one row
per cell.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import pandas as pd

from harness.run import config, runner
from harness.store import results


def run_suite(path_or_dict: str | Path | dict[str, Any], output: str | Path | None = None,
              resume: bool = False, base_dir: str | Path | None = None,
              only: Callable[[runner.Cell], bool] | None = None) -> pd.DataFrame:
    """Validate and run a suite; returns this run's cells as a DataFrame.

    path_or_dict : a suite YAML path, a bundled suite's name (``"quick"``), or a dict of the same
        keys (scene paths then resolve from ``base_dir``, default the working directory)
    output : store folder (default: the suite's ``output``, else results/<suite>)
    resume : skip cells already in the store
    only : optional predicate on ``runner.Cell``; cells it rejects are not run
    """
    suite = config.load_suite(path_or_dict, base_dir=base_dir)
    rows = runner.run(suite, output=output, resume=resume, only=only)
    store = Path(output) if output is not None else suite.output_dir()
    if not rows:
        return results.load(store).iloc[0:0] if results.cells_path(store).exists() else pd.DataFrame(
            columns=list(results.COLUMNS))
    df = results.load(store)
    return df[df["run_id"] == rows[0]["run_id"]].reset_index(drop=True)


def load_results(path: str | Path) -> pd.DataFrame:
    """Every row of a store (its folder or its cells.parquet), migrated to the current schema."""
    return results.load(path)


def expand_suite(path_or_dict: str | Path | dict[str, Any], base_dir: str | Path | None = None) -> pd.DataFrame:
    """The cell matrix of a suite without running it (what ``raybench list`` prints)."""
    suite = config.load_suite(path_or_dict, base_dir=base_dir)
    return pd.DataFrame(runner.list_cells(runner.expand(suite)))
