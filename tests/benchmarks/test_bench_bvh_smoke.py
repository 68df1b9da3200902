"""Smoke test of ``benchmarks/bench_bvh.py`` on a small mesh: every section writes its rows and
its ratios are taken from those rows (times themselves are not checked: speed targets live in
the benchmark, not in tests)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_bvh  # noqa: E402


def test_sections_write_rows_and_ratios(tmp_path, blob_ply):
    mesh = blob_ply(3000)
    out = tmp_path / "bench.json"
    bench_bvh.main(["all", "--mesh", str(mesh), "--size", "32", "--repeats", "3", "--settle", "0",
                    "--triangles", "4000", "--build-repeats", "1", "--with-single", "--threads", "1",
                    "--json", str(out)])
    res = json.loads(out.read_text())
    thr = res["throughput"]
    for label in ("bvh-cpu w2", "bvh-cpu w4", "bvh-cpu w8", "bvh-cpu w2 1-ray", "kd-cpu sah"):
        assert thr[label]["mrays_per_s"] > 0, label
    best = thr[thr["best_bvh"]]["mrays_per_s"]
    assert thr["bvh_over_kd"] == pytest.approx(best / thr["kd-cpu sah"]["mrays_per_s"])
    if "mitsuba" in thr:
        assert thr["bvh_over_mitsuba_hits"] == pytest.approx(best / thr["mitsuba hits"]["mrays_per_s"])
    occ = res["occluded"]
    assert occ["bvh_over_embree"] == pytest.approx(occ[occ["best_bvh"]]["mrays_per_s"] / occ["embree"]["mrays_per_s"])
    assert occ["kd_over_embree"] == pytest.approx(occ["kd-cpu sah"]["mrays_per_s"] / occ["embree"]["mrays_per_s"])
    if "mitsuba ray_test" in occ:
        assert occ["kd_over_mitsuba"] == pytest.approx(occ["kd-cpu sah"]["mrays_per_s"]
                                                       / occ["mitsuba ray_test"]["mrays_per_s"])
    # --threads 1: the comparison again with one thread each, Embree in the calling thread
    one = res["occluded_threads"]["1"]
    assert set(one) >= {"embree", "kd-cpu sah", "bvh-cpu w2", "kd_over_embree", "bvh_over_embree"}
    assert "embree robust=False" not in one
    # each set of timed rounds carries the CPU steal over its timed blocks (a share, or None)
    for rows in (occ, one, thr):
        assert rows["steal_frac"] is None or 0.0 <= rows["steal_frac"] <= 1.0
    assert one["kd_over_embree"] == pytest.approx(one["kd-cpu sah"]["mrays_per_s"] / one["embree"]["mrays_per_s"])
    build = res["build"]
    assert build["speedup_w2"] == pytest.approx(build["kd sah"]["median_s"] / build["bvh-cpu w2"]["median_s"])
    assert 0 < build["bvh-cpu w2"]["bytes_per_tri"] < 64
