"""The hard cases in the store: closed-form and shadow-acne columns of their cells, and the
tables made from a store alone (harness.publish.hardcases)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from harness.run import hardcases as hr
from harness import registry


def _need(*names):
    for n in names:
        if n not in registry.names() or not registry.probe(n).available:
            pytest.skip(f"{n} renderer not available")


@pytest.fixture(scope="module")
def hardcase_store(tmp_path_factory):
    """oracle (the reference) and naive on two cases, through the runner as configs/hardcases.yaml runs."""
    _need("oracle", "naive")
    from harness.run import config, runner

    store = tmp_path_factory.mktemp("hc") / "store"
    suite = config.load_suite({"suite": "hardcases", "repeats": 1, "warmup": 0, "reference": "oracle",
                               "tolerance": "none", "rays": {"primary": {"width": 16, "height": 16}},
                               "scenes": [{"name": "edges_cube", "generator": "hardcase:edges_cube"},
                                          {"name": "shadow_t5e3", "generator": "hardcase:shadow_t5e3"}],
                               "renderers": [{"name": "oracle"}, {"name": "naive"}]})
    runner.run(suite, store)
    return store


def test_cells_store_the_closed_form_and_acne_columns(hardcase_store):
    from harness.store import results

    df = results.load(hardcase_store)
    assert set(df["status"]) == {"ok"}
    o = df[df.renderer == "oracle"].set_index("scene")
    assert o.loc["edges_cube", "closed_leak"] == 0 and o.loc["edges_cube", "t_exact_rel_max"] < 1e-12
    # float32 Moller-Trumbore is not watertight: rays at exact shared vertices leak
    n = df[df.renderer == "naive"].set_index("scene")
    assert n.loc["edges_cube", "closed_leak"] > 0
    assert n.loc["edges_cube", "leak"] == pytest.approx(n.loc["edges_cube", "closed_leak"])
    # case 7: at 5e3 the fixed epsilon is below the float32 spacing (acne), scale-aware is not
    s = o.loc["shadow_t5e3"]
    assert s["acne_epsilon"] > 0.1 and s["acne_scale_aware"] == 0.0 and s["shadow_rays_epsilon"] > 0
    assert pd.isna(o.loc["edges_cube", "acne_epsilon"])  # no shadow case, no acne columns


def test_the_report_tables_come_from_the_store_alone(hardcase_store, capsys):
    from harness import hardcases_report

    assert hardcases_report.main(["--store", str(hardcase_store)]) == 0
    text = capsys.readouterr().out
    assert "closed-form leak rate" in text and "acne_epsilon" in text and "edges_cube" in text
    assert hardcases_report.main(["--store", str(hardcase_store.parent / "nowhere")]) == 2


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
    from harness.publish.hardcases import store_table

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
