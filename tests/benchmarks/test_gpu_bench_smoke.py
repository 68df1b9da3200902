"""The GPU benchmark script, run on PoCL at toy size, so that it is known to work before a run on
a GPU machine spends minutes on it.

Checks what the GPU run's write-up is made of: a row per renderer and size, opencl-kd's kernel
time, the device-resident Mitsuba row when Mitsuba is available here, agreement of opencl-kd
with kd-cpu on every ray, and the ratios the GPU targets are read from; and the kernel A/B
script (two versions of a kernel file in one process).
"""
from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import pytest

from harness import registry
from scenes.generators import blob

ROOT = Path(__file__).resolve().parents[2]


def _bench_script(name: str):
    """The module ``benchmarks/<name>.py``, imported without leaving benchmarks/ on sys.path."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def _write_obj(path: Path, scene) -> None:
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in scene.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in scene.faces]
    path.write_text("\n".join(lines) + "\n")


def test_bench_opencl_smoke_on_pocl(tmp_path):
    if not registry.probe("opencl-kd").available:
        pytest.skip(f"opencl-kd: {registry.probe('opencl-kd').describe()}")
    with_mitsuba = registry.probe("mitsuba").available
    bench_opencl = _bench_script("bench_opencl")
    mesh = tmp_path / "blob.obj"
    _write_obj(mesh, blob(2000, seed=3))
    out = tmp_path / "bench.json"
    names = "opencl-kd,opencl-bvh,opencl-cwbvh,opencl,kd-cpu" + (",mitsuba" if with_mitsuba else "")
    rc = bench_opencl.main(["--mesh", str(mesh), "--sizes", "24,32", "--cpu-sizes", "24",
                            "--renderers", names, "--device", "cpu", "--repeats", "1",
                            "--brute-rays", "128", "--wg-sweep", "16",
                            "--json", str(out), "--markdown", str(tmp_path / "bench.md")])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["errors"] == {}, res["errors"]
    got = {(r["renderer"], r["size"]) for r in res["rows"]}
    assert {("opencl-kd", 24), ("opencl-kd", 32), ("opencl", 24), ("kd-cpu", 24)} <= got
    assert all(r["mrays_per_s"] > 0 for r in res["rows"])
    assert all("kernel_mrays_per_s" in r for r in res["rows"] if r["renderer"] == "opencl-kd")
    agree = res["agreement"]["opencl-kd vs kd-cpu"]
    assert agree["rays"] == 24 * 24 and agree["hit_mismatch"] == 0 and agree["nan_count"] == 0
    assert "opencl-kd/opencl@24" in res["ratios"]
    # the compressed wide BVH beside the BVH2 it is measured against, kernel against kernel
    assert all("kernel_mrays_per_s" in r for r in res["rows"] if r["renderer"] in ("opencl-bvh", "opencl-cwbvh"))
    for name in ("opencl-bvh", "opencl-cwbvh"):
        agree = res["agreement"][f"{name} vs kd-cpu"]
        assert agree["hit_mismatch"] == 0 and agree["nan_count"] == 0, (name, agree)
    assert "opencl-cwbvh kernel/opencl-bvh kernel@32" in res["ratios"]
    assert res["wg_sweep"][0]["work_group_size"] == 16
    if with_mitsuba:
        assert {("mitsuba", 24), ("mitsuba-device", 24), ("mitsuba-device", 32), ("mitsuba-device-hits", 32)} <= got
        assert "opencl-kd kernel/mitsuba-device@32" in res["ratios"]
        assert "opencl-kd kernel/mitsuba-device-hits@32" in res["ratios"]
        assert res["agreement"]["mitsuba vs kd-cpu"]["hit_mismatch"] <= 2  # float32 edge cases
    md = (tmp_path / "bench.md").read_text()
    assert "| opencl-kd @ 32² |" in md and "Ratios:" in md


def test_bench_kernel_ab_times_both_versions_and_refuses_different_answers(tmp_path):
    if not registry.probe("opencl-kd").available:
        pytest.skip(f"opencl-kd: {registry.probe('opencl-kd').describe()}")
    bench_kernel_ab = _bench_script("bench_kernel_ab")
    src = (ROOT / "renderers" / "opencl_kd.cl").read_text()
    same = tmp_path / "same.cl"
    same.write_text(src + "\n// another version with the same answers\n")
    out = tmp_path / "ab.json"
    args = ["--renderer", "opencl-kd", "--sizes", "16,24", "--repeats", "2", "--device", "cpu",
            "--mesh", "blob:2000"]
    assert bench_kernel_ab.main(args + ["--old", str(same), "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert [r["size"] for r in res["rows"]] == [16, 24]
    assert all(r["camera_new_over_old_speed"] > 0 and r["shadow_rays"] > 0 for r in res["rows"])
    # an old version whose triangle test misses hits near an edge: the comparison stops
    cut = src.replace("(u >= 0.0f) & (u <= 1.0f)", "(u >= 0.2f) & (u <= 1.0f)")
    assert cut != src
    wrong = tmp_path / "wrong.cl"
    wrong.write_text(cut)
    with pytest.raises(SystemExit, match="disagree"):
        bench_kernel_ab.main(args + ["--old", str(wrong)])
    with pytest.raises(SystemExit, match="nothing to compare"):
        bench_kernel_ab.main(args + ["--old", str(ROOT / "renderers" / "opencl_kd.cl")])
