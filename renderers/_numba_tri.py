"""Shared numba ray/triangle kernels (float32 Möller–Trumbore), used by ``naive``, ``kd-cpu`` and
``bvh-cpu``.

``moller_trumbore_select`` is the same test with the early exits folded into one branch;
``leaf_hits`` is the one-ray leaf loop of the tree renderers (either triangle test, the tie rule),
``ray_start`` the per-ray setup before their first node.

Triangles are pre-packed as ``(m, 9) float32`` rows ``[p0, e1 = p1 - p0, e2 = p2 - p0]``: one
cache line per triangle and no per-test subtraction (the paper recomputes edges every test).

Every rejection test is written as ``not (lo <= x <= hi)`` rather than ``x < lo or x > hi`` so
that a NaN (from a determinant that underflows to a subnormal) rejects the hit instead of
slipping through both comparisons.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from renderers._pack import pack_edges
from renderers._watertight import ray_prepare, watertight_pre


def pack_triangles(vertices: np.ndarray, faces: np.ndarray, order: np.ndarray | None = None) -> np.ndarray:
    """(m, 9) float32 rows [p0, p1 - p0, p2 - p0] of the triangles ``faces[order]`` (every
    triangle, in order, when ``order`` is None), the differences taken in float32."""
    return pack_edges(vertices, faces, order)


@nb.njit(inline="always", cache=True)
def load_triangle(tri, i):
    """Row ``i`` of a packed triangle array as nine scalars (p0x, p0y, p0z, e1x, ..., e2z)."""
    return (tri[i, 0], tri[i, 1], tri[i, 2], tri[i, 3], tri[i, 4], tri[i, 5],
            tri[i, 6], tri[i, 7], tri[i, 8])


@nb.njit(inline="always", fastmath=False, cache=True)
def moller_trumbore(ox, oy, oz, dx, dy, dz, tmin, tmax, tri, i):
    """Intersect one ray with packed triangle ``i``.

    Returns (hit, t, u, v) as (bool, float32, float32, float32); a hit requires
    tmin <= t <= tmax. Parallel rays (det == 0) miss.
    """
    p0x, p0y, p0z, e1x, e1y, e1z, e2x, e2y, e2z = load_triangle(tri, i)
    # pvec = d x e2
    px = dy * e2z - dz * e2y
    py = dz * e2x - dx * e2z
    pz = dx * e2y - dy * e2x
    det = e1x * px + e1y * py + e1z * pz
    if det == np.float32(0.0):
        return False, np.float32(np.inf), np.float32(0.0), np.float32(0.0)
    inv = np.float32(1.0) / det
    tx = ox - p0x
    ty = oy - p0y
    tz = oz - p0z
    u = (tx * px + ty * py + tz * pz) * inv
    if not (u >= np.float32(0.0) and u <= np.float32(1.0)):
        return False, np.float32(np.inf), np.float32(0.0), np.float32(0.0)
    # qvec = tvec x e1
    qx = ty * e1z - tz * e1y
    qy = tz * e1x - tx * e1z
    qz = tx * e1y - ty * e1x
    v = (dx * qx + dy * qy + dz * qz) * inv
    if not (v >= np.float32(0.0) and u + v <= np.float32(1.0)):
        return False, np.float32(np.inf), np.float32(0.0), np.float32(0.0)
    t = (e2x * qx + e2y * qy + e2z * qz) * inv
    if not (t >= tmin and t <= tmax):
        return False, np.float32(np.inf), np.float32(0.0), np.float32(0.0)
    return True, t, u, v


@nb.njit(inline="always", fastmath=False, cache=True)
def mt_candidate(ox, oy, oz, dx, dy, dz, p0x, p0y, p0z, e1x, e1y, e1z, e2x, e2y, e2z):
    """The branch-free core of ``moller_trumbore_select`` on one triangle's loaded rows:
    (inside, t, u, v), ``inside`` = det != 0 and (u, v) in the triangle; the caller adds its t
    window. Kept apart so that kd-cpu's 16-lane packet loop (where the triangle is loaded once
    for all lanes and the window is per lane) runs the very same operations."""
    px = dy * e2z - dz * e2y
    py = dz * e2x - dx * e2z
    pz = dx * e2y - dy * e2x
    det = e1x * px + e1y * py + e1z * pz
    nonzero = det != np.float32(0.0)
    inv = np.float32(1.0) / (det if nonzero else np.float32(1.0))
    tx = ox - p0x
    ty = oy - p0y
    tz = oz - p0z
    u = (tx * px + ty * py + tz * pz) * inv
    qx = ty * e1z - tz * e1y
    qy = tz * e1x - tx * e1z
    qz = tx * e1y - ty * e1x
    v = (dx * qx + dy * qy + dz * qz) * inv
    t = (e2x * qx + e2y * qy + e2z * qz) * inv
    inside = (nonzero & (u >= np.float32(0.0)) & (u <= np.float32(1.0)) & (v >= np.float32(0.0))
              & (u + v <= np.float32(1.0)))
    return inside, t, u, v


@nb.njit(inline="always", fastmath=False, cache=True)
def replaces_best(inside, t, p, tmin, best_t, best_p):
    """Whether candidate (inside, t, prim p) from ``mt_candidate`` becomes a lane's closest hit,
    branch-free: inside, t in [tmin, best_t], and the lowest (t, prim) so far (best_p < 0: none
    yet). One rule for kd-cpu's packet loops, so that each replays the single-ray choice.
    bvh-cpu's packet loop writes the same expression inline: called there, this helper
    compiled to a slower lane loop."""
    return (inside & (t >= tmin) & (t <= best_t)
            & ((best_p < np.float32(0.0)) | (t < best_t) | (p < best_p)))


@nb.njit(inline="always", fastmath=False, cache=True)
def moller_trumbore_select(ox, oy, oz, dx, dy, dz, tmin, tmax, tri, i):
    """``moller_trumbore`` with one branch instead of four: every quantity is computed and the
    rejection tests are combined with ``&``, so that a leaf's short loop of tests does not
    mispredict on each early exit (kd-cpu on the dragon spends less time per ray with it).

    Same arguments and results, bit for bit: a hit computes t, u, v with the same operations in
    the same order, and a miss returns (False, inf, 0, 0). ``det == 0`` divides by 1 instead (the
    hit is rejected anyway), so no caller's error model sees a division by zero; a NaN anywhere
    fails its comparison and rejects.
    """
    p0x, p0y, p0z, e1x, e1y, e1z, e2x, e2y, e2z = load_triangle(tri, i)
    inside, t, u, v = mt_candidate(ox, oy, oz, dx, dy, dz, p0x, p0y, p0z, e1x, e1y, e1z, e2x, e2y, e2z)
    if inside & (t >= tmin) & (t <= tmax):
        return True, t, u, v
    return False, np.float32(np.inf), np.float32(0.0), np.float32(0.0)


@nb.njit(inline="always", error_model="numpy", cache=True)
def ray_start(dx, dy, dz, robust):
    """Once per ray, what a tree's one-ray traversal needs before its first node: (ok, kx, ky,
    kz, sx, sy, sz, ix, iy, iz), the mode's triangle-test constants for ``leaf_hits``
    (``renderers._watertight.ray_prepare``; ok is False only in robust mode, for a zero
    direction, which hits nothing) and 1/d per axis (±inf for a zero component)."""
    ok, kx, ky, kz, sx, sy, sz = ray_prepare(dx, dy, dz, robust)
    one = np.float32(1.0)
    return ok, kx, ky, kz, sx, sy, sz, one / dx, one / dy, one / dz


@nb.njit(inline="always", cache=True)
def leaf_hits(ox, oy, oz, dx, dy, dz, kx, ky, kz, sx, sy, sz, tmin, first, n, ltri, lprim,
              best_t, best_p, best_u, best_v, any_hit, robust):
    """One ray against triangles [first, first + n) of a tree's packed leaf arrays (``ltri``
    rows, ``lprim`` their ids): the updated best (t, prim, u, v) and whether the search is over
    (``any_hit`` and something was hit; the hit is then returned). ``robust`` (a compile-time
    constant): the watertight test on raw vertices with the ray's shear (kx .. sz from
    ``renderers._watertight.ray_setup``), else Möller–Trumbore on [p0, e1, e2] rows. Each test
    is clipped to [tmin, best t], and a hit at the same t replaces the best one only with a
    lower triangle id, so the answer is the lowest (t, prim) whatever order the leaves come in."""
    for j in range(first, first + n):
        if robust:
            hit, t, u, v = watertight_pre(ox, oy, oz, kx, ky, kz, sx, sy, sz, tmin, best_t, ltri, j)
        else:
            hit, t, u, v = moller_trumbore_select(ox, oy, oz, dx, dy, dz, tmin, best_t, ltri, j)
        if hit:
            p = lprim[j]
            if any_hit:
                return t, p, u, v, True
            if best_p < 0 or t < best_t or p < best_p:
                best_t = t
                best_p = p
                best_u = u
                best_v = v
    return best_t, best_p, best_u, best_v, False
