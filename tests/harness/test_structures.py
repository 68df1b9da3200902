"""The report's structures section (harness.publish.structures): which counting structure wins
on which scene for camera and for shadow rays, the ratio to the runner-up, the counters behind
it, and when the section is left out; on synthetic stores written by the runner's writer."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from harness.cli import main as cli_main
from harness.store import results
from tests.harness.test_report import PIXELS, _md_table, _ok

SHADOW = PIXELS // 2


def _cell(store, scene, n, renderer, params, seed, primary_s, shadow_s, nodes, tris, **extra):
    """An ok cell whose traversal takes primary_s for the camera rays and shadow_s for the
    shadow rays (numpy renderer: transfer 0, traversal = end to end)."""
    values = dict(intersect_s=primary_s, occluded_s=shadow_s, traverse_intersect_s=primary_s,
                  traverse_occluded_s=shadow_s, traverse_s=primary_s + shadow_s, transfer_s=0.0,
                  traverse_mrays_per_s=(PIXELS + SHADOW) / (primary_s + shadow_s) / 1e6,
                  nodes_per_ray=nodes, tris_per_ray=tris, measure="rounds",
                  # six rounds within 1 % of the stated time, so the paired margins are decided
                  traverse_intersect_samples_s=[primary_s * (1 + 0.002 * k) for k in range(6)],
                  traverse_occluded_samples_s=[shadow_s * (1 + 0.002 * k) for k in range(6)])
    values.update(extra)
    return _ok("run1", "Test CPU x2", scene, n, renderer, params, primary_s + shadow_s, store, seed, **values)


def _margin(text: str) -> tuple[float, str]:
    """(ratio, runner-up) of ``2.00× (1.99–2.01) over kd-cpu``, whose interval must hold the ratio."""
    m = re.fullmatch(r"(\d+\.\d+)× \((\d+\.\d+)–(\d+\.\d+)\) over (.+)", text)
    assert m, text
    ratio, lo, hi = map(float, m.groups()[:3])
    assert lo <= ratio <= hi
    return ratio, m.group(4)


def _write(store: Path, rows) -> Path:
    results.append(store, rows)
    results.write_run(store, "run1", {"label": "Test CPU x2", "cpu_model": "Test CPU", "cores": 2})
    return store


def _report(tmp_path, rows) -> str:
    store = _write(tmp_path / "store", rows)
    assert cli_main(["report", str(store), "-o", str(tmp_path / "out")]) == 0
    return (tmp_path / "out" / "README.md").read_text(encoding="utf-8")


def _two_scenes(store):
    ref = dict(role="reference")
    return [
        # dragon: bvh wins camera rays with less work; kd (median) wins shadow rays
        _ok("run1", "Test CPU x2", "dragon", 200_000, "oracle", {}, 1e-2, store, 1, **ref),
        _cell(store, "dragon", 200_000, "kd-cpu", {"split": "median"}, 2, 4e-3, 1e-3, 30.0, 9.0),
        _cell(store, "dragon", 200_000, "kd-cpu", {"split": "sah"}, 3, 2e-3, 2e-3, 20.0, 6.0),
        _cell(store, "dragon", 200_000, "bvh-cpu", {"width": 2}, 4, 1e-3, 4e-3, 16.0, 3.0,
              accel_bytes=15 * 200_000, boxes_per_ray=16.0),
        # Embree does not count its work: not a structure of this section, whatever its speed
        _ok("run1", "Test CPU x2", "dragon", 200_000, "embree", {}, 1e-4, store, 5,
            nodes_per_ray=None, tris_per_ray=None, intersect_s=5e-5, occluded_s=5e-5),
        # cornell: kd (sah) is faster although it visits more nodes and tests more triangles
        _ok("run1", "Test CPU x2", "cornell", 30, "oracle", {}, 1e-3, store, 6, **ref),
        _cell(store, "cornell", 30, "kd-cpu", {"split": "sah"}, 7, 1e-4, 1e-4, 9.0, 4.0),
        _cell(store, "cornell", 30, "bvh-cpu", {"width": 2}, 8, 3e-4, 3e-4, 5.0, 2.0),
    ]


def test_structures_section_names_the_winner_per_ray_kind_and_why(tmp_path):
    md = _report(tmp_path, _two_scenes(tmp_path / "store"))
    table = _md_table(md, "### Which structure wins on which scene, and why")
    assert set(table) == {"cornell", "dragon"}
    dragon, cornell = table["dragon"], table["cornell"]
    assert dragon["primary rays · fastest"] == "bvh-cpu"
    assert dragon["primary rays · Mrays/s"] == f"{PIXELS / 1e-3 / 1e6:.3g}"
    assert _margin(dragon["primary rays · against the next"]) == (2.0, "kd-cpu[split=sah]")
    assert dragon["shadow rays · fastest"] == "kd-cpu[split=median]"
    assert _margin(dragon["shadow rays · against the next"]) == (2.0, "kd-cpu[split=sah]")
    assert dragon["why (counters, camera rays)"] == (
        "bvh-cpu: 16.0 nodes, 3.0 triangles per ray; kd-cpu[split=sah]: 20.0 nodes, 6.0 triangles; "
        "less work on both counts.")
    assert "embree" not in " ".join(dragon.values())
    assert dragon["smallest (B/tri)"] == "bvh-cpu (15)"
    assert cornell["primary rays · fastest"] == "kd-cpu[split=sah]"
    assert _margin(cornell["primary rays · against the next"]) == (3.0, "bvh-cpu")
    assert cornell["why (counters, camera rays)"].endswith("no less work per ray: each unit of work is "
                                                          "cheaper (node layout, packets, backend).")
    detail = md.split("### Every structure, per scene", 1)[1].split("\n### ", 1)[0]
    assert sum(1 for ln in detail.splitlines() if ln.startswith("| dragon |")) == 3
    rows = {ln.split("|")[3].strip(): ln for ln in detail.splitlines() if ln.startswith("| dragon |")}
    header = next(ln for ln in detail.splitlines() if ln.startswith("| scene |"))
    col = [c.strip() for c in header.split("|")].index("boxes/ray")
    assert rows["bvh-cpu"].split("|")[col].strip() == "16"
    assert rows["kd-cpu[split=sah]"].split("|")[col].strip() in ("", "–")  # a KD-tree tests no boxes
    chart = tmp_path / "out" / "charts" / "structures.png"
    assert chart.stat().st_size > 1000 and "charts/structures.png" in md


def test_shadow_speed_falls_back_only_where_traversal_is_end_to_end(tmp_path):
    """Rows from before the per-phase traversal columns: a numpy renderer's phase times are its
    traversal; a renderer with transfers has no shadow-ray traversal figure to show."""
    store = tmp_path / "store"
    rows = [_ok("run1", "Test CPU x2", "dragon", 1000, "oracle", {}, 1e-2, store, 1, role="reference"),
            _cell(store, "dragon", 1000, "kd-cpu", {}, 2, 2e-3, 1e-3, 20.0, 6.0,
                  traverse_intersect_s=None, traverse_occluded_s=None),
            _cell(store, "dragon", 1000, "opencl-kd", {}, 3, 4e-3, 2e-3, 20.0, 6.0,
                  traverse_intersect_s=None, traverse_occluded_s=None, transfer_s=1e-3)]
    md = _report(tmp_path, rows)
    lines = md.split("### Every structure, per scene", 1)[1].split("\n### ", 1)[0].splitlines()
    cells = {ln.split("|")[3].strip(): [c.strip() for c in ln.strip().strip("|").split("|")]
             for ln in lines if ln.startswith("| dragon |")}
    # columns: scene, triangles, structure, primary Mrays/s, shadow Mrays/s, ...
    assert cells["kd-cpu"][3:5] == [f"{PIXELS / 2e-3 / 1e6:.3g}", f"{SHADOW / 1e-3 / 1e6:.3g}"]
    assert cells["opencl-kd"][3:5] == ["–", "–"]


@pytest.mark.parametrize("only", ["one structure", "no counters"])
def test_no_structures_section_without_two_counting_structures_on_a_scene(tmp_path, only):
    store = tmp_path / "store"
    rows = [_ok("run1", "Test CPU x2", "dragon", 1000, "oracle", {}, 1e-2, store, 1, role="reference"),
            _cell(store, "dragon", 1000, "kd-cpu", {}, 2, 2e-3, 1e-3, 20.0, 6.0)]
    if only == "no counters":
        rows.append(_cell(store, "dragon", 1000, "bvh-cpu", {}, 3, 1e-3, 1e-3, None, None))
    md = _report(tmp_path, rows)
    assert "Acceleration structures: which wins where" not in md
    assert not (tmp_path / "out" / "charts" / "structures.png").exists()


def test_a_winner_without_samples_or_within_noise_is_undecided(tmp_path):
    """Stored medians alone (rows without per-round samples) or rounds whose ratios straddle 1
    cannot decide a winner: the table names the faster one and says it is undecided."""
    store = tmp_path / "store"
    noisy = [1e-3 * f for f in (0.6, 1.5, 0.7, 1.4, 0.8, 1.3)]
    rows = [_ok("run1", "Test CPU x2", "dragon", 1000, "oracle", {}, 1e-2, store, 1, role="reference"),
            _cell(store, "dragon", 1000, "kd-cpu", {}, 2, 1.0e-3, 1e-3, 20.0, 6.0,
                  traverse_intersect_samples_s=noisy),
            _cell(store, "dragon", 1000, "bvh-cpu", {}, 3, 1.1e-3, 2e-3, 16.0, 3.0,
                  traverse_intersect_samples_s=[1.1e-3] * 6, traverse_occluded_samples_s=None)]
    table = _md_table(_report(tmp_path, rows), "### Which structure wins on which scene, and why")
    assert table["dragon"]["primary rays · fastest"] == "kd-cpu (undecided)"
    assert table["dragon"]["shadow rays · fastest"] == "kd-cpu (undecided)"
    assert "medians only" in table["dragon"]["shadow rays · against the next"]


def test_noisy_cells_are_listed_in_the_report_with_why(tmp_path):
    store = tmp_path / "store"
    rows = [_ok("run1", "Test CPU x2", "dragon", 1000, "oracle", {}, 1e-2, store, 1, role="reference"),
            _cell(store, "dragon", 1000, "kd-cpu", {}, 2, 1.0e-3, 1e-3, 20.0, 6.0, noisy=True,
                  noise_reason="spread 54% > 25%; load 3.1 per core > 1.5", traverse_spread=0.54,
                  others_cpu_frac=0.8, repeats=9),
            _cell(store, "dragon", 1000, "bvh-cpu", {}, 3, 1.1e-3, 2e-3, 16.0, 3.0, noisy=False)]
    md = _report(tmp_path, rows)
    table = md.split("### Cells with noisy timings (1)", 1)[1].split("\n### ", 1)[0].split("\n## ", 1)[0]
    line = next(ln for ln in table.splitlines() if ln.startswith("| Test CPU x2 |"))
    assert "| kd-cpu | 9 | 54 % | 80 % | spread 54% > 25%; load 3.1 per core > 1.5 |" in line
    assert "bvh-cpu" not in table
