"""``raybench show``: JSON and CSV as a pandas or jq user reads them, a table that fits."""
from __future__ import annotations

import csv
import io
import json
from datetime import datetime

import pandas as pd
import pytest

from harness.cli import show
from harness.run import config, runner


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    out = tmp_path_factory.mktemp("show") / "store"
    suite = config.load_suite({"suite": "t", "repeats": 2, "warmup": 0, "reference": "oracle",
                               "scenes": [{"name": "c", "generator": "cornell"}],
                               "rays": {"primary": {"width": 8, "height": 8}},
                               "renderers": [{"name": "oracle"}, {"name": "kd-cpu", "params": {"max_depth": 4}}]})
    runner.run(suite, out)
    return out


def test_json_has_objects_arrays_timestamps_and_nulls(store, capsys):
    from harness import cli

    assert cli.main(["show", str(store), "--format", "json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    kd = next(r for r in rows if r["renderer"] == "kd-cpu")
    assert isinstance(kd["params"], dict) and kd["params"]["max_depth"] == 4
    assert isinstance(kd["traverse_samples_s"], list) and all(isinstance(x, float) for x in kd["traverse_samples_s"])
    assert datetime.fromisoformat(kd["started_at"]).utcoffset().total_seconds() == 0
    assert kd["status"] == "ok" and kd["error"] is None
    assert kd["wrong"] is False


def test_csv_lists_and_objects_are_json(store, capsys):
    from harness import cli

    assert cli.main(["show", str(store), "--format", "csv"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    kd = next(r for r in rows if r["renderer"] == "kd-cpu")
    assert json.loads(kd["params"])["max_depth"] == 4
    assert len(json.loads(kd["traverse_samples_s"])) == int(kd["repeats"])
    assert kd["error"] == "" and pd.Timestamp(kd["started_at"]).tzinfo is not None


def test_table_keeps_the_columns_that_fit_and_names_the_rest(store):
    from harness.store import results

    df = results.latest(results.load(store))
    cols = [c for c in show.SHOW_COLUMNS if c in df.columns]
    kept, left = show.fitting(df, cols, 100)
    assert kept[0] == "scene" and left and kept + left == cols
    widths = [max([len(c) if len(c) < 24 else 24, show.MIN_WIDTH, *(len(show.fmt(v)) for v in df[c])]) + 3
              for c in kept]
    assert 1 + sum(widths) <= 100
    assert show.fitting(df, cols, 10_000) == (cols, [])


def test_plain_values():
    import numpy as np

    assert show.plain(float("nan")) is None and show.plain(pd.NA) is None
    assert show.plain(np.array([1.5, np.nan])) == [1.5, None]
    assert show.plain('{"a": [1]}', "params") == {"a": [1]} and show.plain("", "error") is None
    assert show.plain(np.int64(3)) == 3 and type(show.plain(np.bool_(True))) is bool
