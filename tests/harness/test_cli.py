"""The commands of an installed raybench: --version, renderers --format json, suites, warmup,
and ``run`` without a suite (``raybench run``, ``list`` and ``show`` are in test_runner.py)."""
from __future__ import annotations

import json
from importlib import metadata

import pytest

from harness import cli, registry
from harness.cli import suites
from harness.run import config, runner


def test_version_is_the_distributions(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"raybench {metadata.version('raybench')}"


def test_run_without_a_suite_runs_quick():
    cli._load_extra_commands()
    args = cli.build_parser().parse_args(["run"])
    assert args.config == "quick" and args.meshes is None
    assert config.resolve_suite(args.config) == config.bundled_suites()["quick"]


def test_renderers_json_lists_every_registered_renderer(capsys, monkeypatch):
    monkeypatch.setattr(registry, "probe", lambda name: registry.Availability(False, "r", "f"))
    assert cli.main(["renderers", "--format", "json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == registry.names()
    assert all(r["available"] is False and r["reason"] == "r" and r["fix"] == "f" for r in rows)


def test_suites_lists_each_bundled_suite_with_its_matrix_size(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # no stores here: no last run
    assert cli.main(["suites", "--format", "json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert set(rows) == set(config.bundled_suites())
    quick = runner.expand(config.load_suite("quick"))
    assert rows["quick"]["cells"] == len(quick.cells) and rows["quick"]["scenes"] == len(quick.scenes)
    assert all(r["last_run"] is None for r in rows.values())


def _run_json(store, run_id, **over):
    info = {"status": "finished", "suite_hash": "h", "cells_resumed": 0, "cells_planned": 4,
            "machine": {"label": "cpu x2"}, "started_at": "2026-12-15T10:00:00+00:00",
            "finished_at": "2026-12-15T10:01:30+00:00"}
    info.update(over)
    (store / "runs").mkdir(parents=True, exist_ok=True)
    (store / "runs" / f"{run_id}.json").write_text(json.dumps(info))


def test_last_full_run_takes_only_complete_runs_of_the_same_suite_on_this_machine(tmp_path):
    _run_json(tmp_path, "a")  # 90 s: the one to find
    _run_json(tmp_path, "b", finished_at="2026-12-15T12:00:00+00:00", started_at="2026-12-15T11:59:00+00:00",
              cells_resumed=2)
    _run_json(tmp_path, "c", finished_at="2026-12-15T13:00:00+00:00", machine={"label": "gpu box x16"})
    _run_json(tmp_path, "d", finished_at="2026-12-15T14:00:00+00:00", suite_hash="other")
    _run_json(tmp_path, "e", finished_at="2026-12-15T15:00:00+00:00", status="interrupted")
    _run_json(tmp_path, "f", finished_at="2026-12-15T16:00:00+00:00", cells_planned=2)  # --scene slice
    got = suites.last_full_run(tmp_path, "h", 4, "cpu x2")
    assert got == {"seconds": 90.0, "date": "2026-12-15", "run_id": "a"}
    assert suites.last_full_run(tmp_path, "h", 4, "another x4") is None


def test_warmup_builds_and_traces_each_configuration(capsys):
    assert cli.main(["warmup", "quick", "--renderer", "oracle"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("warmup: 1 renderer configuration of quick on cornell")
    assert out[1].startswith("[1/1] oracle: build ") and ", trace " in out[1]
    assert out[-1].startswith("warmup: done in ")


def test_warmup_deals_renderers_round_robin_into_non_empty_shares():
    from harness.cli.warmup import deal

    assert deal(["a", "b", "c", "d", "e"], 2) == [["a", "c", "e"], ["b", "d"]]
    assert deal(["a", "b"], 4) == [["a"], ["b"]]
    assert deal(["a", "b", "c"], 1) == [["a", "b", "c"]]


def test_warmup_jobs_warms_each_share_in_a_process_of_its_own(capsys):
    assert cli.main(["warmup", "quick", "--jobs", "2", "--renderer", "oracle", "--renderer", "naive"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "warmup: 2 processes: oracle; naive"
    assert any(line.startswith("[job 1] [1/1] oracle: build ") for line in out)
    assert any(line.startswith("[job 2] [1/1] naive: build ") for line in out)
    assert out[-1].startswith("warmup: all 2 processes done in ") and "exit" not in out[-1]


def test_warmup_rejects_a_job_count_below_one(capsys):
    assert cli.main(["warmup", "quick", "--jobs", "0"]) == 2
    assert "--jobs 0: expected a positive number of processes" in capsys.readouterr().err


def test_warmup_rejects_a_renderer_the_suite_does_not_have(capsys):
    assert cli.main(["warmup", "quick", "--renderer", "kd-gpu"]) == 2
    assert "--renderer kd-gpu: not a renderer of suite quick" in capsys.readouterr().err
