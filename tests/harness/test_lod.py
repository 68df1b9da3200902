"""Levels of detail: the ``lod`` key, its scenes, its comparison with the full mesh, the report.

Meshes are small (an icosphere file, a 3,000-triangle blob) and images 24x24, so the one
suite run here takes seconds.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from harness.analyze import metrics
from harness.errors import UserError
from harness.publish import lod, report
from harness.run import config, runner
from harness.store import results
from scenes import library


def suite_dict(**over):
    d = {"suite": "t", "repeats": 1, "warmup": 0, "build_repeats": 1, "timeout_s": 300, "reference": "oracle",
         "scenes": [{"name": "b", "generator": "blob", "triangles": 3000, "seed": 3, "lod": [1.0, 0.5, 0.1]}],
         "rays": {"primary": {"width": 24, "height": 24}, "shadow": False},
         "renderers": [{"name": "oracle"}, {"name": "kd-cpu", "params": {"packets": False}}]}
    d.update(over)
    return d


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize("levels, match", [
    ([1.0, 0.0], r"scenes\[0\]\.lod: expected fractions of the scene's triangles, 0 < f ≤ 1, got 0\.0"),
    ([1.5], r"scenes\[0\]\.lod: expected fractions .* got 1\.5"),
    ([-0.25], r"got -0\.25"),
    ([], r"scenes\[0\]\.lod: expected at least one level"),
    ([0.5, 0.5], r"level 0\.5 is listed twice"),
])
def test_lod_fractions_outside_0_1_are_one_line_errors(levels, match):
    with pytest.raises(UserError, match=match) as err:
        config.load_suite(suite_dict(scenes=[{"name": "b", "generator": "blob", "lod": levels}]))
    assert "\n" not in str(err.value)


def test_lod_with_decimate_or_a_file_triangle_target_is_an_error(tmp_path):
    with pytest.raises(UserError, match=r"'lod' and 'decimate' both decimate the scene; give one of them"):
        config.load_suite(suite_dict(scenes=[{"name": "b", "generator": "blob", "lod": [0.5],
                                              "decimate": [100]}]))
    trimesh.creation.icosphere(3).export(tmp_path / "m.ply")
    with pytest.raises(UserError, match=r"'lod' and 'triangles' both decimate"):
        config.load_suite(suite_dict(scenes=[{"name": "m", "file": "m.ply", "triangles": 100, "lod": [0.5]}]),
                          base_dir=tmp_path)
    with pytest.raises(UserError, match=r"'lod' and a decimation target both decimate"):
        library.build_scene(file="m.ply", base_dir=tmp_path, decimate=100, lod=0.5)
    with pytest.raises(UserError, match=r"lod: expected a fraction .* got 2"):
        library.build_scene(file="m.ply", base_dir=tmp_path, lod=2)


def test_lod_flip_budget_must_be_a_fraction():
    assert config.load_suite(suite_dict()).lod_flip_budget == 0.05
    with pytest.raises(UserError, match=r"lod_flip_budget: expected a number > 0, got 0"):
        config.load_suite(suite_dict(lod_flip_budget=0))


# --------------------------------------------------------------------------- scenes


def test_levels_expand_full_first_with_names_fractions_and_one_full_key():
    plan = runner.expand(config.load_suite(suite_dict(
        scenes=[{"name": "b", "generator": "blob", "triangles": 3000, "lod": [0.1, 0.5]}])))
    scenes = {sp.name: sp for sp in plan.scenes}
    assert [sp.name for sp in plan.scenes] == ["b", "b@lod0.5", "b@lod0.1"]  # 1.0 added, finest first
    assert [sp.lod for sp in plan.scenes] == [1.0, 0.5, 0.1]
    assert {sp.lod_of for sp in plan.scenes} == {"b"}
    assert {sp.lod_full_key for sp in plan.scenes} == {scenes["b"].key}
    assert len({sp.key for sp in plan.scenes}) == 3
    assert "lod" not in scenes["b"].build and scenes["b@lod0.1"].build["lod"] == 0.1
    assert scenes["b@lod0.1"].expected_triangles == 300
    # Every level's reference first, then each renderer across the levels, measured together in
    # rounds: the level-to-full ratios of one renderer are the ones that must share the drift.
    assert [(c.scene.name, c.renderer) for c in plan.cells] == [
        ("b", "oracle"), ("b@lod0.5", "oracle"), ("b@lod0.1", "oracle"),
        ("b", "kd-cpu"), ("b@lod0.5", "kd-cpu"), ("b@lod0.1", "kd-cpu")]
    assert [c.role for c in plan.cells[:3]] == ["reference"] * 3
    groups = runner.group_cells(plan.cells, plan.suite)
    assert [[c.scene.name for c in g] for g in groups] == [["b"], ["b@lod0.5"], ["b@lod0.1"],
                                                           ["b", "b@lod0.5", "b@lod0.1"]]


def _same_view(a, b) -> bool:
    """Camera, lights and ambient equal field by field (their arrays compare exactly)."""
    import dataclasses

    def flat(x):
        return [np.asarray(getattr(x, f.name)).tolist() for f in dataclasses.fields(x)]

    return (flat(a.camera) == flat(b.camera) and [flat(lt) for lt in a.lights] == [flat(lt) for lt in b.lights]
            and np.array_equal(a.ambient, b.ambient))


def test_level_scenes_have_their_fraction_of_triangles_and_the_full_mesh_camera(tmp_path):
    trimesh.creation.icosphere(4).export(tmp_path / "ball.ply")  # 5120 triangles
    full = library.build_scene(file="ball.ply", base_dir=tmp_path, width=32, height=24)
    for f in (0.5, 0.25, 0.1):
        level = library.build_scene(name="ball", file="ball.ply", base_dir=tmp_path, width=32, height=24, lod=f)
        assert abs(level.n_triangles - f * full.n_triangles) <= 0.02 * f * full.n_triangles
        assert _same_view(level, full)
        assert level.name == "ball"
    assert library.build_scene(file="ball.ply", base_dir=tmp_path, lod=1.0).n_triangles == full.n_triangles


# --------------------------------------------------------------------------- running


@pytest.fixture(scope="module")
def lod_store(tmp_path_factory):
    store = tmp_path_factory.mktemp("lod") / "store"
    suite = config.load_suite(suite_dict())
    rows = runner.run(suite, output=store)
    assert {r["status"] for r in rows} == {"ok"}, [r["error"] for r in rows]
    return store, results.load(store)


def _image(store: Path, row) -> np.ndarray:
    return np.load(store / Path(row["image"]).with_suffix(".npy"))


def test_levels_are_stored_with_their_fraction_and_triangle_counts(lod_store):
    _, df = lod_store
    assert set(df["scene"]) == {"b", "b@lod0.5", "b@lod0.1"}
    assert set(df["lod_of"]) == {"b"}
    tri = df.groupby("lod")["triangles"].first()
    full = tri[1.0]
    for f in (0.5, 0.1):
        assert abs(tri[f] - f * full) <= 0.02 * f * full


def test_every_level_is_compared_with_the_full_mesh_reference_image(lod_store):
    store, df = lod_store
    full_ref = df[(df["lod"] == 1.0) & (df["role"] == "reference")].iloc[0]
    full_img = _image(store, full_ref)
    for _, r in df.iterrows():
        expect, _ = metrics.image_agreement(full_img, _image(store, r))
        assert r["lod_flip_mean"] == pytest.approx(expect["flip_mean"], abs=1e-6)
        assert r["lod_psnr"] == pytest.approx(expect["psnr"], rel=1e-6)
    coarse = df[(df["lod"] == 0.1) & (df["renderer"] == "kd-cpu")].iloc[0]
    # Its own level's reference is another image: the ordinary columns check the renderer only.
    assert coarse["flip_mean"] < coarse["lod_flip_mean"]
    assert coarse["lod_flip_mean"] > 0


def test_report_has_the_lod_tables(lod_store, tmp_path):
    store, df = lod_store
    report.build_report([store], tmp_path / "out")
    md = (tmp_path / "out" / "README.md").read_text()
    assert "## Levels of detail" in md
    assert "### Coarsest level of detail within the FLIP budget" in md
    assert "### Levels of detail: b" in md
    assert "lod-choice" in (tmp_path / "out" / "index.html").read_text()


# --------------------------------------------------------------------------- the choice


def _synthetic_store(root: Path, flips: dict[float, dict[str, float]], budget: float | None) -> Path:
    rows = []
    for f, per in flips.items():
        for renderer, flip in per.items():
            scene = "d" if f == 1.0 else f"d@lod{f:g}"
            rows.append({"suite": "s", "scene": scene, "renderer": renderer, "params": "{}", "status": "ok",
                         "run_id": "r1", "machine": "M", "role": "reference" if renderer == "oracle" else "cell",
                         "cell_id": f"{scene}|{renderer}", "width": 8, "height": 8, "rays": 64,
                         "triangles": int(1000 * f), "lod": f, "lod_of": "d", "lod_flip_mean": flip,
                         "lod_psnr": 40.0, "build_s": f * 2.0, "accel_bytes": int(f * 4000),
                         "traverse_s": 0.01 + f * 0.01})
    results.append(root, rows)
    conf = {} if budget is None else {"suite_config": {"lod_flip_budget": budget}}
    results.write_run(root, "r1", {"label": "M", **conf})
    return root


def _choice(root: Path):
    df, runs = report.load_store(root)
    df, machines, _ = report.prepare([df], runs)
    return df, runs, machines


FLIPS = {1.0: {"oracle": 0.0, "kd-cpu": 0.0}, 0.5: {"oracle": 0.01, "kd-cpu": 0.02},
         0.25: {"oracle": 0.03, "kd-cpu": 0.06}, 0.1: {"oracle": 0.08, "kd-cpu": 0.09}}


@pytest.mark.parametrize("budget, chosen", [(0.05, 0.5), (0.07, 0.25), (0.5, 0.1), (0.001, 1.0)])
def test_budget_picks_the_coarsest_level_whose_worst_renderer_is_within(tmp_path, budget, chosen):
    df, runs, _ = _choice(_synthetic_store(tmp_path / "s", FLIPS, budget))
    assert lod.flip_budget(runs, df["run_id"]) == budget
    assert lod.choose_level(df, budget) == chosen


def test_budget_defaults_to_005_and_savings_are_level_over_full(tmp_path):
    df, runs, machines = _choice(_synthetic_store(tmp_path / "s", FLIPS, None))
    assert lod.flip_budget(runs, df["run_id"]) == lod.DEFAULT_FLIP_BUDGET == 0.05
    (saved,) = lod.savings(df, 0.5)  # the reference renderer is not a structure the suite compares
    assert saved["variant"] == "kd-cpu"
    assert saved["build_s_ratio"] == pytest.approx(0.5)
    assert saved["accel_bytes_ratio"] == pytest.approx(0.5)
    assert saved["traverse_s_ratio"] == pytest.approx(0.015 / 0.02)
    from harness.publish.tables import Footnotes, md_table

    choice, *levels = lod.lod_tables(df, machines, runs, Footnotes())
    text = md_table(choice)
    assert "| d | 0.05 | 0.5 | 500 of 1,000 | 0.02 | kd-cpu | 0.5× | 0.5× | 0.75× |" in text
    assert len(levels) == 1 and "chosen (worst 0.02)" in md_table(levels[0])


def test_no_level_within_budget_says_so(tmp_path):
    flips = {1.0: {"kd-cpu": float("nan")}, 0.5: {"kd-cpu": 0.2}}
    df, runs, machines = _choice(_synthetic_store(tmp_path / "s", flips, 0.05))
    assert lod.choose_level(df, 0.05) is None
    df2, runs2, machines2 = _choice(_synthetic_store(tmp_path / "t", FLIPS, 0.5))
    from harness.publish.tables import Footnotes as F, md_table as md

    assert "| 0.1 (the coarsest listed) |" in md(lod.lod_tables(df2, machines2, runs2, F())[0])
    from harness.publish.tables import Footnotes, md_table

    assert "none within budget" in md_table(lod.lod_tables(df, machines, runs, Footnotes())[0])


def test_stores_without_levels_get_no_lod_section(tmp_path):
    results.append(tmp_path / "s", [{"suite": "s", "scene": "c", "renderer": "oracle", "params": "{}",
                                     "status": "ok", "run_id": "r1", "cell_id": "x", "width": 8, "height": 8}])
    df, runs, machines = _choice(tmp_path / "s")
    from harness.publish.tables import Footnotes

    assert lod.lod_tables(df, machines, runs, Footnotes()) == []
    assert df["lod"].isna().all()  # an older or plain store reads with the column, null


def test_run_of_one_level_also_runs_the_full_mesh_reference(tmp_path):
    import yaml

    from harness.cli import main as cli_main

    (tmp_path / "s.yaml").write_text(yaml.safe_dump(suite_dict(renderers=[{"name": "oracle"}])))
    assert cli_main(["run", str(tmp_path / "s.yaml"), "-o", str(tmp_path / "store"), "-q",
                     "--scene", "b@lod0.1"]) == 0
    df = results.load(tmp_path / "store")
    assert sorted(df["scene"]) == ["b", "b@lod0.1"]
    assert df.loc[df["scene"] == "b@lod0.1", "lod_flip_mean"].notna().all()
