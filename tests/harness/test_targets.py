"""``raybench targets``: verdicts over runs on synthetic stores whose answer is known, and the
suite key's checks (one cell per side, before any cell runs)."""
from __future__ import annotations

import json

import pytest

from harness.analyze import targets
from harness.cli import main as cli_main
from harness.errors import UserError
from harness.run import config, runner
from harness.store import results
from tests.harness.test_report import _row

TARGETS = [
    {"name": "fast", "what": "bvh over kd, camera rays", "metric": "traverse_mrays_per_s",
     "numerator": {"renderer": "bvh-cpu"}, "denominator": {"renderer": "kd-cpu", "params": {"split": "sah"}},
     "at_least": 1.0},
    {"name": "slow", "metric": "traverse_mrays_per_s", "numerator": {"renderer": "kd-cpu", "params": {"split": "sah"}},
     "denominator": {"renderer": "embree"}, "at_least": 0.8},
    {"name": "close", "metric": "traverse_mrays_per_s", "numerator": {"renderer": "embree"},
     "denominator": {"renderer": "bvh-cpu"}, "at_most": 1.0},
    {"name": "build", "numerator": {"renderer": "kd-cpu", "params": {"split": "sah"}, "metric": "build_s"},
     "denominator": {"renderer": "bvh-cpu", "metric": "build_s"}, "at_least": 3.0},
]


def _store(root, runs: int, bvh=2.0, kd=1.0, embree=(0.9, 1.1)):
    """``runs`` runs of three renderers; embree's speed alternates between two values either
    side of bvh-cpu's, so embree / bvh straddles 1."""
    rows = []
    for i in range(runs):
        rid = f"run{i}"
        wobble = 1 + 0.01 * i
        for renderer, params, speed, build in (("bvh-cpu", {"width": 2}, bvh * wobble, 0.1),
                                               ("kd-cpu", {"split": "sah"}, kd, 0.5),
                                               ("embree", {}, embree[i % 2] * 2.0, None)):
            rows.append(_row(rid, "Test CPU x2", "dragon", 1000, renderer, params, traverse_mrays_per_s=speed,
                             build_s=build, machine_id="m1"))
    results.append(root, rows)
    results.write_run(root, "run0", {"run_id": "run0", "started_at": "2026-12-25T00:00:00+00:00",
                                     "suite_config": {"suite": "synthetic", "targets": TARGETS}})
    return root


def test_known_answers_over_five_runs(tmp_path, capsys):
    store = _store(tmp_path / "s", runs=5)
    verdicts = {v.name: v for v in targets.from_store(store)}
    # bvh / kd: 2.0-2.08 every run -> met; kd / embree: 0.5 or 0.45 -> missed (below 0.8)
    assert verdicts["fast"].verdict == "met" and verdicts["fast"].ratio.lo >= 2.0
    assert verdicts["slow"].verdict == "missed" and verdicts["slow"].ratio.hi < 0.8
    # embree / bvh: 1.8 and 2.2 against 2.0-2.08 -> 0.87-1.08, straddling 1
    assert verdicts["close"].verdict == "undecided"
    assert verdicts["build"].verdict == "met" and verdicts["build"].ratio.median == pytest.approx(5.0)
    assert cli_main(["targets", str(store)]) == 1
    out = capsys.readouterr()
    assert "1 missed" in out.err and "1 undecided" in out.err
    assert cli_main(["targets", str(store), "--format", "json"]) == 1
    rows = json.loads(capsys.readouterr().out)
    assert [r["verdict"] for r in rows] == ["met", "missed", "undecided", "met"]
    assert len(rows[0]["ratios"]) == 5


def test_too_few_runs_are_undecided_and_say_how_many_decide(tmp_path):
    verdicts = targets.from_store(_store(tmp_path / "s", runs=3))
    assert {v.verdict for v in verdicts} == {"undecided"}
    assert "--runs 5" in verdicts[0].note


def test_all_met_exits_0_and_wrong_rows_do_not_count(tmp_path, capsys):
    store = _store(tmp_path / "s", runs=5)
    only_met = [TARGETS[0], TARGETS[3]]
    suite = tmp_path / "suite.yaml"
    suite.write_text(json.dumps({"suite": "synthetic", "scenes": [{"name": "dragon", "generator": "tetra",
                                                                   "triangles": 16}],
                                 "renderers": [{"name": "oracle"}], "targets": only_met}))
    assert cli_main(["targets", str(store), "--suite", str(suite)]) == 0
    df = results.load(store)
    df["wrong"] = df["renderer"] == "bvh-cpu"
    verdicts = targets.evaluate(df, targets.parse(only_met))
    assert {v.verdict for v in verdicts} == {"undecided"} and "left out" in verdicts[0].note


def test_unusable_input_exits_2(tmp_path, capsys):
    assert cli_main(["targets", str(tmp_path / "nowhere")]) == 2
    store = tmp_path / "s"
    results.append(store, [_row("r", "m", "dragon", 10, "kd-cpu", {}, traverse_mrays_per_s=1.0)])
    assert cli_main(["targets", str(store)]) == 2
    assert "declares no targets" in capsys.readouterr().err


def test_a_side_must_select_one_cell_of_the_suite_before_anything_runs(tmp_path):
    base = {"suite": "t", "scenes": [{"name": "c", "generator": "cornell"}],
            "rays": {"primary": {"width": 8, "height": 8}},
            "renderers": [{"name": "oracle"}, {"name": "kd-cpu", "params": {"split": ["median", "sah"]}}]}
    two = dict(base, targets=[{"name": "t", "metric": "traverse_s", "numerator": {"renderer": "kd-cpu"},
                               "denominator": {"renderer": "oracle"}, "at_most": 1}])
    with pytest.raises(UserError, match=r"t\.numerator \(renderer=kd-cpu\) selects 2 cells of the suite"):
        runner.run(config.load_suite(two), tmp_path / "x")
    none = dict(base, targets=[{"name": "t", "metric": "traverse_s", "numerator": {"renderer": "embree"},
                                "denominator": {"renderer": "oracle"}, "at_most": 1}])
    with pytest.raises(UserError, match=r"selects no cell"):
        runner.run(config.load_suite(none), tmp_path / "y")
    assert not (tmp_path / "x" / "cells.parquet").exists()


@pytest.mark.parametrize("bad, message", [
    ({"metric": "nope"}, "is not a column of the store"),
    ({"metric": "renderer"}, "is not a numeric column"),
    ({"at_most": 2}, "exactly one of at_least and at_most"),
    ({"metric": None}, "numerator has no metric"),
    ({"numerator": {"scene": "elsewhere"}}, r"targets\[0\]\.numerator\.scene: no scene named 'elsewhere'"),
    ({"numerator": {"renderr": "x"}}, "renderr"),
])
def test_target_key_mistakes_are_one_line_errors(bad, message):
    t = {"name": "t", "metric": "traverse_s", "numerator": {}, "denominator": {}, "at_least": 1, **bad}
    with pytest.raises(UserError, match=message):
        config.load_suite({"suite": "s", "scenes": [{"name": "x", "generator": "tetra", "triangles": 16}],
                           "renderers": [{"name": "oracle"}], "targets": [t]})


def test_run_runs_n_times_into_one_store_then_targets_judges_them(tmp_path, capsys):
    suite = tmp_path / "suite.yaml"
    suite.write_text(json.dumps({
        "suite": "t", "repeats": 2, "warmup": 0, "scenes": [{"name": "c", "generator": "cornell"}],
        "rays": {"primary": {"width": 8, "height": 8}},
        "renderers": [{"name": "oracle"}, {"name": "kd-cpu", "params": {"max_depth": 4}}],
        "targets": [{"name": "kd_vs_oracle", "metric": "traverse_s", "numerator": {"renderer": "kd-cpu"},
                     "denominator": {"renderer": "oracle"}, "at_most": 1000.0}]}))
    store = tmp_path / "store"
    assert cli_main(["run", str(suite), "-q", "--runs", "2", "-o", str(store)]) == 0
    out = capsys.readouterr().out
    assert "run 2 of 2" in out and "[2/2]" in out and "[3/2]" not in out  # each run counts its own cells
    df = results.load(store)
    assert df["run_id"].nunique() == 2 and len(df) == 4
    assert len(results.load_runs(store)) == 2
    assert cli_main(["targets", str(store), "--format", "markdown"]) == 1  # two runs cannot decide
    out = capsys.readouterr().out
    assert "| kd_vs_oracle |" in out and "undecided" in out and "--runs 5" in out
    assert cli_main(["run", str(suite), "--runs", "2", "--resume", "-o", str(store)]) == 2


def test_the_report_shows_the_same_targets_table(tmp_path):
    store = _store(tmp_path / "s", runs=5)
    assert cli_main(["report", str(store), "-o", str(tmp_path / "out")]) == 0
    md = (tmp_path / "out" / "README.md").read_text(encoding="utf-8")
    part = md.split("### Targets: met, missed or undecided over runs", 1)[1].split("\n## ", 1)[0]
    verdicts = {ln.split("|")[1].strip(): ln.split("|")[8].strip() for ln in part.splitlines()
                if ln.startswith("| ") and not ln.startswith("| target")}
    assert verdicts == {"fast": "met", "slow": "missed", "close": "undecided", "build": "met"}


def test_run_and_targets_options_out_of_range_are_one_line_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli_main(["run", "quick", "--runs", "0"])
    assert exit_info.value.code == 2 and "--runs: expected a whole number ≥ 1, got 0" in capsys.readouterr().err
    store = _store(tmp_path / "s", runs=1)
    assert cli_main(["targets", str(store), "--confidence", "1.5"]) == 2
    assert "--confidence: expected a fraction in [0.5, 1), got 1.5" in capsys.readouterr().err


def test_a_sweep_no_renderer_sweeps_is_a_one_line_error():
    with pytest.raises(UserError, match=r"sweep: no renderer sweeps 'max_depth' \(give a list of values"):
        config.load_suite({"suite": "s", "scenes": [{"name": "x", "generator": "tetra", "triangles": 16}],
                           "renderers": [{"name": "kd-cpu", "params": {"max_depth": 4}}], "sweep": "max_depth"})
    ok = config.load_suite({"suite": "s", "scenes": [{"name": "x", "generator": "tetra", "triangles": 16}],
                            "renderers": [{"name": "kd-cpu", "params": {"max_depth": [2, 4]}}], "sweep": "max_depth"})
    assert ok.sweep == "max_depth"
