"""Tests for harness/run/hardcases.py: rows, closed-form columns and the printed table."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from harness.run import hardcases as hr
from harness import registry


def _need(*names):
    for n in names:
        if n not in registry.names() or not registry.probe(n).available:
            pytest.skip(f"{n} renderer not available")


def test_oracle_rows_are_exact_and_naive_leaks_on_shared_vertices():
    _need("oracle", "naive")
    df = hr.run_hardcases(["oracle", "naive"], cases=["edges_cube", "shadow_t5e3"], isolate=False)
    assert set(df["status"]) == {"ok"}
    o = df[df.renderer == "oracle"].set_index("case")
    assert (o[["leak", "false_hit", "closed_leak", "prim_mismatch"]] == 0).all().all()
    assert o.loc["edges_cube", "t_exact_rel_max"] < 1e-12
    # float32 Moller-Trumbore is not watertight: rays at exact shared vertices leak
    n = df[df.renderer == "naive"].set_index("case")
    assert n.loc["edges_cube", "closed_leak"] > 0
    assert n.loc["edges_cube", "leak"] == pytest.approx(n.loc["edges_cube", "closed_leak"])
    # case 7: at 5e3 the fixed epsilon is below the float32 spacing (acne), scale-aware is not
    s = o.loc["shadow_t5e3"]
    assert s["acne_epsilon"] > 0.1 and s["acne_scale_aware"] == 0.0
    table = hr.format_table(df)
    assert "edges_cube" in table and "naive" in table and "acne_epsilon" in table


def test_unavailable_renderer_gives_unavailable_rows(monkeypatch):
    from harness.contract import Availability

    monkeypatch.setattr(hr.registry, "probe", lambda name: Availability(False, "no device", "install one"))
    rows = hr.evaluate_renderer("naive", {}, ["flat"])
    assert rows[0]["status"] == "unavailable" and "no device" in rows[0]["error"]


def test_case_batch_is_a_copy():
    from scenes import hardcases as hc

    case = hc.get_case("flat")
    b = hr.case_batch(case)
    b.origins[0, 0] = 123.0
    assert case.rays.origins[0, 0] != 123.0
    assert np.array_equal(b.directions, case.rays.directions)


def test_cell_uses_the_hard_case_scene_and_rays(tmp_path):
    # The runner integration (harness/run/cell.py): generator "hardcase:NAME" -> the case's scene and
    # its own ray set instead of camera rays; an unknown case is a one-line UserError.
    from harness.run import cell
    from harness.errors import UserError
    from scenes import hardcases as hc

    spec = cell.CellSpec(cell_id="x", role="cell", renderer="oracle", params={},
                         scene={"name": "edges", "generator": "hardcase:edges_cube"},
                         scene_cache=str(tmp_path / "edges.pkl"), width=16, height=8)
    scene = cell.get_scene(spec)
    case = hc.get_case("edges_cube")
    assert scene.name == "edges" and np.array_equal(scene.faces, case.scene.faces)
    assert (scene.camera.width, scene.camera.height) == (16, 8)
    rays = cell.cell_rays(spec, scene)
    assert len(rays) == len(case.rays) and np.array_equal(rays.origins, case.rays.origins)
    assert rays.origins is not case.rays.origins
    plain = cell.cell_rays(cell.CellSpec(cell_id="y", role="cell", renderer="oracle", params={},
                                         scene={"name": "x", "generator": "cornell"}, scene_cache=""), scene)
    assert len(plain) == 16 * 8
    with pytest.raises(UserError, match="names no hard case"):
        cell.get_scene(dataclasses.replace(spec, scene={"name": "y", "generator": "hardcase:nope"},
                                           scene_cache=str(tmp_path / "y.pkl")))


def test_store_table_pivots_a_hardcases_store_case_by_renderer(tmp_path):
    from harness.store import results
    from harness.run.hardcases import store_table

    rows = [dict(scene="edges_cube", renderer="oracle", label="oracle", role="reference", status="ok",
                 cell_id="a", false_miss=0.0, false_hit=0.0, nan_count=0),
            dict(scene="edges_cube", renderer="naive", label="naive", role="cell", status="ok",
                 cell_id="b", false_miss=0.034, false_hit=0.0, nan_count=0),
            dict(scene="edges_cube", renderer="naive", label="naive-robust", role="cell", status="ok",
                 cell_id="c", false_miss=0.0, false_hit=0.0, nan_count=2),
            dict(scene="flat", renderer="naive", label="naive", role="cell", status="crashed", cell_id="d"),
            # a crack in a closed mesh: the ray reaches the far wall, no miss, but a leak
            dict(scene="edges_sphere", renderer="naive", label="naive", role="cell", status="ok",
                 cell_id="e", false_miss=0.0, leak=0.021, false_hit=0.0, nan_count=0)]
    results.append(tmp_path / "hc", rows)
    text = store_table(tmp_path / "hc")
    lines = {ln.split()[0]: ln.split()[1:] for ln in text.splitlines()[2:]}
    assert text.splitlines()[1].split()[1:] == ["naive", "naive-robust"]  # the reference is not a column
    assert lines["edges_cube"] == ["3.4%/0/0", "0/0/2"]
    assert lines["flat"][0] == "crashed"
    assert lines["edges_sphere"][0] == "2.1%/0/0"  # the leak column, where the row has one
