"""Smoke test of ``benchmarks/bench_kd.py throughput`` (the kd-cpu throughput benchmark) on a
small mesh: every configuration it is asked for gets a row, the tile reordering it gives Mitsuba
is a permutation of the image, and the ratio is taken against Mitsuba's faster ray order. Times
are not checked (speed targets live in the benchmark, not in tests)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_kd  # noqa: E402
from harness import registry  # noqa: E402
from scenes.library import from_spec  # noqa: E402


def test_tile_order_is_a_permutation_into_4x4_tiles():
    idx = bench_kd.tile_order(8, 12)
    assert np.array_equal(np.sort(idx), np.arange(96))
    first = idx[:16]
    rows, cols = first // 8, first % 8
    assert set(rows) == {0, 1, 2, 3} and set(cols) == {0, 1, 2, 3}


def test_throughput_rows_and_ratio(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    scene = from_spec("blob:3000")
    mesh = tmp_path / "blob.ply"
    trimesh.Trimesh(scene.vertices, scene.faces, process=False).export(mesh)
    out = tmp_path / "bench.json"
    bench_kd.main(["throughput", "--mesh", str(mesh), "--size", "32", "--repeats", "3", "--settle", "0",
                   "--with-single", "--with-orders", "--json", str(out)])
    res = json.loads(out.read_text())["throughput"]
    assert res["rays"] == 32 * 32 and res["triangles"] == scene.n_triangles
    for label in ("kd-cpu sah", "kd-cpu 1-ray", "kd-cpu 16x1"):
        assert res[label]["mrays_per_s"] > 0, label
    if registry.probe("mitsuba").available:
        best = max(res["mitsuba"]["mrays_per_s"], res["mitsuba 4x4"]["mrays_per_s"])
        assert res["ratio_sah_to_mitsuba"] == pytest.approx(res["kd-cpu sah"]["mrays_per_s"] / best)
