"""``benchmarks/bench_targets.py``: verdicts on the CPU speed targets from several runs' raw files
(the statistics and the one-line errors; the ``run`` mode end to end on a small mesh)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_targets  # noqa: E402


def test_runs_needed_for_a_confidence():
    # the median lies outside [min, max] of n runs with probability 2 / 2^n
    assert bench_targets.min_runs(0.9) == 5 and bench_targets.min_runs(0.95) == 6
    assert bench_targets.min_runs(0.5) == 2


@pytest.mark.parametrize("values, verdict", [
    ([1.05, 1.10, 1.20, 1.02, 1.30], "met"),
    ([1.00, 1.10, 1.20, 1.02, 1.30], "met"),  # the target itself counts as reached
    ([0.70, 0.75, 0.78, 0.79, 0.72], "missed"),
    ([0.86, 0.95, 0.97, 0.98, 1.03, 1.04, 1.11], "undecided"),  # the interval straddles 1.0
    ([1.2, 1.3, 1.4], "undecided (3 runs; 5 needed)"),  # too few for 90 %
])
def test_verdicts(values, verdict):
    got = bench_targets.judge_one(values, 1.0, 0.9)
    assert got["verdict"] == verdict
    assert got["runs"] == len(values) and got["values"] == sorted(values)
    if len(values) >= 5:
        assert got["low"] <= got["median"] <= got["high"]


def test_one_low_run_of_many_does_not_sink_a_met_target():
    # a sign-test interval: with 12 runs at 90 % it ignores the two lowest and highest
    values = [0.5] + [1.1 + 0.01 * k for k in range(10)] + [9.0]
    got = bench_targets.judge_one(values, 1.0, 0.9)
    assert got["verdict"] == "met" and got["low"] > 1.0 and got["high"] < 9.0


def _raw(tmp_path, name, **sections):
    p = tmp_path / name
    p.write_text(json.dumps({"cpu_count": 2, **sections}))
    return p


def test_judge_reads_raw_files_and_writes_verdicts(tmp_path, capsys):
    files = []
    for i, (mits, kd) in enumerate([(0.9, 0.85), (1.1, 0.9), (1.2, 0.95), (1.3, 0.82), (1.4, 1.0)]):
        files.append(_raw(tmp_path, f"t{i}.json",
                          throughput={"bvh_over_kd": 1.8, "bvh_over_mitsuba": mits},
                          throughput_threads={"1": {"bvh_over_mitsuba": 1.0},
                                              "2": {"bvh_over_mitsuba": mits}}))
        files.append(_raw(tmp_path, f"o{i}.json",
                          occluded={"kd_over_embree": kd, "bvh_over_embree": 1.5, "kd_over_mitsuba": 0.6},
                          occluded_threads={"1": {"kd_over_embree": 0.7, "bvh_over_embree": 1.2},
                                            "2": {"kd_over_embree": kd - 0.1, "bvh_over_embree": 1.4}}))
    out = tmp_path / "verdicts.json"
    assert bench_targets.main(["judge", *map(str, files), "--json", str(out)]) == 0
    v = json.loads(out.read_text())["verdicts"]
    assert v["kd_over_embree"]["verdict"] == "met" and v["bvh_over_kd"]["verdict"] == "met"
    assert v["bvh_over_mitsuba"]["verdict"] == "undecided"  # 0.9 … 1.4
    assert v["bvh_over_mitsuba_2t"]["target"] == 1.0  # 2 threads are all of a 2-CPU run's
    assert v["bvh_over_mitsuba_1t"]["target"] is None
    assert "build_speedup_w2" not in v  # no build section given
    # shadow rays per thread count: a target at all of the run's CPUs only
    assert v["kd_over_embree_2t"]["target"] == 0.8 and v["kd_over_embree_2t"]["median"] == pytest.approx(0.8)
    assert v["kd_over_embree_1t"]["verdict"] == "(no target)" and v["bvh_over_embree_1t"]["median"] == 1.2
    # Mitsuba's ray_test is reported, judged against no target; absent ratios are left out
    assert v["kd_over_mitsuba_test"]["verdict"] == "(no target)" and v["kd_over_mitsuba_test"]["runs"] == 5
    assert "bvh_over_mitsuba_test" not in v
    assert "| kd-cpu SAH / Embree, shadow rays |" in capsys.readouterr().out


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    ("not json", "is not JSON"),
    (json.dumps({"rows": []}), "holds no bench_bvh ratio"),
])
def test_bad_input_is_one_line(tmp_path, capsys, content, message):
    p = tmp_path / "raw.json"
    if content is not None:
        p.write_text(content)
    assert bench_targets.main(["judge", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("bench_targets: ") and message in err and "\n" not in err


def test_bad_options_are_one_line(capsys):
    assert bench_targets.main(["run", "--runs", "0"]) == 2
    assert bench_targets.main(["judge", "x.json", "--confidence", "1.5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(e.startswith("bench_targets: ") for e in err)


def test_run_judges_fresh_benchmark_processes(tmp_path, blob_ply):
    mesh = blob_ply(2000)
    out = tmp_path / "verdicts.json"
    rc = bench_targets.main(["run", "--runs", "1", "--mesh", str(mesh), "--size", "24",
                             "--repeats", "1", "--settle", "0", "--threads", "",
                             "--raw-dir", str(tmp_path / "raw"), "--json", str(out)])
    assert rc == 0
    assert sorted(p.name for p in (tmp_path / "raw").iterdir()) == ["occluded_1.json", "throughput_1.json"]
    v = json.loads(out.read_text())["verdicts"]
    assert v["bvh_over_embree"]["runs"] == 1 and v["bvh_over_embree"]["values"][0] > 0
    assert v["bvh_over_kd"]["verdict"] == "undecided (1 runs; 5 needed)"


def test_run_starts_only_the_sections_asked(tmp_path):
    out = tmp_path / "verdicts.json"
    rc = bench_targets.main(["run", "--runs", "1", "--sections", "build", "--triangles", "3000",
                             "--raw-dir", str(tmp_path / "raw"), "--json", str(out)])
    assert rc == 0
    assert [p.name for p in (tmp_path / "raw").iterdir()] == ["build_1.json"]
    v = json.loads(out.read_text())["verdicts"]
    assert set(v) == {"build_speedup_w2"} and v["build_speedup_w2"]["values"][0] > 0


def test_unknown_sections_are_one_line(capsys):
    assert bench_targets.main(["run", "--sections", "throughput,shadows"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("bench_targets: --sections 'throughput,shadows'") and "\n" not in err


def test_runs_under_cpu_steal_are_listed_and_left_out_on_request(tmp_path, capsys):
    files = []
    for i, (kd, steal) in enumerate([(0.9, 0.01), (0.95, 0.02), (0.5, 0.30), (0.92, 0.0), (0.97, 0.03),
                                      (0.91, 0.01), (0.2, 0.45)]):
        files.append(_raw(tmp_path, f"o{i}.json", occluded={"kd_over_embree": kd, "steal_frac": steal},
                          occluded_threads={"1": {"kd_over_embree": kd, "steal_frac": steal / 2}}))
    files.append(_raw(tmp_path, "old.json", occluded={"kd_over_embree": 0.93}))  # from before steal was kept
    out = tmp_path / "v.json"
    assert bench_targets.main(["judge", *map(str, files), "--max-steal", "0.05", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "# CPU steal per run: 0%, 1%, 1%, 2%, 3%, 30%, 45% (1 run(s) recorded none); 2 of 8 left out" in printed
    v = json.loads(out.read_text())["verdicts"]["kd_over_embree"]
    assert v["runs"] == 6 and min(v["values"]) == 0.9 and v["verdict"] == "met"
    # without the option every run is judged, and the two slow ones pull the interval down
    assert bench_targets.main(["judge", *map(str, files), "--json", str(out)]) == 0
    assert json.loads(out.read_text())["verdicts"]["kd_over_embree"]["runs"] == 8


def test_steal_options_and_all_runs_left_out_are_one_line(tmp_path, capsys):
    f = _raw(tmp_path, "o.json", occluded={"kd_over_embree": 0.9, "steal_frac": 0.5})
    assert bench_targets.main(["judge", str(f), "--max-steal", "0.05"]) == 2
    assert bench_targets.main(["judge", str(f), "--max-steal", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "nothing left to judge" in err[0] and "--max-steal 2.0 is outside" in err[1]
