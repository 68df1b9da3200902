"""No module in ``renderers/`` or ``harness/`` past ``MAX_LINES`` lines: a module that keeps
growing gets split along its seams (kd-cpu's packet path, bvh-cpu's wide nodes and the
conformance checks' geometry and oracle comparison each have a module of their own) before it
is too long to read as one room.
"""
from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 800
# module -> why it may be longer
LONGER = {
    "renderers/_kdtree.py": "its numba SAH builder, _build, is one depth-first loop over one event buffer used "
                            "as a stack; cut into functions it would hand that buffer and its offsets "
                            "through long argument lists, and the rest of the module is that builder's",
}


def test_no_module_in_renderers_or_harness_is_longer_than_the_limit():
    long = {}
    for path in sorted(p for d in ("renderers", "harness") for p in (ROOT / d).rglob("*")
                       if p.suffix in (".py", ".cl")):
        rel = path.relative_to(ROOT).as_posix()
        n = len(path.read_text().splitlines())
        if n > MAX_LINES and rel not in LONGER:
            long[rel] = n
    assert not long, (f"modules over {MAX_LINES} lines: {long}; split each along a seam (a helper module "
                      f"beside it), or name it in LONGER with the reason")


def test_each_exception_is_still_needed():
    """A module of LONGER that has shrunk below the limit no longer needs its entry."""
    short = [m for m in LONGER if len((ROOT / m).read_text().splitlines()) <= MAX_LINES]
    assert not short, f"{short} are within {MAX_LINES} lines now: remove them from LONGER"
