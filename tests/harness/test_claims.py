"""Tests of harness/publish/claims.py (the paper's claims with verdicts) and of the rule that the
report's paper columns come from harness/publish/paper_data.py only, on synthetic stores written
through harness.store.results."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from harness.publish import claims, paper_data, report, tables
from harness.publish.claims import NOT_REPRODUCED, REPRODUCED, UNTESTABLE
from harness.store import results
from tests.harness.test_report import _md_table

GPU_NAME = "NVIDIA H100 80GB HBM3"
POCL_NAME = "pthread-Intel(R) Xeon(R) Processor"
SCENES = {"cornell": 30, "dragon-tiny": 11_102, "dragon-small": 47_794, "dragon-medium": 202_520,
          "dragon-large": 871_414}


def _cell(scene, renderer, params, ms, device, run_id="r1", machine="Box x16", **extra):
    p = json.dumps(params, sort_keys=True)
    row = {"suite": "paper", "scene": scene, "triangles": SCENES[scene], "renderer": renderer, "params": p,
           "status": "ok", "run_id": run_id, "machine": machine, "device": device, "role": "cell",
           "cell_id": f"{scene}|{renderer}|{p}", "width": 500, "height": 500, "rays": 250_000,
           "shadow_rays": 200_000, "render_s": ms / 1000, "trace_s": ms / 2000, "traverse_s": ms / 3000,
           "scene_source": "file:x"}
    row.update(extra)
    return row


def paper_like_store(root: Path, device: str = GPU_NAME, gpu_large_ms: float = 4000.0,
                     best_tiny_depth: int = 7, kd_slope_ms: dict | None = None) -> Path:
    """A store shaped like the paper's: Table 2's four renderers and an opencl-kd median sweep.

    Times are chosen so every claim's verdict follows from the arguments."""
    rows = []
    kd_ms = kd_slope_ms or {"cornell": 50, "dragon-tiny": 500, "dragon-small": 700, "dragon-medium": 1000,
                            "dragon-large": 1500}
    for scene, n in SCENES.items():
        rows.append(_cell(scene, "kd-cpu", {"split": "median"}, kd_ms[scene], "cpu", tris_per_ray=9.0,
                          nodes_per_ray=30.0))
        rows.append(_cell(scene, "opencl-kd", {"split": "median"}, 5.0 + n / 1e5, device))
        gpu_ms = gpu_large_ms if scene == "dragon-large" else n / 100
        rows.append(_cell(scene, "opencl", {}, gpu_ms, device))
        if n < 12_000:
            rows.append(_cell(scene, "naive", {}, n * 2.0, "cpu"))
    optimum = {"cornell": 1, "dragon-tiny": best_tiny_depth, "dragon-medium": 8}
    for scene, best in optimum.items():
        for d in range(1, 16):
            rows.append(_cell(scene, "opencl-kd", {"split": "median", "max_depth": d},
                              10.0 + (d - best) ** 2, device, tris_per_ray=100.0 / d, nodes_per_ray=2.0 * d))
    results.append(root, rows)
    results.write_run(root, "r1", {"label": "Box x16", "cpu_model": "Box", "cores": 16, "os": "Linux",
                                   "opencl_devices": [f"NVIDIA CUDA: {device}"] if device == GPU_NAME else [],
                                   "gpus": [f"{device}, 580, 80 GiB"] if device == GPU_NAME else [],
                                   "suite": "paper", "suite_hash": "x", "git_commit": "abc"})
    return root


def _verdicts(store: Path) -> dict:
    df, runs = report.load_store(store)
    df["run_id"] = df["store"] + "::" + df["run_id"].astype(str)
    runs = {f"{store}::{k}": v for k, v in runs.items()}
    frame, machines, _ = report.prepare([df], runs)
    (only,) = machines
    return {cid: by[only] for cid, by in claims.verdicts(frame, machines).items()}


def test_every_claim_reproduced_on_a_store_made_to_agree(tmp_path):
    v = _verdicts(paper_like_store(tmp_path / "s", gpu_large_ms=250_000 / 100 * 1.2))
    assert {k: x.verdict for k, x in v.items()} == {c.id: REPRODUCED for c in claims.CLAIMS}, v
    # The figures are ours, computed from the cells: naive 22,204 ms against opencl-kd 5.111 ms.
    assert "Tiny Dragon 99.977 %" in v["drop"].figure
    assert "Tiny Dragon d7 (root = 0) / d8 (root = 1)" in v["ideal-depth"].figure
    assert "Cornell Box d1 < Tiny Dragon d7 < Medium Dragon d8" in v["depth-grows"].figure


def test_verdicts_turn_when_the_cells_say_otherwise(tmp_path):
    # Brute force on the large dragon 4.3x slower than on the medium one (the triangle ratio), the
    # tiny dragon's optimum at depth 13, and a KD-tree that scales worse than brute force.
    kd = {"cornell": 50, "dragon-tiny": 100, "dragon-small": 10_000, "dragon-medium": 100_000,
          "dragon-large": 10_000_000}
    v = _verdicts(paper_like_store(tmp_path / "s", gpu_large_ms=8714.14, best_tiny_depth=13, kd_slope_ms=kd))
    assert v["gpu-medium-large"].verdict == NOT_REPRODUCED, v["gpu-medium-large"]
    assert "4.3× the triangles" in v["gpu-medium-large"].figure
    assert v["ideal-depth"].verdict == NOT_REPRODUCED
    assert v["depth-grows"].verdict == NOT_REPRODUCED  # tiny d13 > medium d8
    assert v["asymptotic"].verdict == NOT_REPRODUCED
    assert v["drop"].verdict == REPRODUCED


def test_gpu_claims_are_not_testable_when_opencl_ran_on_pocl(tmp_path):
    store = paper_like_store(tmp_path / "s", device=POCL_NAME, gpu_large_ms=3000)
    v = _verdicts(store)
    for cid in ("drop", "gpu-speedup", "best-overall", "gpu-medium-large"):
        assert v[cid].verdict == UNTESTABLE, (cid, v[cid])
        assert "PoCL" in v[cid].why and POCL_NAME in v[cid].why
    # Claims about the tree itself stay testable on a CPU device.
    assert v["ideal-depth"].verdict == REPRODUCED
    out = tmp_path / "report"
    report.build_report([store], out)
    md = (out / "README.md").read_text()
    paper_section = md.split("## The paper's tables, reproduced")[1]
    assert paper_section.lstrip().split("\n")[2].startswith("### The paper's claims, checked"), paper_section[:400]
    assert f"ran on {POCL_NAME}, a CPU OpenCL device (PoCL)" in paper_section


def test_missing_cells_make_a_claim_not_testable_with_the_reason(tmp_path):
    store = tmp_path / "s"
    results.append(store, [_cell("dragon-tiny", "kd-cpu", {"split": "median"}, 10.0, "cpu")])
    v = _verdicts(store)
    assert v["gpu-medium-large"].verdict == UNTESTABLE
    assert "did not run on both the medium and the large dragon" in v["gpu-medium-large"].why
    assert v["drop"].verdict == UNTESTABLE


def test_paper_figures_in_the_claims_come_from_paper_data(monkeypatch):
    (claim,) = [c for c in claims.CLAIMS if c.id == "gpu-medium-large"]
    assert "10,411 ms" in claim.paper() and "1.09×" in claim.paper()
    table2 = {row: dict(cells) for row, cells in paper_data.TABLE2_MS.items()}
    table2["GPU"]["Large Dragon"] = 20822.0
    monkeypatch.setattr(paper_data, "TABLE2_MS", table2)
    assert "20,822 ms" in claim.paper() and "2.00×" in claim.paper()


def test_report_paper_columns_come_from_paper_data_only(tmp_path, monkeypatch):
    """Every 'paper ms' cell of Tables 1 and 2 is paper_data's value, and changes when it does."""
    store = paper_like_store(tmp_path / "s")

    def paper_cells(out):
        report.build_report([store], out)
        md = (out / "README.md").read_text()
        found = {}
        for heading in ("### Table 1", "### Table 2"):
            for rowhead, row in _md_table(md, heading).items():
                for label, value in row.items():
                    if label.endswith("paper ms"):
                        found[(heading, rowhead, label)] = value
        return found

    base = paper_cells(tmp_path / "a")
    assert base
    for (heading, rowhead, label), value in base.items():
        scene = re.search(r"≙ (.+?) · paper ms|^(.+?) \(paper only\)", label)
        scene = scene.group(1) or scene.group(2)
        if heading == "### Table 1":
            expected = paper_data.TABLE1_MS.get(int(rowhead), {}).get(scene)
        else:
            row_name = paper_data.paper_row(rowhead.split("[")[0].split(" ")[0],
                                            {"split": "median"} if "kd" in rowhead else {})
            expected = paper_data.TABLE2_MS[row_name].get(scene) if row_name else None
        assert value == report.fmt(expected), (heading, rowhead, label, value, expected)
    t1 = {d: dict(row) for d, row in paper_data.TABLE1_MS.items()}
    t1[7]["Tiny Dragon"] = 777.0
    monkeypatch.setattr(paper_data, "TABLE1_MS", t1)
    changed = paper_cells(tmp_path / "b")
    diff = {k: (base[k], changed[k]) for k in base if base[k] != changed[k]}
    assert list(diff.values()) == [("143", "777")], diff


def test_table1_is_consistent_with_table2_gpu_kd_but_no_depth_reproduces_it():
    """The wording the report uses about the paper's Table 1 ("consistent with", not "matches")."""
    row = paper_data.TABLE2_MS["GPU + KD-tree"]
    scenes = paper_data.TABLE1_SCENES
    assert not any(all(paper_data.TABLE1_MS[d][s] == row[s] for s in scenes) for d in paper_data.TABLE1_MS)
    # ...and each of that row's cells lies within Table 1's range for its scene.
    for s in scenes:
        values = [paper_data.TABLE1_MS[d][s] for d in paper_data.TABLE1_MS]
        assert min(values) <= row[s] <= max(values), s


@pytest.mark.parametrize("name, is_cpu", [(POCL_NAME, True), ("cpu-haswell-Intel", True),
                                           ("Portable Computing Language: cpu", True), (GPU_NAME, False),
                                           ("NVIDIA GeForce RTX 4090", False)])
def test_cpu_opencl_devices_are_told_from_gpus(name, is_cpu):
    assert tables.is_cpu_opencl_device(name) is is_cpu
