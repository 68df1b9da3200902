"""Bounds checked before any work: the memory a cell needs, against the memory this machine has.

A suite with ``width: 100000`` or ``triangles: 100000000000`` validates (both are positive
integers), and every one of its cells would then fail allocating, one after the other, with the
run exiting 0. ``check_cells`` estimates up front what the largest cell needs and stops the run
(and ``raybench list``) with one line when it cannot fit.

Choices and reasons:
- The estimate is a lower bound: ``BYTES_PER_RAY`` per ray traced (the rays, their hits, the
  shadow rays, the image and the reference's copies held by a cell process at once) and
  ``BYTES_PER_TRIANGLE`` per triangle (the scene and a float64 reference structure), both set
  below the peak resident size measured on cells of the bundled renderers, plus a process's
  fixed ``BASE_BYTES``. A lower bound never refuses a suite that could run; it refuses the ones
  that cannot, which are the ones this guards against. Renderers that need more than the bound
  still fail as a cell (``failed``, with their error), as before.
- Available memory is ``MemAvailable`` (Linux), capped by the cgroup's limit where one is set,
  else the physical memory. A cell of the Dask executor runs elsewhere, so that executor does
  not call this.
- A file scene's triangle count is unknown until it is read; its rays still count.
"""
from __future__ import annotations

import os
from pathlib import Path

from harness.errors import UserError

# Lower bounds of a cell process's resident memory (see the module docstring).
BYTES_PER_RAY = 400
BYTES_PER_TRIANGLE = 200
BASE_BYTES = 150 << 20


def available_bytes() -> int | None:
    """Memory a new process can use here: MemAvailable within the cgroup's limit (None if unknown)."""
    avail = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = int(line.split()[1]) * 1024
                break
    except (OSError, ValueError, IndexError):
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            return None
    for limit_file in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(limit_file).read_text().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < avail:
            avail = int(text)
    return avail


def cell_bytes(rays: int, triangles: int | None) -> int:
    """Lower bound of one cell's resident memory (module docstring)."""
    return BASE_BYTES + BYTES_PER_RAY * int(rays) + BYTES_PER_TRIANGLE * int(triangles or 0)


def _rays(cell, suite) -> int:
    if cell.ray_set is not None:
        return int(cell.ray_set["count"])
    return int(suite.rays.primary.width) * int(suite.rays.primary.height)


def _gib(n: float) -> str:
    return f"{n / 2**30:,.1f} GiB"


def check_rays(rays: int, what: str, triangles: int | None = None, available: int | None = None) -> None:
    """UserError when one trace of ``rays`` rays (and ``triangles``) cannot fit the memory here;
    ``what`` names the input to lower (``--width 100000 --height 100000``)."""
    avail = available_bytes() if available is None else available
    need = cell_bytes(rays, triangles)
    if avail is not None and need > avail:
        raise UserError(f"{what}: {int(rays):,} rays need at least {_gib(need)} (estimated before running: "
                        f"{BYTES_PER_RAY} bytes a ray), and this machine has {_gib(avail)} available. "
                        "Lower it, or run on a larger machine.")


def check_cells(suite, cells, available: int | None = None) -> None:
    """UserError naming the largest cell when its memory bound exceeds what is available here.

    cells : ``harness.run.runner.Cell`` objects (scene plan, ray set). ``available`` defaults to
    ``available_bytes()``; nothing is checked when it is unknown.
    """
    if not cells:
        return
    avail = available_bytes() if available is None else available
    if avail is None:
        return
    worst = max(cells, key=lambda c: cell_bytes(_rays(c, suite), c.scene.expected_triangles))
    rays, tris = _rays(worst, suite), worst.scene.expected_triangles
    need = cell_bytes(rays, tris)
    if need <= avail:
        return
    parts = [f"{rays:,} rays"] + ([f"{tris:,} triangles"] if tris else [])
    what = ("rays.primary width x height" if worst.ray_set is None else f"rays.sets {worst.ray_set['kind']} count")
    raise UserError(f"{suite.source}: the cell {worst.title} ({', '.join(parts)}) needs at least {_gib(need)} "
                    f"(estimated before running: {BYTES_PER_RAY} bytes a ray, {BYTES_PER_TRIANGLE} a triangle), "
                    f"and this machine has {_gib(avail)} available. Lower {what}"
                    + (" or the scene's triangles" if tris else "") + ", or run it on a larger machine.")
