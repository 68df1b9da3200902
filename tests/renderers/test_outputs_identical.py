"""``tests/renderers/outputs_identical.py``, the bit-for-bit comparison of every renderer's answers
with another commit's: it compares every registered renderer, and a changed bit, a -0.0 for a
+0.0 or a missing array fails it."""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from tests.renderers import outputs_identical as OI

ROOT = Path(__file__).resolve().parents[2]


def test_every_registered_renderer_is_compared():
    table = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["raybench.renderers"]
    missing = set(table) - {name for name, _ in OI.VARIANTS}
    assert not missing, f"add {sorted(missing)} to VARIANTS in tests/renderers/outputs_identical.py"


def _write(path: Path, **arrays) -> Path:
    np.savez(path, **arrays)
    return path


def test_compare_passes_identical_arrays_and_fails_any_changed_bit(tmp_path, capsys):
    t = np.array([1.0, -0.0, np.inf, 2.5], np.float32)
    prim = np.array([3, -1, -1, 7], np.int32)
    base = _write(tmp_path / "base.npz", **{"r|s|camera|t": t, "r|s|camera|prim": prim})
    assert OI.compare(base, _write(tmp_path / "same.npz", **{"r|s|camera|t": t.copy(), "r|s|camera|prim": prim})) == 0

    last_bit = t.copy()
    last_bit.view(np.uint32)[3] ^= 1  # 2.5 and its float32 neighbour
    plus_zero = t.copy()
    plus_zero[1] = 0.0  # equal as numbers, not as bits
    for changed in (last_bit, plus_zero):
        head = _write(tmp_path / "head.npz", **{"r|s|camera|t": changed, "r|s|camera|prim": prim})
        assert OI.compare(base, head) == 1
    assert "r|s|camera|t: 1 of 4 differ (first: rays [1]" in capsys.readouterr().out

    assert OI.compare(base, _write(tmp_path / "less.npz", **{"r|s|camera|t": t})) == 1
    assert "only in base: r|s|camera|prim" in capsys.readouterr().out


def test_dump_of_one_renderer_on_the_hard_cases_is_reproducible(tmp_path):
    """The dump runs through the public contract only (it must run on older commits too): naive
    on every hard case, twice, compares identical, and holds every hard case's arrays."""
    no_meshes = tmp_path / "meshes"
    no_meshes.mkdir()
    OI.dump(tmp_path / "a.npz", no_meshes, only=["naive"])
    OI.dump(tmp_path / "b.npz", no_meshes, only=["naive"])
    assert OI.compare(tmp_path / "a.npz", tmp_path / "b.npz") == 0
    from scenes import hardcases

    keys = np.load(tmp_path / "a.npz").files
    for case in hardcases.HARD_CASES:
        for what in ("rays|t", "rays|prim", "counters|tris", "rays|occluded"):
            assert f"naive|hardcase:{case}|{what}" in keys, (case, what)
