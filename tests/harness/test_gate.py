"""harness/analyze/gate.py: regressions in speed, error or status fail the gate; noise within bounds does not."""
import pytest

from harness.analyze import gate
from harness.store import results
from harness.errors import UserError


def _row(renderer="kd-cpu", mrays=10.0, status="ok", hit_mismatch=0.0, nan_count=0, cell_id=None, **kw):
    row = dict(suite="s", scene="blob", triangles=1000, renderer=renderer, label=renderer,
               params="{}", width=64, height=64, status=status, mrays_per_s=mrays,
               hit_mismatch=hit_mismatch, occ_mismatch=0.0, nan_count=nan_count,
               cell_id=cell_id or renderer, run_id="r")
    row.update(kw)
    return row


def _store(tmp_path, name, rows):
    root = tmp_path / name
    results.append(root, rows)
    return root


def test_gate_passes_within_noise(tmp_path):
    base = _store(tmp_path, "base", [_row(mrays=10.0), _row("naive", mrays=1.0)])
    cur = _store(tmp_path, "cur", [_row(mrays=8.0), _row("naive", mrays=1.2)])
    passed, table = gate.gate(cur, base)
    assert passed
    assert set(table["verdict"]) == {"ok"}


@pytest.mark.parametrize("change, reason", [
    (dict(mrays=5.0), "throughput"),
    (dict(status="crashed", mrays=None), "status ok -> crashed"),
    (dict(hit_mismatch=0.01), "hit_mismatch"),
    (dict(nan_count=3), "nan_count"),
])
def test_gate_fails_on_regression(tmp_path, change, reason):
    base = _store(tmp_path, "base", [_row(mrays=10.0)])
    cur = _store(tmp_path, "cur", [_row(**change)])
    passed, table = gate.gate(cur, base)
    assert not passed
    assert reason in table.loc[0, "reasons"]


def test_gate_uses_latest_row_and_lists_new_cells(tmp_path):
    base = _store(tmp_path, "base", [_row(mrays=10.0)])
    cur = _store(tmp_path, "cur", [_row(mrays=1.0, run_id="old"), _row("embree", mrays=5.0)])
    results.append(cur, [_row(mrays=10.5, run_id="new")])
    passed, table = gate.gate(cur, base)
    assert passed
    assert dict(zip(table["label"], table["verdict"])) == {"kd-cpu": "ok", "embree": "new"}


def test_gate_without_common_cells_is_a_user_error(tmp_path):
    base = _store(tmp_path, "base", [_row(scene="cornell")])
    cur = _store(tmp_path, "cur", [_row(scene="blob")])
    with pytest.raises(UserError, match="share no cell"):
        gate.gate(cur, base)


def test_gate_cli_exit_codes(tmp_path, capsys):
    from harness.cli import main

    base = _store(tmp_path, "base", [_row(mrays=10.0)])
    good = _store(tmp_path, "good", [_row(mrays=9.0)])
    bad = _store(tmp_path, "bad", [_row(mrays=2.0)])
    assert main(["gate", str(good), "--baseline", str(base)]) == 0
    assert main(["gate", str(bad), "--baseline", str(base)]) == 1
    assert "FAILED" in capsys.readouterr().out
    assert main(["gate", str(tmp_path / "nowhere"), "--baseline", str(base)]) == 2
