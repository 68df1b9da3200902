"""Smoke test of ``benchmarks/bench_pipeline.py`` at toy size: it runs, finds the compiled and
the numpy pipeline identical, and its ratios are the phase medians it reports. Times are not
checked (speed targets live in the benchmark, not in tests)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture()
def bench_pipeline():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import bench_pipeline
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return bench_pipeline


def test_bench_pipeline_reports_identical_outputs_and_its_ratios(tmp_path, capsys, bench_pipeline):
    out = tmp_path / "bench.json"
    assert bench_pipeline.main(["--scenes", "cornell", "--cornell-size", "40", "--repeats", "2",
                                "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["commit"] and doc["machine"] and doc["date_utc"][:2] == "20"  # the run's identity
    res = doc["scenes"]["cornell"]
    assert res["identical"] and res["rays"] == 1600 and res["shadow_rays"] > 0
    med, ren = res["median_s"], res["renderer_median_s"]
    for impl in ("numba", "numpy"):
        want = (med[impl]["shadow_rays_s"] + med[impl]["shade_s"]) / (ren["intersect_s"] + ren["occluded_s"])
        assert res[f"ratio_{impl}"] == pytest.approx(want)
    printed = capsys.readouterr().out
    assert "| shadow_rays |" in printed and "target <= 1.0" in printed


def test_bench_pipeline_rejects_an_unknown_scene(bench_pipeline):
    with pytest.raises(SystemExit):
        bench_pipeline.main(["--scenes", "bunny"])
