"""benchmarks/gpu_tables.py on a synthetic store: each figure carries its clock, ratios of cells on
different clocks are refused, the bootstrap interval decides met / missed / undecided, and the
suite's closest-hit phase is set beside bench_opencl's kernel figure."""
from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[2]


def _tables():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        return importlib.import_module("gpu_tables")
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def _row(renderer, ray_set, seconds, clock="device", label=None, rays=1000, spread=0.01):
    s = np.asarray(seconds, float) * (1 + spread * np.linspace(-1, 1, 5))
    return {"suite": "gpu", "scene": "dragon", "renderer": renderer, "label": label or f"{renderer}[device=gpu]",
            "role": "", "ray_set": ray_set, "cell_id": f"{renderer}-{ray_set}-{label}", "status": "ok",
            "started_at": "2026-01-01T00:00:00", "width": 32, "height": 32, "rays": rays,
            "shadow_rays": 100 if ray_set == "primary" else 0, "triangles": 500,
            "traverse_samples_s": s, "traverse_s": float(np.median(s)), "traverse_clock": clock,
            "traverse_intersect_s": float(np.median(s)) * 0.8, "traverse_occluded_s": float(np.median(s)) * 0.2,
            "traverse_mrays_per_s": rays / float(np.median(s)) / 1e6, "accel_bytes": 8000.0, "nodes": 10.0,
            "max_depth": 3.0, "nodes_per_ray": 5.0, "boxes_per_ray": 40.0, "tris_per_ray": 2.0}


def _store(tmp_path, rows):
    d = tmp_path / "gpu"
    (d / "runs").mkdir(parents=True)
    pd.DataFrame(rows).to_parquet(d / "cells.parquet")
    (d / "runs" / "r1.json").write_text(json.dumps({
        "run_id": "r1", "started_at": "2026-01-01T00:00:00",
        "machine": {"label": "Xeon x16", "git_commit": "abc1234", "gpus": ["NVIDIA H100 80GB HBM3"]}}))
    return d


def test_verdicts_follow_the_interval_and_mixed_clocks_are_refused(tmp_path):
    t = _tables()
    rows = [_row("opencl-bvh", "random", 1.0), _row("opencl-cwbvh", "random", 0.5),     # 2x: met (>= 1.5)
            _row("opencl-bvh", "primary", 1.0), _row("opencl-cwbvh", "primary", 1.0, spread=0.3),  # 1x: undecided
            _row("mitsuba", "primary", 1.0, clock="host", label="mitsuba[variant=cuda_ad_rgb]"),
            _row("mitsuba", "random", 0.5, label="mitsuba[variant=cuda_ad_rgb]"),        # 1x: missed (< 1.5)
            _row("opencl-kd", "primary", 2.0, label="opencl-kd[device=gpu,split=median]"),
            _row("opencl-kd", "primary", 1.0, label="opencl-kd[device=gpu,split=sah]")]
    store = _store(tmp_path, rows)
    bench = tmp_path / "bench.json"
    bench.write_text(json.dumps({"rows": [{"renderer": "opencl-bvh", "size": 32, "kernel_mrays_per_s": 1000 / 0.8e6},
                                          {"renderer": "opencl-cwbvh", "size": 32, "kernel_mrays_per_s": 2 * 1000 / 0.8e6}]}))
    out = tmp_path / "t.md"
    assert t.main([str(store), "--ratios", str(store), "--bench", str(bench), "--boot", "500", "-o", str(out)]) == 0
    text = out.read_text()
    lines = {tuple(c.strip() for c in ln.split("|")[1:3]): ln for ln in text.splitlines() if " / " in ln}
    assert lines[("opencl-cwbvh / opencl-bvh", "random")].rstrip().endswith("| met |")
    assert "undecided" in lines[("opencl-cwbvh / opencl-bvh", "primary (+ shadow rays)")]
    assert lines[("opencl-cwbvh / mitsuba", "random")].rstrip().endswith("| missed |")
    assert "clocks differ: not compared" in lines[("opencl-cwbvh / mitsuba", "primary (+ shadow rays)")]
    assert "commit `abc1234`" in text and "NVIDIA H100" in text
    # every throughput names its clock; both opencl-kd splits are listed, the SAH one gives the ratios
    assert "(host)" in text and "(dev)" in text
    assert "opencl-kd[device=gpu,split=median]" in text
    # opencl-kd's SAH entry (1,000 rays in 1.0 s) gives its figure, not the median one (2.0 s); no ratio across clocks
    kd = lines[("opencl-kd / mitsuba", "primary (+ shadow rays)")]
    assert "| 0.001 | 0.001 | device / host | – |" in kd
    # the suite against the script: opencl-bvh's closest-hit phase equals its kernel figure, cwbvh's is half
    bench = text.split("### The suite against bench_opencl.py")[1].splitlines()
    assert next(ln for ln in bench if ln.startswith("| opencl-bvh")).rstrip().endswith("| 1.00 | yes |")
    assert next(ln for ln in bench if ln.startswith("| opencl-cwbvh")).rstrip().endswith("| 0.50 | no |")


def test_boot_ratio_is_a_speed_ratio_with_its_point_inside_the_interval():
    t = _tables()
    a = np.array([0.50, 0.51, 0.49, 0.50, 0.52])
    b = np.array([1.00, 1.02, 0.98, 1.01, 0.99])
    point, lo, hi = t.boot_ratio(a, b, 1000)
    assert lo <= point <= hi and 1.9 < point < 2.1
    assert t.verdict(lo, hi, 1.5) == "met" and t.verdict(lo, hi, 3.0) == "missed" and t.verdict(0.9, 1.1, 1.0) == "undecided"
