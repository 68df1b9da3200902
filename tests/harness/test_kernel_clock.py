"""The kernels' own clock beside the traversal's: ``traverse_kernel_s`` in the store.

Mitsuba ``llvm_ad_rgb`` runs its kernels on the host's threads, so its ``traverse_s`` stays the
host's wall time while Dr.Jit's kernel history gives the kernels alone; the cell stores that
sum in ``traverse_kernel_s`` and leaves the clock of ``traverse_s`` as it was.
"""
from __future__ import annotations

import pytest

from harness.run import config, runner
from harness.store import results
from renderers import _llvm

LLVM = _llvm.find_libllvm()


def _suite(renderers):
    return config.load_suite({
        "suite": "kclock", "repeats": 2, "warmup": 1, "timeout_s": 300, "reference": "oracle",
        "scenes": [{"name": "c", "generator": "cornell"}],
        "rays": {"primary": {"width": 24, "height": 24}, "shadow": True},
        "renderers": renderers})


@pytest.mark.skipif(LLVM.path is None, reason=f"mitsuba llvm: {LLVM.reason}")
def test_mitsuba_llvm_cell_stores_its_kernel_sum_beside_the_host_clock(tmp_path):
    pytest.importorskip("mitsuba")
    rows = runner.run(_suite([{"name": "oracle"}, {"name": "mitsuba", "params": {"variant": "llvm_ad_rgb"}}]),
                      output=tmp_path)
    row = next(r for r in rows if r["renderer"] == "mitsuba")
    assert row["status"] == "ok", row["error"]
    assert row["traverse_clock"] == "host" and row["traverse_s"] == row["traverse_wall_s"]
    # the kernels alone: positive, and no longer than the host-timed calls that launched them
    assert 0 < row["traverse_kernel_s"] <= row["traverse_wall_s"]
    stored = results.load(tmp_path)
    got = stored.loc[stored["renderer"] == "mitsuba", "traverse_kernel_s"].tolist()
    assert got == [pytest.approx(row["traverse_kernel_s"])]
    # a renderer without a clock of its own (the float64 oracle, numpy in and out) has none
    assert stored.loc[stored["renderer"] == "oracle", "traverse_kernel_s"].isna().all()
