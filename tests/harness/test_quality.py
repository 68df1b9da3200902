"""Wrong is not fast, noise is named, and ``raybench run``'s exit code tells CI the truth."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from harness import registry
from harness.analyze import quality
from harness.run import config
from harness.store import results

ROOT = Path(__file__).resolve().parents[2]


def test_wrong_reason_names_nan_and_mismatch_over_tolerance():
    ok = {"status": "ok", "role": "cell", "nan_count": 0, "hit_mismatch": 1e-5, "occ_mismatch": 0.0}
    assert quality.wrong_reason(ok, 1e-3) is None
    assert "NaN" in quality.wrong_reason({**ok, "nan_count": 3}, 1e-3)
    assert "hit_mismatch" in quality.wrong_reason({**ok, "hit_mismatch": 0.938}, 1e-3)
    assert "occ_mismatch" in quality.wrong_reason({**ok, "occ_mismatch": 0.01}, 1e-3)
    # a suite that measures error, a reference, a cell that did not run: never wrong
    assert quality.wrong_reason({**ok, "nan_count": 3}, None) is None
    assert quality.wrong_reason({**ok, "nan_count": 3, "role": "reference"}, 1e-3) is None
    assert quality.mark_wrong({**ok, "status": "failed", "nan_count": 3}, 1e-3)["wrong"] is None


def test_noise_bounds():
    assert quality.noise_reasons([1.0, 1.01, 0.99, 1.02, 1.0]) == []
    # the 44x swing of one stalled round among fast ones: spread and two modes
    got = quality.noise_reasons([0.00071, 0.00069, 0.0357])
    assert any("spread" in r for r in got) and any("two modes" in r for r in got)
    assert quality.has_gap([1.0, 1.1, 2.5, 2.6]) and not quality.has_gap([1.0, 1.9])
    assert quality.noise_reasons([1.0, 1.0], steal=0.2)[0].startswith("CPU steal")
    assert "other processes" in quality.noise_reasons([1.0, 1.0], others=0.5)[0]
    assert "load" in quality.noise_reasons([1.0, 1.0], load_per_core=3.0)[0]


def test_others_meter_subtracts_its_own_cpu_time(tmp_path, monkeypatch):
    from harness.run import machine

    busy = iter([1000, 1000 + 150])  # the machine was busy 150 ticks (1.5 s) over the interval
    monkeypatch.setattr(machine, "busy_ticks", lambda path="/proc/stat": next(busy))
    meter = machine.OthersMeter(cores=2)
    meter._tick = 100
    times = iter([(0.0, 0.0), (0.5, 0.0)])  # of which this process used 0.5 s

    class _T:
        def __init__(self, u, s):
            self.user, self.system = u, s

    monkeypatch.setattr(machine.os, "times", lambda: _T(*next(times)))
    clock = iter([10.0, 11.0])  # one second of wall time
    import time

    monkeypatch.setattr(time, "perf_counter", lambda: next(clock))
    with meter:
        pass
    assert meter.others_s == pytest.approx(1.0)
    assert meter.fraction == pytest.approx(0.5)  # 1 s of 2 cores x 1 s


def test_tolerance_key():
    base = {"suite": "t", "scenes": [{"name": "c", "generator": "cornell"}], "renderers": [{"name": "oracle"}]}
    assert config.load_suite(base).tolerance == quality.DEFAULT_TOLERANCE
    assert config.load_suite({**base, "tolerance": "none"}).tolerance is None
    assert config.load_suite({**base, "tolerance": 0.01}).tolerance == 0.01
    from harness.errors import UserError

    with pytest.raises(UserError, match="tolerance"):
        config.load_suite({**base, "tolerance": True})
    with pytest.raises(UserError, match="max_repeats"):
        config.load_suite({**base, "repeats": 5, "max_repeats": 3})
    for name in ("hardcases", "fronts", "lod"):
        assert config.load_suite(ROOT / "configs" / f"{name}.yaml").tolerance is None, name


@pytest.fixture
def nan_plugin():
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RAYBENCH_EXTRA_RENDERERS", "")
        mp.setenv("PYTHONPATH", str(ROOT))
        registry.register_extra("nan-on-grazing", "harness.testing.broken:NaNOnGrazing")
        yield
    registry.entry_point_table.cache_clear()
    registry.probe.cache_clear()


def test_nan_renderer_is_wrong_never_fastest_and_run_exits_1(tmp_path, nan_plugin, capsys):
    from harness import cli
    from harness.publish import fronts, report

    suite = {"suite": "w", "repeats": 2, "reference": "oracle",
             "scenes": [{"name": "c", "generator": "cornell"}], "rays": {"primary": {"width": 24, "height": 24}},
             "renderers": [{"name": "oracle"}, {"name": "nan-on-grazing"}, {"name": "naive"}]}
    path = tmp_path / "s.yaml"
    path.write_text(json.dumps(suite))
    store = tmp_path / "st"
    assert cli.main(["run", str(path), "-q", "-o", str(store)]) == 1
    out = capsys.readouterr().out
    assert "WRONG" in out and "wrong: c / nan-on-grazing" in out
    df = results.load(store)
    row = df[df["renderer"] == "nan-on-grazing"].iloc[0]
    assert row["status"] == "ok" and bool(row["wrong"]) and "NaN" in row["wrong_reason"]
    assert not bool(df[df["renderer"] == "naive"].iloc[0]["wrong"])
    frame, runs = report.load_store(store)
    answers = fronts.answer_rows(report.prepare([frame], runs)[0])
    assert answers and all("nan-on-grazing" not in (a.get("fastest") or "") for a in answers)
    assert all("nan-on-grazing" not in a.get("pareto", "") for a in answers)
    # the same suite with tolerance none measures error: exit 0
    path.write_text(json.dumps({**suite, "tolerance": "none"}))
    assert cli.main(["run", str(path), "-q", "-o", str(tmp_path / "st2")]) == 0


def test_every_cell_failing_exits_1_without_strict():
    from harness.cli.run import run_exit_code

    assert run_exit_code({"failed": 3}, 0, strict=False) == 1
    assert run_exit_code({"ok": 2, "skipped": 1, "unavailable": 1}, 0, strict=False) == 0
    assert run_exit_code({"ok": 2, "unavailable": 1}, 0, strict=True) == 1
    assert run_exit_code({"ok": 2}, 1, strict=False) == 1
