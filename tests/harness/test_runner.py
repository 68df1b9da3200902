"""The runner: matrix expansion, isolation of broken renderers, resume and Ctrl-C.

Every run here uses tiny scenes (cornell at 16x16, small blobs), the oracle as reference and the
misbehaving plugins of ``tests/harness/plugins.py``, so the whole file stays well under 90 s.
"""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from harness.run import config, runner
from harness import registry
from harness.store import results
from harness.errors import UserError

ROOT = Path(__file__).resolve().parents[2]
PLUGINS = {"crashes": "tests.harness.plugins:Crashes", "hangs": "tests.harness.plugins:Hangs",
           "raises": "tests.harness.plugins:Raises", "logs": "tests.harness.plugins:Logs",
           "hangs-later": "tests.harness.plugins:HangsLater", "clocked": "tests.harness.plugins:Clocked",
           "bimodal": "tests.harness.plugins:Bimodal"}


@pytest.fixture(autouse=True, scope="module")
def plugins():
    # Module scope: the registry caches probe results (a subprocess each) for the whole module.
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RAYBENCH_EXTRA_RENDERERS", "")
        # The cell subprocesses import tests.harness.plugins: the repo root must be importable there.
        mp.setenv("PYTHONPATH", str(ROOT))
        for name, target in PLUGINS.items():
            registry.register_extra(name, target)
        yield
        mp.delenv("RAYBENCH_EXTRA_RENDERERS")
    registry.entry_point_table.cache_clear()
    registry.probe.cache_clear()


def suite_dict(**over):
    d = {"suite": "t", "repeats": 2, "warmup": 1, "timeout_s": 300, "reference": "oracle",
         "scenes": [{"name": "c", "generator": "cornell"}],
         "rays": {"primary": {"width": 16, "height": 16}},
         "renderers": [{"name": "oracle"}]}
    d.update(over)
    return d


def plan_of(**over):
    return runner.expand(config.load_suite(suite_dict(**over)))


# --------------------------------------------------------------------------- expansion


def test_list_params_sweep_as_cartesian_product():
    plan = plan_of(renderers=[{"name": "oracle"},
                              {"name": "raises", "params": {"depth": [1, 2, 3], "message": ["a", "b"]}}])
    cells = [c for c in plan.cells if c.renderer == "raises"]
    assert len(cells) == 6
    assert {(c.params["depth"], c.params["message"]) for c in cells} == {
        (d, m) for d in (1, 2, 3) for m in ("a", "b")}
    assert cells[0].label == "raises[depth=1,message=a]"


def test_scalar_params_are_filled_with_defaults():
    (cell,) = [c for c in plan_of(renderers=[{"name": "raises", "params": {"depth": 4}}]).cells
               if c.renderer == "raises"]
    assert cell.params == {"depth": 4, "message": "broken on purpose"}
    assert cell.given == {"depth": 4}


def test_reference_runs_first_per_scene_and_is_added_when_not_listed():
    plan = plan_of(scenes=[{"name": "a", "generator": "cornell"}, {"name": "b", "generator": "tetra"}],
                   renderers=[{"name": "raises"}])
    assert [(c.scene.name, c.renderer, c.role) for c in plan.cells] == [
        ("a", "oracle", "reference"), ("a", "raises", "cell"),
        ("b", "oracle", "reference"), ("b", "raises", "cell")]


def test_listed_reference_is_moved_first_not_duplicated():
    plan = plan_of(renderers=[{"name": "raises"}, {"name": "oracle"}])
    assert [c.renderer for c in plan.cells] == ["oracle", "raises"]
    assert plan.cells[0].role == "reference"


def test_decimate_list_gives_one_scene_per_target_and_fallback_stands_in(tmp_path):
    suite = config.load_suite(suite_dict(scenes=[
        {"name": "dragon", "file": "absent.ply", "decimate": [100, 400],
         "fallback": {"generator": "blob", "seed": 3}}]), base_dir=tmp_path)
    plan = runner.expand(suite)
    assert [s.name for s in plan.scenes] == ["dragon-100", "dragon-400"]
    assert all(s.source == "fallback:blob" for s in plan.scenes)
    assert [s.build["triangles"] for s in plan.scenes] == [100, 400]
    assert "decimate" not in plan.scenes[0].build


def test_existing_file_is_used_and_decimated(tmp_path):
    (tmp_path / "m.ply").write_text("ply\n")
    suite = config.load_suite(suite_dict(scenes=[
        {"name": "m", "file": "m.ply", "decimate": 50, "fallback": {"generator": "blob"}}]), base_dir=tmp_path)
    (sp,) = runner.expand(suite).scenes
    assert sp.source == "file:m.ply" and sp.build["file"] == str((tmp_path / "m.ply").resolve())
    assert sp.build["decimate"] == 50 and sp.expected_triangles == 50


def test_max_triangles_marks_larger_scenes_skipped_in_list():
    plan = plan_of(scenes=[{"name": "small", "generator": "blob", "triangles": 200},
                           {"name": "big", "generator": "blob", "triangles": 5000}],
                   renderers=[{"name": "raises", "max_triangles": 1000}])
    listed = {(c["scene"], c["renderer"]): c["skip"] for c in runner.list_cells(plan)}
    assert listed == {("small", "oracle"): False, ("small", "raises"): False,
                      ("big", "oracle"): False, ("big", "raises"): True}


def test_cell_ids_are_stable_and_distinct():
    a = [c.cell_id for c in plan_of(renderers=[{"name": "raises", "params": {"depth": [1, 2]}}]).cells]
    b = [c.cell_id for c in plan_of(renderers=[{"name": "raises", "params": {"depth": [1, 2]}}]).cells]
    assert a == b and len(set(a)) == len(a)
    c = [c.cell_id for c in plan_of(rays={"primary": {"width": 8, "height": 8}},
                                    renderers=[{"name": "raises", "params": {"depth": [1, 2]}}]).cells]
    assert not set(a) & set(c)


def test_duplicate_cells_are_a_user_error():
    with pytest.raises(UserError, match="appears twice"):
        plan_of(renderers=[{"name": "raises"}, {"name": "raises"}])


# --------------------------------------------------------------------------- running


def by_label(rows):
    return {(r["scene"], r["label"]): r for r in rows}


def test_broken_renderers_leave_the_suite_running_and_the_store_consistent(tmp_path):
    suite = config.load_suite(suite_dict(
        timeout_s=300,
        scenes=[{"name": "c", "generator": "cornell"}, {"name": "b", "generator": "blob", "triangles": 300}],
        renderers=[{"name": "oracle"}, {"name": "raises", "params": {"message": "kaputt"}},
                   {"name": "crashes"}, {"name": "hangs", "max_triangles": 100, "timeout_s": 3}]))
    rows = runner.run(suite, output=tmp_path)
    got = {k: r["status"] for k, r in by_label(rows).items()}
    assert got == {("c", "oracle"): "ok", ("c", "raises[message=kaputt]"): "failed", ("c", "crashes"): "crashed",
                   ("c", "hangs"): "timeout",
                   ("b", "oracle"): "ok", ("b", "raises[message=kaputt]"): "failed", ("b", "crashes"): "crashed",
                   ("b", "hangs"): "skipped"}
    rows = by_label(rows)
    assert rows[("c", "raises[message=kaputt]")]["error"] == "RuntimeError: kaputt"
    assert "RuntimeError: kaputt" in rows[("c", "raises[message=kaputt]")]["stderr_tail"]
    assert "SIGABRT" in rows[("c", "crashes")]["error"]
    assert "timeout_s = 3 s" in rows[("c", "hangs")]["error"]

    df = results.load(tmp_path)
    assert len(df) == 8 and df["cell_id"].is_unique
    assert set(df["status"]) <= set(results.STATUSES)
    ok = df[df.status == "ok"]
    assert (ok.rays == 256).all() and (ok.hits > 0).all() and (ok.trace_s > 0).all()
    assert (ok.hit_mismatch == 0).all() and (ok.role == "reference").all()
    for rel in ok.image:
        assert (tmp_path / rel).exists()
    (run,) = results.load_runs(tmp_path).values()
    assert run["status"] == "finished" and run["counts"] == {"ok": 2, "failed": 2, "crashed": 2,
                                                           "timeout": 1, "skipped": 1}
    assert run["machine"]["cores"] >= 1 and run["suite_hash"] == runner.suite_hash(suite)


def test_cells_share_the_reference_shadow_rays(tmp_path):
    suite = config.load_suite(suite_dict(renderers=[{"name": "oracle"}, {"name": "oracle",
                                                                        "params": {"brute": True}}]))
    rows = runner.run(suite, output=tmp_path)
    ref, other = rows
    assert ref["role"] == "reference" and other["role"] == "cell"
    assert other["shadow_rays"] == ref["shadow_rays"] > 0 and other["occluded"] == ref["occluded"]
    assert other["hit_mismatch"] == 0 and other["occ_mismatch"] == 0 and other["notes"] == ""


def test_counters_are_stored_per_structure_boxes_where_it_tests_boxes(tmp_path):
    suite = config.load_suite(suite_dict(renderers=[{"name": "oracle"}, {"name": "bvh-cpu", "params": {"width": 4}},
                                                    {"name": "kd-cpu"}]))
    rows = {r["renderer"]: r for r in runner.run(suite, output=tmp_path)}
    bvh, kd = rows["bvh-cpu"], rows["kd-cpu"]
    assert bvh["status"] == kd["status"] == "ok"
    assert bvh["nodes_per_ray"] > 0 and bvh["boxes_per_ray"] == pytest.approx(4 * bvh["nodes_per_ray"])
    assert kd["nodes_per_ray"] > 0 and kd.get("boxes_per_ray") is None  # split planes, not boxes
    stored = results.load(tmp_path).set_index("renderer")
    assert stored.loc["bvh-cpu", "boxes_per_ray"] == pytest.approx(bvh["boxes_per_ray"])


def test_unavailable_reference_leaves_agreement_null_with_a_note(tmp_path):
    suite = config.load_suite(suite_dict(reference="crashes", renderers=[{"name": "oracle"}]))
    rows = by_label(runner.run(suite, output=tmp_path))
    assert rows[("c", "crashes")]["status"] == "crashed"
    oracle = rows[("c", "oracle")]
    assert oracle["status"] == "ok" and oracle.get("hit_mismatch") is None
    assert "no reference data" in oracle["notes"] and oracle["shadow_rays"] > 0


def test_resume_runs_only_the_missing_cells(tmp_path):
    suite = config.load_suite(suite_dict(scenes=[{"name": "c", "generator": "cornell"},
                                                 {"name": "t", "generator": "tetra", "triangles": 16}],
                                         renderers=[{"name": "oracle"}, {"name": "raises"}]))
    # A run killed after two cells leaves exactly what a filtered run leaves: rows appended cell by cell.
    first = runner.run(suite, output=tmp_path, only=lambda c: c.scene.name == "c")
    assert len(first) == 2
    second = runner.run(suite, output=tmp_path, resume=True)
    assert [(r["scene"], r["renderer"]) for r in second] == [("t", "oracle"), ("t", "raises")]
    df = results.load(tmp_path)
    assert len(df) == 4 and df["cell_id"].is_unique
    assert runner.run(suite, output=tmp_path, resume=True) == []


def _wait_for(predicate, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.1)
    return False


def test_ctrl_c_stops_cleanly_keeps_rows_and_resume_finishes(tmp_path):
    suite_path = tmp_path / "s.yaml"
    suite_path.write_text(textwrap.dedent("""\
        suite: kill
        repeats: 1
        warmup: 0
        timeout_s: 300
        rays: {primary: {width: 8, height: 8}}
        scenes: [{name: c, generator: cornell}]
        renderers: [{name: oracle}, {name: raises}, {name: hangs, timeout_s: 3}]
        """))
    store, pidfile = tmp_path / "store", tmp_path / "hang.pid"
    env = dict(os.environ, RAYBENCH_TEST_PIDFILE=str(pidfile))
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "run", str(suite_path), "-q", "-o", str(store)],
                            env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert _wait_for(pidfile.exists), "the hanging cell never started"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err
    child = int(pidfile.read_text())
    assert _wait_for(lambda: not os.path.exists(f"/proc/{child}")), "the cell in flight was not killed"
    df = results.load(store)
    assert list(df["renderer"]) == ["oracle", "raises"]  # the cell in flight is not recorded
    (run,) = results.load_runs(store).values()
    assert run["status"] == "interrupted"

    resumed = runner.run(config.load_suite(suite_path), output=store, resume=True)
    assert [(r["renderer"], r["status"]) for r in resumed] == [("hangs", "timeout")]
    df = results.load(store)
    assert len(df) == 3 and df["cell_id"].is_unique


def test_cli_list_and_show(tmp_path, capsys):
    from harness import cli

    suite_path = tmp_path / "s.yaml"
    suite_path.write_text(json.dumps(suite_dict(renderers=[{"name": "oracle"},
                                                           {"name": "raises", "params": {"depth": [1, 2]}}])))
    assert cli.main(["list", str(suite_path)]) == 0
    out = capsys.readouterr().out
    assert "3 cells" in out and "raises[depth=2]" in out
    # --strict: the failing cells are recorded, and the exit status says so.
    assert cli.main(["run", str(suite_path), "-q", "--strict", "-o", str(tmp_path / "store")]) == 1
    out = capsys.readouterr().out
    assert "[3/3]" in out and "2 failed, 1 ok" in out
    assert cli.main(["show", str(tmp_path / "store"), "--format", "csv", "--columns", "renderer,status"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines() == ["renderer,status", "oracle,ok", "raises,failed", "raises,failed"]
    assert cli.main(["show", str(tmp_path / "store"), "--format", "json"]) == 0
    assert len(json.loads(capsys.readouterr().out)) == 3
    assert cli.main(["show", str(tmp_path / "store")]) == 0
    assert "oracle" in capsys.readouterr().out
    assert cli.main(["show", str(tmp_path / "nowhere")]) == 2
    assert "no results store" in capsys.readouterr().err


def test_renderer_scenes_restricts_its_cells():
    plan = plan_of(scenes=[{"name": "a", "generator": "cornell"}, {"name": "d", "generator": "blob",
                                                                   "triangles": 100, "decimate": [50, 80]}],
                   renderers=[{"name": "raises", "scenes": ["d"]}])
    assert [(c.scene.name, c.renderer) for c in plan.cells] == [
        ("a", "oracle"), ("d-50", "oracle"), ("d-50", "raises"), ("d-80", "oracle"), ("d-80", "raises")]
    with pytest.raises(UserError, match=r"renderers\[0\].scenes\[0\]: no scene named 'x'"):
        plan_of(renderers=[{"name": "raises", "scenes": ["x"]}])


def test_scene_source_records_file_or_fallback(tmp_path):
    (tmp_path / "quad.obj").write_text("v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nf 1 2 3\nf 1 3 4\n")
    suite = config.load_suite(suite_dict(
        repeats=1, warmup=0,
        scenes=[{"name": "quad", "file": "quad.obj"},
                {"name": "gone", "file": "gone.ply", "fallback": {"generator": "blob", "triangles": 200}}]),
        base_dir=tmp_path)
    rows = runner.run(suite, output=tmp_path / "store")
    assert [(r["scene"], r["status"]) for r in rows] == [("quad", "ok"), ("gone", "ok")]
    df = results.load(tmp_path / "store")
    assert list(df.scene_source) == ["file:quad.obj", "fallback:blob"]
    assert df.triangles.tolist()[0] == 2 and abs(df.triangles.tolist()[1] - 200) <= 4


def test_file_triangles_means_decimation(tmp_path):
    (tmp_path / "m.ply").write_text("ply\n")
    suite = config.load_suite(suite_dict(scenes=[{"name": "m", "file": "m.ply", "triangles": 500}]),
                              base_dir=tmp_path)
    (sp,) = runner.expand(suite).scenes
    assert sp.name == "m" and sp.build["decimate"] == 500 and sp.expected_triangles == 500
    with pytest.raises(UserError, match="give 'triangles' or 'decimate', not both"):
        config.load_suite(suite_dict(scenes=[{"name": "m", "file": "m.ply", "triangles": 5, "decimate": [4]}]),
                          base_dir=tmp_path)


def test_notebook_api_returns_this_runs_cells_as_a_dataframe(tmp_path):
    from harness import api

    d = suite_dict(repeats=1, warmup=0, rays={"primary": {"width": 8, "height": 8}},
                   renderers=[{"name": "oracle"}, {"name": "raises"}])
    first = api.run_suite(d, output=tmp_path)
    assert list(first.renderer) == ["oracle", "raises"] and list(first.status) == ["ok", "failed"]
    again = api.run_suite(d, output=tmp_path, resume=True)
    assert len(again) == 0
    assert len(api.load_results(tmp_path)) == 2
    listed = api.expand_suite(d)
    assert list(listed.renderer) == ["oracle", "raises"]


def test_sigkill_of_the_runner_takes_the_cell_in_flight_with_it(tmp_path):
    suite_path = tmp_path / "s.yaml"
    suite_path.write_text(textwrap.dedent("""\
        suite: kill9
        repeats: 1
        warmup: 0
        rays: {primary: {width: 8, height: 8}}
        scenes: [{name: c, generator: cornell}]
        renderers: [{name: oracle}, {name: hangs}]
        """))
    store, pidfile = tmp_path / "store", tmp_path / "hang.pid"
    env = dict(os.environ, RAYBENCH_TEST_PIDFILE=str(pidfile))
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "run", str(suite_path), "-q", "-o", str(store)],
                            env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert _wait_for(pidfile.exists), "the hanging cell never started"
    finally:
        proc.kill()
        proc.wait()
    child = int(pidfile.read_text())
    assert _wait_for(lambda: not os.path.exists(f"/proc/{child}"), timeout=10), "orphaned cell still runs"
    df = results.load(store)
    assert list(df.renderer) == ["oracle"] and list(df.status) == ["ok"]


# --------------------------------------------------------------------------- measuring in rounds


def _call_order(tmp_path, measure):
    log = tmp_path / f"calls-{measure}.log"
    suite = config.load_suite(suite_dict(
        measure=measure, repeats=3, max_repeats=3, warmup=1, settle_s=0, round_warmup=0,
        renderers=[{"name": "oracle"}, {"name": "logs", "params": {"tag": "a"}},
                   {"name": "logs", "params": {"tag": "b"}}]))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RAYBENCH_TEST_CALLLOG", str(log))
        rows = runner.run(suite, output=tmp_path / measure)
    assert [r["status"] for r in rows] == ["ok"] * 3
    # Each worker: one warmup call at setup, then the timed repeats, then the render pass.
    tags = [line.split()[0] for line in log.read_text().splitlines()]
    return tags, rows


def test_rounds_interleave_the_repeats_of_a_scene(tmp_path):
    tags, rows = _call_order(tmp_path, "rounds")
    # setup a, setup b (warmup), three rounds a b, then each finish renders once.
    assert tags == ["a", "b", "a", "b", "a", "b", "a", "b", "a", "b"]
    for r in rows[1:]:
        assert r["measure"] == "rounds" and len(r["trace_samples_s"]) == 3
        # the hypervisor's share of CPU time over the cell's own timed calls (null off Linux, or
        # where calls this short spanned no clock tick)
        assert r["steal_frac"] is None or 0.0 <= r["steal_frac"] <= 1.0
        assert len(r["traverse_samples_s"]) == 3 and r["transfer_s"] == 0.0
        assert r["traverse_s"] == r["trace_s"] == r["traverse_wall_s"] and r["traverse_clock"] == "host"
        # numpy renderers: each phase's traversal is that phase's end-to-end time
        assert (r["traverse_intersect_s"], r["traverse_occluded_s"]) == (r["intersect_s"], r["occluded_s"])
        # the shared pipeline's shading: one sample at the start of each turn, pipeline_s their median
        assert len(r["pipeline_samples_s"]) == 3
        assert r["pipeline_s"] == pytest.approx(float(np.median(r["pipeline_samples_s"])))


def test_cells_measure_takes_one_cell_at_a_time(tmp_path):
    tags, rows = _call_order(tmp_path, "cells")
    assert tags == ["a"] * 5 + ["b"] * 5
    assert all(r["measure"] == "cells" for r in rows)


def test_a_noisy_cell_takes_extra_rounds_up_to_max_repeats(tmp_path):
    """Samples in two modes are noisy: the cell gets one more repeat a round up to the cap and
    is stored noisy with why; with max_repeats = repeats it keeps its planned repeats."""
    for cap, want in ((7, 7), (3, 3)):
        suite = config.load_suite(suite_dict(repeats=3, max_repeats=cap, warmup=0, settle_s=0, round_warmup=0,
                                             renderers=[{"name": "oracle"}, {"name": "bimodal"}]))
        row = next(r for r in runner.run(suite, output=tmp_path / str(cap)) if r["renderer"] == "bimodal")
        assert row["status"] == "ok" and row["repeats"] == want == len(row["traverse_samples_s"])
        assert row["noisy"] is True and "two modes" in row["noise_reason"]


def test_build_repeats_median_and_compile_share(tmp_path):
    suite = config.load_suite(suite_dict(build_repeats=4, renderers=[{"name": "oracle"}]))
    (row,) = runner.run(suite, output=tmp_path)
    builds = row["build_samples_s"]
    assert len(builds) == 4 and row["build_repeats"] == 4
    assert row["build_s"] == pytest.approx(sorted(builds[1:])[1])
    assert row["build_compile_s"] == pytest.approx(max(0.0, builds[0] - row["build_s"]))


def test_a_cell_that_hangs_mid_round_times_out_alone(tmp_path):
    suite = config.load_suite(suite_dict(
        repeats=4, max_repeats=4, warmup=1, settle_s=0,
        renderers=[{"name": "oracle"}, {"name": "hangs-later", "params": {"after": 2}, "timeout_s": 4},
                   {"name": "oracle", "params": {"brute": True}}]))
    rows = by_label(runner.run(suite, output=tmp_path))
    assert rows[("c", "hangs-later[after=2]")]["status"] == "timeout"
    assert "timeout_s = 4 s" in rows[("c", "hangs-later[after=2]")]["error"]
    other = rows[("c", "oracle[brute=True]")]
    assert other["status"] == "ok" and len(other["trace_samples_s"]) == 4
    df = results.load(tmp_path)
    assert len(df) == 3 and df["cell_id"].is_unique


@pytest.mark.slow
def test_cold_jit_cache_is_compile_not_build(tmp_path):
    # A fresh clone or CI runner has no numba cache: the first build compiles the KD builder.
    # That cost must land in build_compile_s, never in build_s. The cell's cache is this
    # process's numba cache without the KD builder's entries (renderers/_kdtree.py), so the
    # builder compiles from nothing while the traversal and shading kernels, which a cold
    # cache would also compile, load (or compile once) as in the other tests.
    import shutil

    import renderers

    cold = tmp_path / "numba-cache-without-the-kd-builder"
    real = Path(renderers.numba_cache_dir())
    if real.is_dir():
        shutil.copytree(real, cold, ignore=lambda folder, names: [n for n in names if n.startswith("_kdtree.")])
    suite = config.load_suite(suite_dict(
        reference=None, repeats=1, warmup=1, rays={"primary": {"width": 16, "height": 16}, "shadow": False},
        renderers=[{"name": "kd-cpu", "params": {"split": "median"}}]))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NUMBA_CACHE_DIR", str(cold))
        (row,) = runner.run(suite, output=tmp_path / "store")
    assert row["status"] == "ok", row.get("error")
    assert row["traverse_occluded_mrays_per_s"] is None and row["traverse_intersect_mrays_per_s"] > 0
    assert row["build_s"] < 0.5, row["build_samples_s"]
    assert row["build_compile_s"] > 1.0 and row["build_samples_s"][0] > 10 * row["build_s"]
    assert any(cold.rglob("_kdtree.*.nbi")), "numba wrote no KD builder cache there"


def test_cell_spec_is_a_typed_boundary():
    from harness.run.cell import CellSpec

    spec = CellSpec(cell_id="x", role="cell", renderer="oracle", params={}, scene={"name": "c"}, scene_cache="")
    assert CellSpec.from_dict(spec.as_dict()) == spec
    with pytest.raises(ValueError, match="cell spec: unknown key 'repeat'"):
        CellSpec.from_dict(dict(spec.as_dict(), repeat=3))


def test_ray_sets_are_cells_of_their_own_traced_by_every_renderer(tmp_path):
    """Each ray set: a reference cell first, then every renderer on the same rays, compared with
    the reference; no shadow rays or image; the camera-ray cells are as before."""
    suite = config.load_suite(suite_dict(
        repeats=1, warmup=0, build_repeats=1,
        scenes=[{"name": "t", "generator": "tetra", "triangles": 64}],
        rays={"primary": {"width": 8, "height": 8}, "sets": [{"kind": "edges", "count": 40, "seed": 1},
                                                             {"kind": "random", "count": 50, "seed": 1}]},
        renderers=[{"name": "oracle"}, {"name": "oracle", "params": {"brute": True}}]))
    plan = runner.expand(suite)
    assert [(c.ray_set_name, c.role) for c in plan.cells] == [
        ("primary", "reference"), ("primary", "cell"), ("edges", "reference"), ("edges", "cell"),
        ("random", "reference"), ("random", "cell")]
    assert [len(g) for g in runner.group_cells(plan.cells, suite)] == [1, 1, 1, 1, 1, 1]
    runner.run(suite, output=tmp_path)
    df = results.load(tmp_path)
    assert list(df["ray_set"]) == ["primary", "primary", "edges", "edges", "random", "random"]
    assert (df["status"] == "ok").all(), df["error"].tolist()
    sets = df[df["ray_set"] != "primary"]
    assert list(sets["rays"]) == [40, 40, 50, 50] and (sets["shadow_rays"] == 0).all()
    assert sets["image"].isna().all() and (sets["traverse_s"] > 0).all()
    assert (sets["n_rays"] == sets["rays"]).all() and (sets["hit_mismatch"] == 0).all()
    assert df.loc[df["ray_set"] == "primary", "image"].notna().all()
    assert len(list((tmp_path / "cache").glob("*/reference-oracle-*.npz"))) == 2


def test_a_device_clock_times_traverse_and_the_host_clock_stays_beside_it(tmp_path):
    suite = config.load_suite(suite_dict(max_repeats=2, renderers=[{"name": "oracle"}, {"name": "clocked"}]))  # two repeats: medians add up
    rows = runner.run(suite, output=tmp_path / "clocked")
    row = next(r for r in rows if r["renderer"] == "clocked")
    assert row["status"] == "ok" and row["traverse_clock"] == "device"
    # 1 ns per ray on the device clock; the host clock saw the 2 ms sleep of intersect_prepared
    n = row["rays"] + row["shadow_rays"]
    assert row["shadow_rays"] > 0 and row["traverse_s"] == pytest.approx(n * 1e-9)
    assert row["traverse_wall_s"] >= 0.002
    assert row["transfer_s"] == pytest.approx(row["trace_s"] - row["traverse_wall_s"])
    assert row["traverse_mrays_per_s"] == pytest.approx(n / (n * 1e-9) / 1e6)
    # the phases apart, on the same (device) clock
    assert row["traverse_intersect_s"] == pytest.approx(row["rays"] * 1e-9)
    assert row["traverse_occluded_s"] == pytest.approx(row["shadow_rays"] * 1e-9)
    # and their speeds: each phase's rays over its own time, 1 ns per ray either way
    assert row["traverse_intersect_mrays_per_s"] == pytest.approx(1e3)
    assert row["traverse_occluded_mrays_per_s"] == pytest.approx(1e3)
    stored = results.load(tmp_path / "clocked")
    assert set(stored["traverse_clock"].dropna()) == {"host", "device"}


def test_workers_get_fixed_malloc_thresholds_unless_the_user_set_them(monkeypatch):
    from harness.run import environment

    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_", raising=False)
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "12345")
    env = environment.child_env()
    assert env["MALLOC_MMAP_THRESHOLD_"] == environment.MALLOC_ENV["MALLOC_MMAP_THRESHOLD_"]
    assert env["MALLOC_TRIM_THRESHOLD_"] == "12345"


def test_the_cornell_box_count_is_known_before_it_is_built():
    # `raybench list` prints it, and max_triangles can skip before building
    cells = plan_of()
    assert {c.scene.expected_triangles for c in cells.cells} == {30}
