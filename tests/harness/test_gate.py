"""harness/analyze/gate.py (+ baseline, stats): exact metrics fail on any change beyond their
tolerance, timings only on a significant slowdown beyond the factor, and nothing passes vacuously."""
import json

import numpy as np
import pytest

from harness.analyze import baseline as bl
from harness.analyze import gate
from harness.analyze import stats
from harness.errors import UserError
from harness.store import results


def _samples(median_ms, n=12, spread=0.03, seed=0):
    rng = np.random.default_rng(seed)
    return list(median_ms * 1e-3 * rng.lognormal(0.0, spread, n))


def _row(renderer="kd-cpu", traverse_ms=10.0, build_ms=20.0, status="ok", hit_mismatch=0.0, nan_count=0,
         cell_id=None, seed=0, machine="Xeon x2", **kw):
    row = dict(suite="s", scene="blob", triangles=1000, renderer=renderer, label=renderer,
               params="{}", width=64, height=64, status=status, machine=machine,
               rays=4096, shadow_rays=1000, hits=2000, occluded=300, accel_bytes=5000,
               nodes_per_ray=12.5, tris_per_ray=3.25,
               hit_mismatch=hit_mismatch, occ_mismatch=0.0, nan_count=nan_count,
               cell_id=cell_id or renderer, run_id="r")
    if traverse_ms is not None:
        row["traverse_samples_s"] = _samples(traverse_ms, seed=seed)
        row["traverse_s"] = float(np.median(row["traverse_samples_s"]))
    if build_ms is not None:
        row["build_samples_s"] = [0.5] + _samples(build_ms, n=8, seed=seed + 100)
        row["build_s"] = float(np.median(row["build_samples_s"][1:]))
    row.update(kw)
    return row


def _store(tmp_path, name, rows, commit="abc123"):
    root = tmp_path / name
    results.append(root, rows)
    results.write_run(root, "r", {"run_id": "r", "suite": "s", "suite_hash": "h" * 64, "started_at": "2026-01-01",
                                  "machine": {"label": rows[0].get("machine"), "git_commit": commit,
                                              "packages": {"numpy": "2.0"}}})
    return root


def test_gate_passes_within_noise(tmp_path):
    base = _store(tmp_path, "base", [_row(seed=1), _row("naive", traverse_ms=100.0, seed=2)])
    cur = _store(tmp_path, "cur", [_row(traverse_ms=10.3, seed=3), _row("naive", traverse_ms=97.0, seed=4)])
    passed, table = gate.gate(cur, base)
    assert passed
    assert set(table["verdict"]) == {"ok"}


@pytest.mark.parametrize("change, reason", [
    (dict(traverse_ms=15.0), "traverse_s 1."),
    (dict(build_ms=30.0), "build_s 1."),
    (dict(status="crashed", traverse_ms=None), "status ok -> crashed"),
    (dict(hit_mismatch=0.01), "hit_mismatch"),
    (dict(nan_count=3), "nan_count"),
    (dict(hits=1999), "hits 2000 -> 1999 (changed)"),
    (dict(nodes_per_ray=12.75), "nodes_per_ray 12.5 -> 12.75 (worse)"),
    (dict(tris_per_ray=3.0), "tris_per_ray 3.25 -> 3.0 (better)"),
    (dict(accel_bytes=5008), "accel_bytes"),
    (dict(false_miss=1 / 4096), "false_miss"),
    (dict(occ_false_pass=1 / 1000), "occ_false_pass"),
])
def test_gate_fails_on_regression(tmp_path, change, reason):
    base = _store(tmp_path, "base", [_row(seed=1, false_miss=0.0, occ_false_pass=0.0)])
    cur = _store(tmp_path, "cur", [_row(**{"seed": 2, "false_miss": 0.0, "occ_false_pass": 0.0, **change})])
    passed, table = gate.gate(cur, base)
    assert not passed
    assert reason in table.loc[0, "reasons"]


def test_build_and_traverse_are_gated_separately(tmp_path):
    base = _store(tmp_path, "base", [_row(seed=1)])
    cur = _store(tmp_path, "cur", [_row(seed=2, build_ms=40.0)])
    out = gate.gate_outcome(cur, base)
    verdicts = dict(zip(out.metrics["metric"], out.metrics["verdict"]))
    assert verdicts["build_s"] == "worse"
    assert verdicts["traverse_s"] == "same"


def test_improvement_is_reported_and_does_not_fail_timing(tmp_path):
    base = _store(tmp_path, "base", [_row(seed=1)])
    cur = _store(tmp_path, "cur", [_row(seed=2, traverse_ms=6.0)])
    out = gate.gate_outcome(cur, base)
    assert out.passed
    row = out.metrics.set_index("metric").loc["traverse_s"]
    assert row["verdict"] == "better" and row["ratio"] < 0.7


def test_too_few_samples_are_not_significant_and_say_so(tmp_path):
    base = _store(tmp_path, "base", [_row(traverse_samples_s=[0.010, 0.011], traverse_s=0.0105)])
    cur = _store(tmp_path, "cur", [_row(traverse_samples_s=[0.030, 0.031], traverse_s=0.0305)])
    out = gate.gate_outcome(cur, base)
    row = out.metrics.set_index("metric").loc["traverse_s"]
    assert out.passed
    assert row["verdict"] == "not significant"
    assert "cannot reach" in row["note"]


def test_uses_latest_row_and_lists_new_cells(tmp_path):
    base = _store(tmp_path, "base", [_row(seed=1)])
    cur = _store(tmp_path, "cur", [_row(traverse_ms=50.0, run_id="old"), _row("embree", seed=5)])
    results.append(cur, [_row(seed=6, run_id="new")])
    passed, table = gate.gate(cur, base)
    assert passed
    assert dict(zip(table["label"], table["verdict"])) == {"kd-cpu": "ok", "embree": "new"}


def test_without_common_cells_is_a_user_error(tmp_path):
    base = _store(tmp_path, "base", [_row(scene="cornell")])
    cur = _store(tmp_path, "cur", [_row(scene="blob")])
    with pytest.raises(UserError, match="share no cell"):
        gate.gate(cur, base)


def test_other_machine_compares_only_ratios_to_the_anchor(tmp_path):
    base = _store(tmp_path, "base", [_row(seed=1), _row("embree", role="reference", traverse_ms=2.0, build_ms=5.0, seed=2)])
    # Everything twice as slow on the other machine: the same code, a slower runner.
    slow = [_row(traverse_ms=20.0, build_ms=40.0, seed=3, machine="EPYC x4"),
            _row("embree", role="reference", traverse_ms=4.0, build_ms=10.0, seed=4, machine="EPYC x4")]
    out = gate.gate_outcome(_store(tmp_path, "slow", slow), base)
    assert out.passed and out.mode == "normalised"
    assert any("normalised" in n or "ratios to embree" in n for n in out.notes)
    assert set(out.metrics.loc[out.metrics["kind"] == "timing", "metric"]) == {"traverse_s / anchor",
                                                                               "build_s / anchor"}
    # kd-cpu alone slower: a regression relative to the anchor.
    worse = [_row(traverse_ms=40.0, seed=5, machine="EPYC x4"),
             _row("embree", role="reference", traverse_ms=4.0, build_ms=10.0, seed=6, machine="EPYC x4")]
    out = gate.gate_outcome(_store(tmp_path, "worse", worse), base)
    assert not out.passed
    # The anchor is the suite's reference; a baseline whose cells name none compares no timing
    # across machines and says which flag would.
    plain = _store(tmp_path, "plain", [_row(seed=7), _row("embree", traverse_ms=2.0, build_ms=5.0, seed=8)])
    out = gate.gate_outcome(_store(tmp_path, "worse2", [_row(traverse_ms=40.0, seed=9, machine="EPYC x4"),
                                                        _row("embree", traverse_ms=4.0, seed=10, machine="EPYC x4")]),
                            plain)
    assert any("give --anchor RENDERER" in n for n in out.notes)
    assert not gate.gate_outcome(_store(tmp_path, "worse3", worse), plain, anchor="embree").passed


def test_library_renderers_get_a_small_hit_tolerance(tmp_path):
    base = _store(tmp_path, "base", [_row(seed=1), _row("embree", seed=2)])
    cur = _store(tmp_path, "cur", [_row(seed=3, hits=2001), _row("embree", seed=4, hits=2001)])
    passed, table = gate.gate(cur, base)
    assert not passed
    assert dict(zip(table["label"], table["verdict"])) == {"kd-cpu": "regressed", "embree": "ok"}


def test_paired_mode_reports_exact_changes_without_failing():
    a = bl.from_frame(results._conform(__import__("pandas").DataFrame([_row(seed=1)])))
    b = bl.from_frame(results._conform(__import__("pandas").DataFrame([_row(seed=2, nodes_per_ray=11.0)])))
    out = gate.evaluate(b, a, paired=True)
    assert out.passed
    row = out.metrics.set_index("metric").loc["nodes_per_ray"]
    assert row["verdict"] == "better" and "informational" in row["note"]


def test_baseline_file_is_sorted_json_with_provenance(tmp_path):
    from harness.cli import main

    store = _store(tmp_path, "base", [_row(seed=1), _row("embree", seed=2)], commit="deadbeef")
    path = tmp_path / "baselines" / "quick.json"
    assert main(["baseline", str(store), "-o", str(path)]) == 0
    text = path.read_text()
    data = json.loads(text)
    assert text == json.dumps(data, indent=1, sort_keys=True) + "\n"
    assert data["git_commit"] == "deadbeef" and data["suite_hash"] == "h" * 64
    assert data["machine"]["label"] == "Xeon x2" and data["packages"] == {"numpy": "2.0"}
    cell = data["cells"]["blob|1000|kd-cpu|64x64"]
    assert cell["metrics"]["hits"] == 2000 and cell["tolerance"]["hits"] == 0
    assert len(cell["timing"]["build_s"]) == 8  # the compiling first build is left out
    assert data["cells"]["blob|1000|embree|64x64"]["tolerance"]["hits"] == 5  # 0.1 % of 4096 rays


def test_gate_cli_exit_codes_and_update_hint(tmp_path, capsys):
    from harness.cli import main

    base = _store(tmp_path, "base", [_row(seed=1)])
    path = tmp_path / "quick.json"
    assert main(["baseline", str(base), "-o", str(path)]) == 0
    good = _store(tmp_path, "good", [_row(seed=2)])
    slow = _store(tmp_path, "slow", [_row(seed=3, traverse_ms=20.0)])
    wrong = _store(tmp_path, "wrong", [_row(seed=4, hits=1990)])
    for b in (path, base):  # a baseline file, and today's store form
        assert main(["gate", str(good), "--baseline", str(b)]) == 0
        assert main(["gate", str(slow), "--baseline", str(b)]) == 1
    capsys.readouterr()
    assert main(["gate", str(wrong), "--baseline", str(path)]) == 1
    out = capsys.readouterr().out
    assert "FAILED" in out and "hits" in out
    assert f"raybench baseline {wrong} -o {path}" in out
    assert "ratio" in out and "p (Holm)" in out and "verdict" in out
    assert main(["gate", str(tmp_path / "nowhere"), "--baseline", str(path)]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": 99, "cells": {}}))
    assert main(["gate", str(good), "--baseline", str(bad)]) == 2
    assert "format 99" in capsys.readouterr().err


def test_holm_matches_the_step_down_definition():
    p = [0.01, 0.04, 0.03, np.nan, 0.005]
    adj = stats.holm(p)
    # sorted: 0.005*4, 0.01*3, 0.03*2, 0.04*1 -> 0.02, 0.03, 0.06, 0.06 (monotone)
    assert np.allclose(adj[[4, 0, 2, 1]], [0.02, 0.03, 0.06, 0.06])
    assert np.isnan(adj[3])


def test_significance_is_reachable_with_the_gate_suite_repeats():
    assert stats.min_p(12, 12) < stats.ALPHA / 8
    assert stats.min_p(7, 7) < stats.ALPHA / 8
    assert stats.min_p(3, 3) > stats.ALPHA
    assert stats.needed_samples(8) == 6  # 1 / C(12, 6) = 1.1e-3 < 0.01 / 8


def test_nothing_ok_on_both_sides_is_unusable_not_a_pass(tmp_path):
    base = _store(tmp_path, "base", [_row(status="unavailable", traverse_ms=None, build_ms=None)])
    cur = _store(tmp_path, "cur", [_row(status="unavailable", traverse_ms=None, build_ms=None)])
    with pytest.raises(UserError, match="no cell ran ok on both sides"):
        gate.gate(cur, base)


def test_machines_are_decided_per_cell_for_a_store_of_several_machines(tmp_path):
    # A distributed baseline: scene blob ran on the Xeon, scene c2 on the EPYC worker.
    base = _store(tmp_path, "base", [
        _row(seed=1, cell_id="a"), _row("embree", role="reference", traverse_ms=2.0, build_ms=5.0, seed=2, cell_id="b"),
        _row(scene="c2", seed=3, cell_id="c", machine="EPYC x4"),
        _row("embree", role="reference", scene="c2", traverse_ms=2.0, build_ms=5.0, seed=4, cell_id="d", machine="EPYC x4")])
    # Now everything on the Xeon, where c2's cells take twice the EPYC's seconds, kd-cpu and
    # embree alike: c2 must be compared as ratios to embree (same), never in seconds (2x slower).
    cur = _store(tmp_path, "cur", [
        _row(seed=5, cell_id="a"), _row("embree", role="reference", traverse_ms=2.0, build_ms=5.0, seed=6, cell_id="b"),
        _row(scene="c2", traverse_ms=20.0, build_ms=40.0, seed=7, cell_id="c"),
        _row("embree", role="reference", scene="c2", traverse_ms=4.0, build_ms=10.0, seed=8, cell_id="d")])
    out = gate.gate_outcome(cur, base)
    assert out.passed and out.mode == "mixed", out.metrics
    timing = out.metrics[out.metrics["kind"] == "timing"]
    assert set(timing.loc[timing["scene"] == "c2", "metric"]) == {"traverse_s / anchor", "build_s / anchor"}
    assert set(timing.loc[timing["scene"] == "blob", "metric"]) >= {"traverse_s", "build_s"}


def test_a_slower_cell_timed_under_cpu_steal_says_so_and_still_fails(tmp_path):
    base = _store(tmp_path, "base", [_row(seed=1, steal_frac=0.0), _row("naive", traverse_ms=100.0, seed=2)])
    cur = _store(tmp_path, "cur", [_row(seed=3, traverse_ms=15.0, steal_frac=0.23),
                                   _row("naive", traverse_ms=100.0, seed=4, steal_frac=0.08)])
    out = gate.gate_outcome(cur, base)
    assert not out.passed  # steal explains, it does not excuse: the verdict stands
    slow = [n for n in out.notes if n.startswith(bl.cell_key(_row())) or "kd-cpu" in n.split(":")[0]]
    assert len(slow) == 1 and "23% now" in slow[0] and "quiet machine" in slow[0]
    assert any(n.startswith("1 other cell(s)") and "up to 8%" in n for n in out.notes)


def test_stores_without_steal_or_with_little_give_no_steal_note(tmp_path):
    base = _store(tmp_path, "base", [_row(seed=1)])
    cur = _store(tmp_path, "cur", [_row(seed=2, traverse_ms=15.0, steal_frac=0.01)])
    out = gate.gate_outcome(cur, base)
    assert not out.passed and not any("steal" in n for n in out.notes)


# --------------------------------------------------------------------------- matching what is measured


def test_labels_of_the_same_resolved_parameters_are_one_cell(tmp_path):
    params = json.dumps({"width": 2, "robust": False})
    base = _store(tmp_path, "base", [_row("bvh-cpu", label="bvh-cpu", params=params, seed=1)])
    cur = _store(tmp_path, "cur", [_row("bvh-cpu", label="bvh-cpu[width=2]", params=params, seed=2)])
    out = gate.gate_outcome(cur, base)
    assert out.passed and out.matched == 1 and out.count("new") == 0 and out.count("missing") == 0
    # other resolved parameters are another cell, whatever the label says
    other = _store(tmp_path, "other", [_row("bvh-cpu", label="bvh-cpu", params=json.dumps({"width": 8}), seed=3),
                                       _row("naive", seed=4)])
    base2 = _store(tmp_path, "base2", [_row("bvh-cpu", label="bvh-cpu", params=params, seed=1), _row("naive", seed=5)])
    out = gate.gate_outcome(other, base2)
    assert not out.passed and out.count("missing") == 1 and out.count("new") == 1


def test_a_missing_baseline_cell_fails_unless_allowed(tmp_path, capsys):
    from harness import cli

    rows = [_row(seed=1), _row("naive", traverse_ms=100.0, seed=2), _row("embree", seed=3)]
    base = _store(tmp_path, "base", rows)
    cur = _store(tmp_path, "cur", [_row(seed=4)])
    assert cli.main(["gate", str(cur), "--baseline", str(base)]) == 1
    out = capsys.readouterr().out
    assert "missing: " in out and "2 missing" in out and "FAILED" in out
    assert cli.main(["gate", str(cur), "--baseline", str(base), "--allow-missing"]) == 0


def test_a_baseline_of_another_suite_is_unusable_input(tmp_path, capsys):
    from harness import cli

    base = _store(tmp_path, "base", [_row(seed=1)])
    results.write_run(base, "r", {"run_id": "r", "suite": "other", "machine": {"label": "Xeon x2"}})
    cur = _store(tmp_path, "cur", [_row(seed=2)])
    assert cli.main(["gate", str(cur), "--baseline", str(base)]) == 2
    assert "suite" in capsys.readouterr().err


def test_a_huge_slowdown_on_too_few_samples_fails_untested(tmp_path):
    base = _store(tmp_path, "base", [_row(build_samples_s=[0.5, 0.010, 0.011, 0.0105], build_s=0.0105)])
    cur = _store(tmp_path, "cur", [_row(build_samples_s=[0.9, 0.64, 0.65, 0.645], build_s=0.645)])
    # the stored gate says so on the verdict line and leaves the decision to the paired gate
    out = gate.gate_outcome(cur, base)
    row = out.metrics.set_index("metric").loc["build_s"]
    assert out.passed and row["verdict"] == "not significant" and "UNTESTED: 61.4x is past 4x" in row["note"]
    # the paired gate, which took the rounds it could, fails it
    paired = gate.evaluate(bl.from_store(cur), bl.from_store(base), paired=True)
    row = paired.metrics.set_index("metric").loc["build_s"]
    assert not paired.passed and row["verdict"] == "worse" and "failed untested" in row["note"]
