"""The gate end to end: a paired run catches a 1.5x slowdown, the deterministic gate catches a
dropped triangle, the base worktree is made and removed, and a planted step in a history is
found at the right commit.

The paired runs use the test-only ``busy`` renderer (tests/harness/gate_plugins.py: kd-cpu with
a work factor and an optional dropped triangle) on one small scene, one thread per worker, so
each stays around half a minute on a shared 2-core machine.
"""
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from harness import registry
from harness.analyze import baseline as bl
from harness.analyze import gate
from harness.cli import gate as cli_gate
from harness.errors import UserError
from harness.run import config, paired, runner
from harness.store import results

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True, scope="module")
def plugins():
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RAYBENCH_EXTRA_RENDERERS", "")
        mp.setenv("PYTHONPATH", str(ROOT))
        registry.register_extra("busy", "tests.harness.gate_plugins:Busy")
        yield
        mp.delenv("RAYBENCH_EXTRA_RENDERERS")
    registry.entry_point_table.cache_clear()
    registry.probe.cache_clear()


def _suite(**over):
    d = {"suite": "g", "repeats": 24, "warmup": 1, "build_repeats": 4, "settle_s": 0.05, "timeout_s": 300,
         "reference": "embree", "scenes": [{"name": "blob", "generator": "blob", "triangles": 20000, "seed": 1}],
         "rays": {"primary": {"width": 128, "height": 128}},
         "renderers": [{"name": "embree"}, {"name": "busy"}]}
    d.update(over)
    return config.load_suite(d)


def test_paired_gate_fails_a_1_5x_slower_traversal(tmp_path):
    base = paired.Side("base", ROOT, "A", threads=1)
    head = paired.Side("head", ROOT, "B", params={"busy": {"work": 1.5}}, threads=1)
    out = cli_gate.paired_gate(_suite(), base, head, tmp_path)
    assert not out.passed
    m = out.metrics[out.metrics["kind"] == "timing"].set_index("metric")
    assert m.loc["traverse_s", "verdict"] == "worse"
    assert m.loc["traverse_s", "ratio"] > 1.2
    assert m.loc["traverse_s", "p"] < 0.01
    # build_s is gated on its own samples: the slowdown is in traversal only.
    assert m.loc["build_s", "verdict"] != "worse"
    # The flagged cell was re-run once before failing.
    assert out.first_flagged and (tmp_path / "rerun" / "head" / "cells.parquet").exists()
    rows = results.load(tmp_path / "head")
    busy = rows[rows["renderer"] == "busy"].iloc[0]
    assert len(busy["traverse_samples_s"]) == 24 and len(busy["build_samples_s"]) == 4


def test_deterministic_gate_fails_a_dropped_triangle(tmp_path, capsys):
    from harness.cli import main

    suite = _suite(repeats=2, build_repeats=1,
                   scenes=[{"name": "mount", "generator": "mount", "triangles": 2048, "seed": 1}],
                   rays={"primary": {"width": 32, "height": 32}})
    runner.run(suite, tmp_path / "good")
    assert main(["baseline", str(tmp_path / "good"), "-o", str(tmp_path / "b.json")]) == 0
    # The triangle most rays hit, so its loss must change the hit count.
    with np.load(next((tmp_path / "good" / "cache").glob("*/reference-embree.npz"))) as z:
        prims = z["prim"]
    drop = int(np.bincount(prims[prims >= 0]).argmax())
    wrong = config.load_suite({**suite.model_dump(mode="json"),
                               "renderers": [{"name": "embree"}, {"name": "busy", "params": {"drop": drop}}]})
    runner.run(wrong, tmp_path / "bad")
    # Here the wrong result comes from a parameter, which is part of a cell's identity; a code
    # change would keep the key, so match the cell under the good run's key.
    data = bl.from_store(tmp_path / "bad")
    base = bl.load(tmp_path / "b.json")
    for key in list(data["cells"]):
        good_key = key.replace(f"busy[drop={drop}]", "busy")
        cell = data["cells"][good_key] = data["cells"].pop(key)
        cell["params"] = base["cells"][good_key]["params"]
    out = gate.evaluate(data, base)
    assert not out.passed
    bad = out.metrics[out.metrics["fails"]]
    assert {"hits", "hit_mismatch", "false_miss"} <= set(bad["metric"])


def _git(repo, *args):
    return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True).stdout


def test_checkout_makes_and_removes_a_detached_worktree(tmp_path):
    repo = tmp_path / "repo"
    (repo / "harness" / "run").mkdir(parents=True)
    _git(tmp_path, "init", "-q", str(repo))
    (repo / "harness" / "run" / "cell.py").write_text('"""--serve"""\n')
    _git(repo, "add", ".")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    assert paired.resolve("HEAD~1", repo) is None  # a root commit has no parent: CI skips the gate
    with paired.checkout("HEAD", repo) as (tree, sha):
        assert (tree / "harness" / "run" / "cell.py").exists()
        assert sha == _git(repo, "rev-parse", "HEAD").strip()
        assert str(tree) in _git(repo, "worktree", "list")
    assert not tree.exists()
    assert str(tree) not in _git(repo, "worktree", "list")
    with pytest.raises(UserError, match="not a commit"):
        with paired.checkout("nope", repo):
            pass


def test_history_finds_a_planted_step_at_its_commit(tmp_path):
    from harness.publish import history

    rng = np.random.default_rng(3)
    commits = [f"{i:02d}" + "c" * 38 for i in range(14)]
    store = tmp_path / "store"
    for i, commit in enumerate(commits):
        run_id = f"run{i:02d}"
        level = 10.0 if i < 8 else 13.0  # a 1.3x slowdown enters at commit 8
        rows = [dict(suite="s", scene="blob", triangles=1000, renderer=r, label=r, params="{}", width=64,
                     height=64, status="ok", machine="Xeon x2", cell_id=r, run_id=run_id,
                     traverse_s=(level if r == "kd-cpu" else 5.0) * 1e-3 * rng.lognormal(0, 0.03),
                     nodes_per_ray=20.0 if (r != "kd-cpu" or i < 5) else 21.5)
                for r in ("kd-cpu", "embree")]
        results.append(store, rows)
        results.write_run(store, run_id, {"run_id": run_id, "started_at": f"2026-01-{i + 1:02d}T00:00:00",
                                          "machine": {"git_commit": commit}})
    found = history.write([store], tmp_path / "hist", ("traverse_s", "nodes_per_ray"))
    got = {(s.metric, s.cell): (s.before, s.after) for s in found}
    assert got == {("traverse_s", "blob / kd-cpu 64x64"): (commits[7], commits[8]),
                   ("nodes_per_ray", "blob / kd-cpu 64x64"): (commits[4], commits[5])}
    assert (tmp_path / "hist" / "traverse_s.png").stat().st_size > 0
    page = (tmp_path / "hist" / "index.html").read_text()
    assert commits[7][:8] + ".." + commits[8][:8] in page
    assert json.loads((tmp_path / "hist" / "steps.json").read_text())[0]["ratio"] > 1.2


def test_jit_cache_is_shared_only_for_unchanged_files(tmp_path):
    src, dst = tmp_path / "head", tmp_path / "base"
    for tree, other in ((src, "x = 2\n"), (dst, "x = 3\n")):
        (tree / "renderers" / "__pycache__").mkdir(parents=True)
        (tree / "renderers" / "same.py").write_text("y = 1\n")
        (tree / "renderers" / "changed.py").write_text(other)
    for name in ("same._trace-10.py311.nbi", "same._trace-10.py311.1.nbc", "changed._k-3.py311.nbi"):
        (src / "renderers" / "__pycache__" / name).write_bytes(b"cache")
    import os

    os.utime(src / "renderers" / "same.py", (1_000_000, 1_000_000))
    assert paired.share_jit_cache(src, dst) == 2
    cache = dst / "renderers" / "__pycache__"
    assert sorted(p.name for p in cache.iterdir()) == ["same._trace-10.py311.1.nbc", "same._trace-10.py311.nbi"]
    assert (dst / "renderers" / "same.py").stat().st_mtime == 1_000_000  # numba's index checks the stamp


def test_history_reads_a_store_with_null_counts(tmp_path):
    """accel_bytes is null for library renderers (embree, mitsuba): history must not choke on the
    store's nullable integer columns, neither on a synthetic store nor on the published one."""
    from harness.publish import history

    store = tmp_path / "store"
    for i, commit in enumerate(("a" * 40, "b" * 40)):
        rows = [dict(suite="s", scene="blob", triangles=1000, renderer=r, label=r, params="{}", width=64,
                     height=64, status="ok", machine="Xeon x2", cell_id=r, run_id=f"r{i}",
                     traverse_s=1e-3, accel_bytes=(None if r == "embree" else 4096))
                for r in ("kd-cpu", "embree")]
        results.append(store, rows)
        results.write_run(store, f"r{i}", {"run_id": f"r{i}", "started_at": f"2026-01-0{i + 1}T00:00:00",
                                           "machine": {"git_commit": commit}})
    history.write([store], tmp_path / "h", ("accel_bytes", "traverse_s"))
    assert (tmp_path / "h" / "index.html").exists()
    published = Path(__file__).resolve().parents[2] / "reports" / "quick" / "store"
    if (published / "cells.parquet").exists():
        history.write([published], tmp_path / "hq")
        assert (tmp_path / "hq" / "index.html").stat().st_size > 0


def test_paired_gate_takes_the_rounds_that_decide_a_slower_cell(tmp_path):
    """Two times slower on 3 rounds a side cannot reach significance at the gate's alpha: the gate
    re-runs that cell with the rounds that would decide it, and then fails it."""
    base = paired.Side("base", ROOT, "A", threads=1)
    head = paired.Side("head", ROOT, "B", params={"busy": {"work": 2.0}}, threads=1)
    out = cli_gate.paired_gate(_suite(repeats=3, build_repeats=2), base, head, tmp_path)
    rows = results.load(tmp_path / "rerun" / "head")
    busy = rows[rows["renderer"] == "busy"].iloc[0]
    assert len(busy["traverse_samples_s"]) > 3
    assert not out.passed
    assert any("re-run with" in n for n in out.notes)
