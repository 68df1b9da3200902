"""Checks every loader shares: a triangle soup's validity, its float32 precision, and input bounds.

Kept apart from ``scenes.loaders`` so that the loaders and ``scenes.nff`` both import it and
never each other.

Choices and reasons:
- ``validate_mesh`` rejects what no renderer can trace (no triangles, NaN or infinite
  coordinates, face indices out of range) with one line naming the first offender. Degenerate
  triangles pass: they are a hard case, not a user mistake.
- Precision: every renderer traces float32 vertices, so a mesh authored in float64 far from the
  origin loses triangles to rounding without any error. ``degenerate_in_float32`` counts the
  triangles with a non-zero area in the float64 source and a zero one after rounding to float32
  (cross product of the float32 edges, as a float32 kernel computes it); ``offset_to_extent``
  is the distance of the bounding box's centre from the origin over the box's diagonal: float32
  keeps about 24 bits of a coordinate, so at a ratio of 10**4 a triangle's corners keep only
  about 10 bits of their position within the mesh. ``precision_warning`` turns both into one
  line for the scene summary; the thresholds are where the loss becomes visible, not a proof of
  harm (the hard cases ``sphere_t1e*`` measure that).
- Bounds (``DEFAULT_MAX_DECOMPRESSED_BYTES``, ``check_regular_file``): a compressed mesh is
  inflated in chunks and stops at a cap (a 1 MB ``.gz`` can inflate to many GiB), and only
  regular files are read (a FIFO or a device would block or never end).
"""
from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np

from scenes.errors import UserError

# Decompressed bytes a compressed mesh may inflate to (1 GiB: the largest real meshes the
# bundled suites use inflate to a few hundred MB); ``--max-decompressed-mb`` raises it.
DEFAULT_MAX_DECOMPRESSED_BYTES = 1 << 30
# Warn above these: any triangle lost to float32 rounding, or a mesh so far from the origin that
# its corners keep fewer than about 10 bits of their position within it.
OFFSET_TO_EXTENT_WARN = 1e4
_CHUNK_TRIANGLES = 1 << 20  # bounded temporaries for the precision count on large meshes


def validate_mesh(label: str, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Raise UserError for an empty mesh, NaN/Inf coordinates or out-of-range face indices.

    vertices : (n, 3) float, faces : (m, 3) integer (0-based). Degenerate triangles pass.
    """
    n = len(vertices)
    if len(faces) == 0:
        raise UserError(f"{label}: the mesh has no triangles ({n} vertices, 0 faces). Check that "
                        f"the file is a surface mesh, not a point cloud or an empty export.")
    nan = np.isnan(vertices).any(axis=1)
    inf = np.isinf(vertices).any(axis=1) & ~nan
    if nan.any() or inf.any():
        parts = []
        if nan.any():
            parts.append(f"{int(nan.sum())} vertices are NaN (first: vertex {int(np.argmax(nan))})")
        if inf.any():
            parts.append(f"{int(inf.sum())} vertices are infinite (first: vertex {int(np.argmax(inf))})")
        raise UserError(f"{label}: {'; '.join(parts)}. Repair the mesh or remove it from the suite.")
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise UserError(f"{label}: faces have shape {faces.shape}, expected (m, 3) triangles. Repair "
                        "the mesh or re-export it triangulated.")
    bad = ((faces < 0) | (faces >= n)).any(axis=1)
    if bad.any():
        first = int(np.argmax(bad))
        raise UserError(f"{label}: {int(bad.sum())} faces index a vertex out of range (first: face "
                        f"{first} -> vertices {faces[first].tolist()}, 0-based; the mesh has {n} "
                        f"vertices). Repair the mesh or remove it from the suite.")


# --------------------------------------------------------------------------- precision


def _zero_area(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(m,) bool: the cross product of the edges, in ``v``'s own dtype, is exactly zero."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    return ~n.any(axis=1)


def degenerate_in_float32(vertices: np.ndarray, faces: np.ndarray) -> int:
    """Triangles with a non-zero area in ``vertices`` (float64) and a zero one in float32.

    vertices : (n, 3) float64 (or wider), world units; faces : (m, 3) int, valid indices.
    Computed in chunks so a mesh of millions of triangles needs bounded temporaries.
    """
    v64 = np.asarray(vertices, np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        v32 = v64.astype(np.float32)
    f = np.asarray(faces)
    lost = 0
    with np.errstate(over="ignore", invalid="ignore", under="ignore"):
        for i in range(0, len(f), _CHUNK_TRIANGLES):
            part = f[i:i + _CHUNK_TRIANGLES]
            lost += int(np.count_nonzero(_zero_area(v32, part) & ~_zero_area(v64, part)))
    return lost


def used_vertices(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The vertices ``faces`` reference (all of ``vertices``, not a copy, when every one is).

    Marked in a mask of one byte a vertex: gathering ``vertices[faces]`` held 36 bytes a
    triangle (72 in float64) and np.unique over the indices sorted them, seconds at 10^8.
    """
    used = np.zeros(len(vertices), bool)
    used[np.asarray(faces).reshape(-1)] = True
    return vertices if used.all() else vertices[used]


def offset_to_extent(vertices: np.ndarray, faces: np.ndarray) -> float:
    """|centre of the bounding box| / its diagonal, over the vertices the faces use (0 for a
    mesh centred on the origin; inf for a single point away from it)."""
    if np.asarray(faces).size == 0:
        return 0.0
    used = used_vertices(np.asarray(vertices), faces)
    lo, hi = used.min(axis=0).astype(np.float64), used.max(axis=0).astype(np.float64)
    centre = float(np.linalg.norm(0.5 * (lo + hi)))
    extent = float(np.linalg.norm(hi - lo))
    if extent == 0.0:
        return 0.0 if centre == 0.0 else float("inf")
    return centre / extent


def precision_warning(degenerate_f32: int, n_triangles: int, ratio: float) -> str:
    """One line on what float32 loses in this scene, or "" when nothing worth a warning."""
    parts = []
    if degenerate_f32:
        parts.append(f"{degenerate_f32} of {n_triangles} triangles are degenerate in float32 but not "
                     "in the float64 source")
    if ratio >= OFFSET_TO_EXTENT_WARN:
        parts.append(f"the mesh sits {ratio:.3g} times its own size from the origin")
    if not parts:
        return ""
    return ("float32 precision: " + "; ".join(parts)
            + ". Renderers trace float32 vertices: move the mesh to the origin (or scale it) to measure "
              "the structure rather than the rounding.")


# --------------------------------------------------------------------------- bounds


def check_regular_file(path: str | Path, what: str = "mesh file") -> Path:
    """``path`` if it names a regular file (a link to one is fine); UserError otherwise."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise UserError(f"{p}: {what} not found. Check the path.") from None
    except OSError as exc:
        raise UserError(f"{p}: cannot read the {what} ({exc.strerror}). Check the path and its "
                        "permissions.") from None
    if stat.S_ISDIR(st.st_mode):
        raise UserError(f"{p}: is a directory, not a {what}. Name the file itself.")
    if not stat.S_ISREG(st.st_mode):
        kind = "a FIFO" if stat.S_ISFIFO(st.st_mode) else (
            "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file")
        raise UserError(f"{p}: is {kind}, not a regular {what}; raybench reads only regular files. "
                        "Copy the mesh to a file and name that.")
    return p
