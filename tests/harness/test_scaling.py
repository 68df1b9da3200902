"""Tests of harness/publish/scaling.py (the report's scaling section) on a small synthetic store
written through harness.store.results, whose figures follow known power laws of N."""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib.pyplot as plt
import pytest

from harness.publish import report, scaling
from harness.store import results

SIZES = (1_000, 10_000, 100_000, 1_000_000)
RAYS, SHADOW = 4096, 2048
RAPL_REASON = "no RAPL counters (/sys/class/powercap is absent) — run on bare metal with intel_rapl loaded"


def _row(scene, n, renderer, status="ok", **values):
    row = {"suite": "scale-test", "scene": scene, "triangles": n, "renderer": renderer, "params": "{}",
           "status": status, "run_id": "run1", "machine": "Test CPU x2", "device": "cpu", "role": "cell",
           "cell_id": f"{scene}|{renderer}", "width": 64, "height": 64, "rays": RAYS, "shadow_rays": SHADOW,
           "error": values.pop("error", "")}
    row.update(values)
    return row


def _cells():
    rows = []
    for n in SIZES:
        scene = f"blob-{n}"
        k = n / 1_000
        rows.append(_row(scene, n, "bvh-cpu", build_s=1e-6 * n, trace_s=1e-3 * k ** 0.3,
                         traverse_clock="host",
                         traverse_intersect_s=RAYS * 2e-9 * k ** 0.3, traverse_occluded_s=SHADOW * 1e-9 * k ** 0.2,
                         accel_bytes=32 * n, peak_rss_scene_bytes=50_000_000 + 100 * n,
                         peak_rss_build_bytes=60_000_000 + 150 * n, peak_rss_bytes=80_000_000 + 200 * n,
                         scene_made=True, energy_reason=RAPL_REASON))
        # The same structure timed by the device's clock at the two small sizes and by the host's
        # at the two large ones: each clock has its own power law, and one fit over all four
        # points would give neither slope.
        device = n <= 10_000
        rows.append(_row(scene, n, "opencl-bvh", build_s=2e-6 * n, trace_s=1e-4,
                         traverse_clock="device" if device else "host",
                         traverse_intersect_s=RAYS * (1e-10 * k ** 0.1 if device else 1e-8 * k ** 0.5),
                         traverse_occluded_s=SHADOW * 1e-10 * k ** 0.1,
                         accel_bytes=40 * n, peak_rss_scene_bytes=50_000_000, peak_rss_build_bytes=70_000_000,
                         peak_rss_bytes=90_000_000, scene_made=False,
                         energy_j=(RAYS + SHADOW) / (1e6 * k ** -0.5), rays_per_joule=1e6 * k ** -0.5,
                         power_w=100.0, idle_power_w=30.0, energy_calls=10, energy_source="nvml:Test GPU"))
        rows.append(_row(scene, n, "mitsuba", build_s=5e-7 * n, trace_s=1e-4, traverse_clock="device",
                         traverse_intersect_s=RAYS * 1e-10, traverse_occluded_s=SHADOW * 1e-10,
                         peak_rss_bytes=100_000_000, scene_made=False, energy_reason=RAPL_REASON))
    rows.append(_row("blob-1000000", 1_000_000, "kd-cpu", status="skipped",
                     error="skipped: 1000000 triangles > max_triangles 100000 for this renderer"))
    return rows


@pytest.fixture(scope="module")
def scale_md(tmp_path_factory):
    base = tmp_path_factory.mktemp("scaling")
    store = base / "store"
    results.append(store, _cells())
    results.write_run(store, "run1", {"label": "Test CPU x2", "cpu_model": "Test CPU", "cores": 2,
                                      "suite": "scale-test"})
    report.build_report([store], base / "out")
    return (base / "out" / "README.md").read_text(encoding="utf-8"), base / "out"


def _table(md: str, heading: str) -> list[dict[str, str]]:
    """The rows of the first Markdown table after ``heading``, as {column header: cell}."""
    lines = [ln for ln in md.split(heading, 1)[1].split("\n### ", 1)[0].splitlines() if ln.startswith("|")]
    cells = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in lines]
    return [dict(zip(cells[0], row)) for row in cells[2:]]


def _one(rows: list[dict], **match) -> dict:
    hits = [r for r in rows if all(r.get(k) == v for k, v in match.items())]
    assert len(hits) == 1, (match, rows)
    return hits[0]


def test_scale_table_divides_bytes_by_triangles_and_marks_the_cell_that_made_the_scene(scale_md):
    md, _ = scale_md
    rows = _table(md, "### Scale table")
    big = _one(rows, scene="blob-1000000", structure="bvh-cpu")
    assert big["bytes per triangle · structure"] == "32"
    assert big["bytes per triangle · peak RSS: scene"] == "150 (made)"  # (5e7 + 1e8) / 1e6
    assert big["bytes per triangle · peak RSS: build"] == "210"
    assert big["bytes per triangle · peak RSS: end"] == "280"
    assert big["build · s"] == "1"
    gpu = _one(rows, scene="blob-1000", structure="opencl-bvh")
    assert gpu["bytes per triangle · peak RSS: scene"] == "50,000"  # read from the cache: no mark
    # camera Mrays/s = rays / traverse_intersect_s / 1e6, on the clock beside it
    assert gpu["traversal Mrays/s · camera"] == "10,000" and gpu["traversal Mrays/s · clock"] == "device"
    assert _one(rows, scene="blob-1000000", structure="opencl-bvh")["traversal Mrays/s · clock"] == "host"


def test_unknown_structure_bytes_and_unmeasured_energy_show_a_dash_with_the_reason(scale_md):
    md, _ = scale_md
    rows = _table(md, "### Scale table")
    mitsuba = _one(rows, scene="blob-10000", structure="mitsuba")
    assert mitsuba["bytes per triangle · structure"] == "–"  # accel_bytes null: unknown, never 0
    assert mitsuba["bytes per triangle · peak RSS: end"] == "10,000"
    assert mitsuba["energy · rays/J"].startswith("– [") and mitsuba["energy · W"] == "–"
    note = mitsuba["energy · rays/J"].split("[", 1)[1].rstrip("]")
    assert f"{note}. energy not measured: {RAPL_REASON}" in md
    measured = _one(rows, scene="blob-10000", structure="opencl-bvh")
    assert measured["energy · rays/J"] == "316,228" and measured["energy · W"] == "100"
    assert measured["energy · idle W"] == "30" and measured["energy · counter"] == "nvml:Test GPU"


def test_a_cell_that_did_not_run_keeps_its_row_with_its_status(scale_md):
    md, _ = scale_md
    kd = _one(_table(md, "### Scale table"), scene="blob-1000000", structure="kd-cpu")
    assert kd["build · s"].startswith("skipped")


def test_known_power_laws_give_their_slopes(scale_md):
    md, _ = scale_md
    trav = _table(md, "### Fitted slopes: traversal time per ray")
    assert _one(trav, quantity="camera rays: traversal ns per ray", structure="bvh-cpu")["slope"] == "0.30"
    assert _one(trav, quantity="shadow rays: traversal ns per ray", structure="bvh-cpu")["slope"] == "0.20"
    mem = _table(md, "### Fitted slopes: bytes per triangle")
    assert _one(mem, quantity="structure bytes per triangle", structure="bvh-cpu")["slope"] == "0.00"
    # a constant peak RSS spread over N triangles: bytes per triangle fall as N^-1
    assert _one(mem, quantity="peak RSS per triangle: end of the cell", structure="mitsuba")["slope"] == "-1.00"
    assert not [r for r in mem if r["quantity"] == "structure bytes per triangle" and r["structure"] == "mitsuba"]
    energy = _one(_table(md, "### Fitted slopes: rays per joule"), structure="opencl-bvh")
    assert energy["slope"] == "-0.50" and energy["counter"] == "nvml:Test GPU" and energy["points"] == "4"


def test_device_and_host_points_never_share_a_fit(scale_md):
    md, _ = scale_md
    camera = [r for r in _table(md, "### Fitted slopes: traversal time per ray")
              if r["quantity"] == "camera rays: traversal ns per ray" and r["structure"] == "opencl-bvh"]
    by_clock = {r["clock"]: r for r in camera}
    assert set(by_clock) == {"device", "host"}
    assert by_clock["device"]["slope"] == "0.10" and by_clock["device"]["triangles"] == "1,000 – 10,000"
    assert by_clock["host"]["slope"] == "0.50" and by_clock["host"]["triangles"] == "100,000 – 1,000,000"
    assert all(r["points"] == "2" for r in camera)


def test_the_section_draws_its_charts_and_keeps_the_trace_and_build_slopes(scale_md):
    md, out = scale_md
    for name in ("scaling_traverse", "scaling_memory", "scaling_energy", "time_vs_triangles", "build_vs_triangles"):
        assert (out / "charts" / f"{name}.png").exists(), name
    assert _one(_table(md, "### Fitted slopes: build time"), renderer="bvh-cpu")["slope"] == "1.00"
    assert "### Fitted slopes: trace time per ray" in md
    assert "Scenes stored from 1,000 to 1,000,000 triangles" in md


def test_fits_group_by_the_basis_column():
    import pandas as pd

    d = pd.DataFrame({"variant": ["a"] * 4, "machine_label": ["m"] * 4, "triangles": [1e3, 1e4, 1e5, 1e6],
                      "rays_per_joule": [1e6, 1e6, 1e3, 1e3],
                      "energy_source": ["nvml:g", "nvml:g", "rapl:p", "rapl:p"]})
    fits = scaling.fits(d, scaling.ENERGY)
    assert [(f["basis"], round(f["slope"], 6), f["points"]) for f in fits] == [("nvml:g", 0.0, 2), ("rapl:p", 0.0, 2)]


@pytest.mark.parametrize("lo, hi", [(1.3, 1.7), (120_000, 180_000), (0.004, 0.006), (3.0, 4_000.0)])
def test_every_log_axis_keeps_tick_labels(lo, hi):
    fig, ax = plt.subplots()
    ax.scatter([1e3, 1e6], [lo, hi])
    scaling.compact_log_axes(ax, "x", "y")
    scaling.widen_to_labels(ax, "y", lo, hi)
    scaling.widen_to_labels(ax, "x", 1e3, 1e6)
    fig.canvas.draw()
    for axis in (ax.xaxis, ax.yaxis):
        lo_v, hi_v = sorted(axis.get_view_interval())
        labelled = [t.get_loc() for t in axis.get_major_ticks() + axis.get_minor_ticks()
                    if t.label1.get_text() and lo_v * (1 - 1e-9) <= t.get_loc() <= hi_v * (1 + 1e-9)]
        assert len(labelled) >= 2, (axis.axis_name, lo_v, hi_v)
        if hi_v / lo_v <= 100:  # within two decades the limits themselves are labelled ticks
            assert min(labelled) == pytest.approx(lo_v) and max(labelled) == pytest.approx(hi_v)
    plt.close(fig)


def test_nice_limits_and_compact_labels():
    assert scaling.nice_down(0.77) == 0.5 and scaling.nice_down(1000) == 1000
    assert scaling.nice_up(1.3e8) == 2e8 and scaling.nice_up(1000) == 1000 and scaling.nice_up(6) == 10
    assert [scaling.compact(v) for v in (500, 2_000, 1e7, 2e9)] == ["500", "2k", "10M", "2G"]
    assert scaling.slope_text(-0.001) == "0.00" and scaling.slope_text(-0.5) == "-0.50"


def test_store_without_the_scale_columns_still_reports_its_scaling(tmp_path):
    store = tmp_path / "old"
    rows = [_row(f"blob-{n}", n, "naive", build_s=1e-6 * n, trace_s=1e-7 * n) for n in SIZES[:2]]
    results.append(store, rows)
    results.write_run(store, "run1", {"label": "Test CPU x2", "cpu_model": "Test CPU", "cores": 2})
    report.build_report([store], tmp_path / "out")
    md = (tmp_path / "out" / "README.md").read_text(encoding="utf-8")
    row = _one(_table(md, "### Scale table"), scene="blob-1000", structure="naive")
    assert row["traversal Mrays/s · camera"] == "–" and row["energy · rays/J"] == "–"
    assert "### Fitted slopes: traversal time per ray" not in md
    assert "Skipped: no ok cell has traverse_intersect_s" in md
    assert json.loads(Path(tmp_path / "out" / report.MANIFEST).read_text())["files"]
