"""The results store: append-only, atomic, typed, versioned with migrations."""
from pathlib import Path

import pyarrow.parquet as pq
import pandas as pd
import pytest

from harness.store import results
from harness.errors import UserError

OLD_STORE = Path(__file__).resolve().parents[1] / "data" / "old_store"


def row(cell_id="a", status="ok", **kw):
    base = {"suite": "s", "scene": "c", "renderer": "oracle", "label": "oracle", "params": "{}",
            "cell_id": cell_id, "run_id": "r1", "status": status, "triangles": 30, "trace_s": 0.5,
            "hits": 10, "error": ""}
    base.update(kw)
    return base


def test_append_then_load_round_trips_typed_columns(tmp_path):
    results.append(tmp_path, [row("a"), row("b", status="failed", trace_s=None, hits=None, error="boom")])
    df = results.load(tmp_path)
    assert list(df.columns[:len(results.COLUMNS)]) == list(results.COLUMNS)
    assert list(df.cell_id) == ["a", "b"] and list(df.status) == ["ok", "failed"]
    assert str(df.hits.dtype) == "Int64" and df.hits.isna().tolist() == [False, True]
    assert df.trace_s.dtype == "float64" and df.mrays_per_s.isna().all()
    assert results.schema_version(tmp_path / results.CELLS) == results.SCHEMA_VERSION


def test_append_is_append_only(tmp_path):
    results.append(tmp_path, [row("a")])
    results.append(tmp_path, [row("a", run_id="r2", trace_s=0.25), row("b")])
    df = results.load(tmp_path)
    assert list(zip(df.cell_id, df.run_id)) == [("a", "r1"), ("a", "r2"), ("b", "r1")]
    assert list(results.latest(df).trace_s) == [0.25, 0.5]
    assert results.finished_cell_ids(tmp_path) == {"a", "b"}


def test_undocumented_columns_are_refused(tmp_path):
    # A misspelt column would silently become a new column of the store.
    with pytest.raises(ValueError, match="row column 'trace_sec' is not in the store's schema"):
        results.append(tmp_path, [row("a", trace_sec=1.5)])
    assert not (tmp_path / results.CELLS).exists()


def test_list_columns_round_trip(tmp_path):
    results.append(tmp_path, [row("a", trace_samples_s=[0.5, 0.25, 0.75], build_samples_s=[2.0, 1.0])])
    results.append(tmp_path, [row("b")])
    df = results.load(tmp_path)
    assert df.trace_samples_s.tolist() == [[0.5, 0.25, 0.75], None]
    assert df.build_samples_s.tolist()[0] == [2.0, 1.0]


def test_schema_1_store_reads_as_measured_one_cell_at_a_time(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({"suite": ["s"], "scene": ["c"], "renderer": ["oracle"], "status": ["ok"],
                      "cell_id": ["x"], "trace_s": [0.5]})
    table = table.replace_schema_metadata({results.META_KEY: b"1"})
    pq.write_table(table, tmp_path / results.CELLS)
    df = results.load(tmp_path)
    assert df.measure.tolist() == ["cells"] and df.build_repeats.tolist() == [1]
    assert df.traverse_s.isna().all() and df.trace_s.tolist() == [0.5]


def test_bad_status_is_a_bug(tmp_path):
    with pytest.raises(ValueError, match="status 'done'"):
        results.append(tmp_path, [row(status="done")])


def test_partial_temp_file_is_ignored_and_cleaned(tmp_path):
    results.append(tmp_path, [row("a")])
    stale = tmp_path / f".{results.CELLS}.killed.tmp"
    stale.write_bytes(b"PAR1 half a parquet file")
    assert list(results.load(tmp_path).cell_id) == ["a"]
    results.append(tmp_path, [row("b")])
    assert not stale.exists()
    assert list(results.load(tmp_path).cell_id) == ["a", "b"]


def test_write_interrupted_midway_leaves_store_untouched(tmp_path, monkeypatch):
    results.append(tmp_path, [row("a")])
    before = (tmp_path / results.CELLS).read_bytes()

    def dies(table, where, **kw):
        Path(where).write_bytes(b"PAR1 partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(pq, "write_table", dies)
    with pytest.raises(KeyboardInterrupt):
        results.append(tmp_path, [row("b")])
    assert (tmp_path / results.CELLS).read_bytes() == before
    assert list(tmp_path.glob(".*.tmp")) == []


def test_old_store_loads_through_migration():
    assert results.schema_version(OLD_STORE / results.CELLS) == 0
    df = results.load(OLD_STORE)
    assert len(df) == 3
    assert df.mrays_per_s.tolist()[:2] == [2.0, 8.0]  # rays_per_s / 1e6
    assert df.trace_s.tolist()[:2] == [0.5, 0.125] and df.accel_bytes.tolist()[:2] == [0, 4096]
    assert df.cell_id.notna().all() and df.cell_id.is_unique
    assert set(df.role) == {"cell"} and "rays_per_s" not in df and "time_s" not in df
    assert set(df.ray_set) == {"primary"}  # before ray sets every cell traced the camera's rays


def test_schema_2_store_gets_ray_set_primary(tmp_path):
    results.append(tmp_path, [{"suite": "s", "scene": "a", "renderer": "oracle", "status": "ok", "cell_id": "x"}])
    table = pq.read_table(tmp_path / results.CELLS)
    old = table.drop(["ray_set"]).replace_schema_metadata({results.META_KEY: b"2"})
    pq.write_table(old, tmp_path / results.CELLS)
    assert results.schema_version(tmp_path / results.CELLS) == 2
    assert results.load(tmp_path)["ray_set"].tolist() == ["primary"]


def test_schema_3_store_says_its_traversals_were_timed_on_the_host(tmp_path):
    results.append(tmp_path, [{"suite": "s", "scene": "a", "renderer": "oracle", "status": "ok", "cell_id": "x",
                               "traverse_s": 0.25},
                              {"suite": "s", "scene": "a", "renderer": "naive", "status": "failed", "cell_id": "y"}])
    table = pq.read_table(tmp_path / results.CELLS)
    old = table.drop(["traverse_clock", "traverse_wall_s"]).replace_schema_metadata({results.META_KEY: b"3"})
    pq.write_table(old, tmp_path / results.CELLS)
    df = results.load(tmp_path)
    assert df["traverse_clock"].tolist() == ["host", None]
    assert df["traverse_wall_s"].tolist()[0] == 0.25 and pd.isna(df["traverse_wall_s"].tolist()[1])


def test_appending_to_an_old_store_upgrades_it(tmp_path):
    (tmp_path / results.CELLS).write_bytes((OLD_STORE / results.CELLS).read_bytes())
    results.append(tmp_path, [row("new")])
    assert results.schema_version(tmp_path / results.CELLS) == results.SCHEMA_VERSION
    df = results.load(tmp_path)
    assert len(df) == 4 and df.mrays_per_s.tolist()[:2] == [2.0, 8.0]


def test_newer_store_is_refused(tmp_path, monkeypatch):
    results.append(tmp_path, [row("a")])
    monkeypatch.setattr(results, "SCHEMA_VERSION", 0)
    with pytest.raises(UserError, match="newer than this raybench"):
        results.load(tmp_path)


def test_missing_store_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="no results store here"):
        results.load(tmp_path / "nothing")


def test_runs_json_round_trip(tmp_path):
    results.write_run(tmp_path, "r1", {"status": "running"})
    results.write_run(tmp_path, "r1", {"status": "finished"})
    assert results.load_runs(tmp_path) == {"r1": {"status": "finished"}}


def test_concurrent_appends_keep_every_row(tmp_path):
    import threading

    def writer(k):
        for i in range(5):
            results.append(tmp_path, [row(f"{k}-{i}")])

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(results.load(tmp_path).cell_id) == sorted(f"{k}-{i}" for k in range(3) for i in range(5))
