"""``benchmarks/bench_kernel_ab.py`` on the numba renderers: an old module beside the
checkout's, timed in one process (times themselves are not checked: speed targets live in the
benchmarks, not in tests)."""
from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ARGS = ["--sizes", "12,16", "--repeats", "2", "--block", "1", "--settle", "0", "--mesh", "blob:400"]


@pytest.fixture
def ab():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        yield importlib.import_module("bench_kernel_ab")
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def _old(tmp_path, name: str, body: str) -> Path:
    """An "old" kd-cpu module that reuses the checkout's kernels (nothing to compile)."""
    path = tmp_path / name
    path.write_text("from renderers.kd_cpu import KdCpu as _KdCpu\n\n\nclass KdCpu(_KdCpu):\n" + body)
    return path


def test_rows_for_every_size_and_kind_with_a_reference(ab, tmp_path):
    old = _old(tmp_path, "kd_same.py", "    pass\n")
    out = tmp_path / "ab.json"
    assert ab.main(["--renderer", "kd-cpu", "--old", str(old), "--reference", "naive",
                    "--json", str(out)] + ARGS) == 0
    res = json.loads(out.read_text())
    assert res["reference"] == "naive" and res["triangles"] > 0
    assert [r["size"] for r in res["rows"]] == [12, 16]
    for row in res["rows"]:
        assert row["camera_rays"] == row["size"] ** 2 and row["shadow_rays"] > 0
        for kind in ("camera", "shadow"):
            assert row[f"{kind}_new_over_old_speed"] == pytest.approx(
                row[f"old_{kind}_ms"] / row[f"new_{kind}_ms"])
            assert row[f"{kind}_new_over_reference"] == pytest.approx(
                row[f"naive_{kind}_ms"] / row[f"new_{kind}_ms"])


def test_different_answers_stop_the_comparison(ab, tmp_path):
    hits = _old(tmp_path, "kd_hits.py", "    def intersect(self, rays, counters=False):\n"
                "        h = super().intersect(rays, counters)\n        h.t[h.prim >= 0] += 1\n        return h\n")
    with pytest.raises(SystemExit, match="disagree on t of 12² camera rays"):
        ab.main(["--renderer", "kd-cpu", "--old", str(hits)] + ARGS)
    occ = _old(tmp_path, "kd_occ.py", "    def occluded(self, rays):\n        return ~super().occluded(rays)\n")
    with pytest.raises(SystemExit, match="disagree on 12² shadow rays"):
        ab.main(["--renderer", "kd-cpu", "--old", str(occ)] + ARGS)


def test_bad_old_files_get_one_line_errors(ab, tmp_path):
    with pytest.raises(SystemExit, match="nothing to compare"):
        ab.main(["--renderer", "kd-cpu", "--old", str(ROOT / "renderers" / "kd_cpu.py")] + ARGS)
    with pytest.raises(SystemExit, match="not found"):
        ab.main(["--renderer", "kd-cpu", "--old", str(tmp_path / "missing.py")] + ARGS)
    broken = tmp_path / "broken.py"
    broken.write_text("def oops(:\n")
    with pytest.raises(SystemExit, match="does not load as renderers.kd_cpu .SyntaxError"):
        ab.main(["--renderer", "kd-cpu", "--old", str(broken)] + ARGS)
    other = tmp_path / "other.py"
    other.write_text("X = 1\n")
    with pytest.raises(SystemExit, match="defines no KdCpu"):
        ab.main(["--renderer", "kd-cpu", "--old", str(other)] + ARGS)


def test_a_copied_module_compiles_its_own_kernels(ab, tmp_path):
    # a real old version: the module's source copied, so its kernels and native launchers are
    # compiled from that file, under the private module name
    src = (ROOT / "renderers" / "bvh_cpu.py").read_text()
    old = tmp_path / "bvh_cpu_old.py"
    old.write_text(src + "\n# an older version with the same answers\n")
    out = tmp_path / "ab.json"
    assert ab.main(["--renderer", "bvh-cpu", "--old", str(old), "--json", str(out)] + ARGS) == 0
    assert sys.modules["_ab_old_bvh_cpu"].__file__ == str(old)
    assert len(json.loads(out.read_text())["rows"]) == 2
