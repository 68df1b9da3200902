"""Float32 watertight ray/triangle test (Woop, Benthin & Wald, JCGT 2013) for a ``robust`` mode.

A drop-in alternative to ``renderers._numba_tri.moller_trumbore`` for renderers that want to stop
leaking through shared edges and vertices (hard cases ``edges_cube``, ``edges_sphere``,
``needle_fan``, where float32 Möller–Trumbore lets rays from inside closed meshes escape). Not a
plugin: ``naive`` and ``kd-cpu`` call it in their ``robust`` mode.

Inputs differ from ``moller_trumbore`` in one way: triangles are **raw vertices**, rows
``[p0, p1, p2]`` of ``pack_vertices(vertices, faces) -> (m, 9) float32``, because watertightness
needs every vertex transformed on its own (an edge ``p1 - p0`` precomputed per triangle is
rounded differently in the two triangles that share it).

Why it cannot leak:
- The ray's dominant axis becomes z (``kz``), the other two are permuted keeping the winding
  (``kx``, ``ky`` swapped when d[kz] < 0), and vertices are translated to the origin and sheared
  so the ray is the +z axis. A shared vertex goes through exactly the same float operations in
  every triangle that uses it, so it lands on bit-identical 2-D coordinates.
- The edge function of edge (P, Q) is ``Px*Qy - Py*Qx``; the neighbour evaluates the same two
  products in the other order, and IEEE subtraction is exactly antisymmetric, so the two
  triangles see exactly opposite signs: a ray cannot pass between them.
- An edge function that rounds to exactly 0.0 is recomputed in float64 (the paper's fallback),
  where it is exact for float32 inputs' products; a remaining 0 counts as inside (two-sided test:
  miss only if some edge function is < 0 and some > 0), so a ray through an edge or vertex hits
  at least one of the triangles sharing it. A zero determinant (ray in the triangle's plane,
  degenerate triangle) is a miss.
- It relies on the compiler not contracting ``a*b - c*d`` into an FMA: numba without
  ``fastmath`` does not. (An OpenCL port must build without ``-cl-mad-enable`` and use
  ``#pragma OPENCL FP_CONTRACT OFF``.)

NaN safety: the dominant axis is the largest |d| component, so the divisions never see a zero
unless the whole direction is zero (then ``ray_setup`` returns ok=False); every rejection is
written as ``not (lo <= x <= hi)`` so a NaN rejects.

Functions
---------
pack_vertices(vertices, faces) -> (m, 9) float32 rows [p0, p1, p2]
ray_setup(dx, dy, dz) -> (ok, kx, ky, kz, sx, sy, sz): once per ray
ray_prepare(dx, dy, dz, robust) -> the same tuple: ``ray_setup`` when ``robust`` (a compile-time
    constant), else (True, 0, 1, 2, dx, dy, dz), so one kernel serves both triangle tests
watertight_pre(ox, oy, oz, kx, ky, kz, sx, sy, sz, tmin, tmax, tri, i) -> (hit, t, u, v)
watertight(ox, oy, oz, dx, dy, dz, tmin, tmax, tri, i) -> (hit, t, u, v): same call shape as
    ``moller_trumbore`` (does the setup per call; hoist ``ray_setup`` out of triangle loops)
All float arguments float32; (hit, t, u, v) = (bool, float32, float32, float32) with
u, v the barycentric weights of p1, p2 (the contract's convention); a hit needs tmin <= t <= tmax.
"""
from __future__ import annotations

import numba as nb
import numpy as np

_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_MISS_T = np.float32(np.inf)


def pack_vertices(vertices: np.ndarray, faces: np.ndarray, order: np.ndarray | None = None) -> np.ndarray:
    """(m, 9) float32 C-contiguous rows [p0, p1, p2] of the triangles ``faces[order]`` (every
    triangle, in order, when ``order`` is None); gathered in passes (``renderers._pack``)."""
    from renderers._pack import pack_corners

    return pack_corners(vertices, faces, order)


@nb.njit(inline="always", cache=True)
def ray_setup(dx, dy, dz):
    """Per-ray shear constants: (ok, kx, ky, kz, sx, sy, sz), all float32; ok=False for d = 0."""
    ax = abs(dx)
    ay = abs(dy)
    az = abs(dz)
    if not (ax > _F0 or ay > _F0 or az > _F0):  # zero or NaN direction
        return False, 0, 1, 2, _F0, _F0, _F0
    kz = 0
    if ay > ax:
        kz = 1
        if az > ay:
            kz = 2
    elif az > ax:
        kz = 2
    kx = kz + 1
    if kx == 3:
        kx = 0
    ky = kx + 1
    if ky == 3:
        ky = 0
    d = (dx, dy, dz)
    dkz = d[kz]
    if dkz < _F0:  # keep the winding, so the sign of the edge functions is consistent
        kx, ky = ky, kx
    sx = np.float32(d[kx] / dkz)
    sy = np.float32(d[ky] / dkz)
    sz = np.float32(_F1 / dkz)
    return True, kx, ky, kz, sx, sy, sz


@nb.njit(inline="always", cache=True)
def watertight_pre(ox, oy, oz, kx, ky, kz, sx, sy, sz, tmin, tmax, tri, i):
    """Intersect a ray (set up by ``ray_setup``) with raw-vertex triangle ``i``: (hit, t, u, v)."""
    a = (tri[i, 0] - ox, tri[i, 1] - oy, tri[i, 2] - oz)
    b = (tri[i, 3] - ox, tri[i, 4] - oy, tri[i, 5] - oz)
    c = (tri[i, 6] - ox, tri[i, 7] - oy, tri[i, 8] - oz)
    akz = a[kz]
    bkz = b[kz]
    ckz = c[kz]
    axs = a[kx] - sx * akz
    ays = a[ky] - sy * akz
    bxs = b[kx] - sx * bkz
    bys = b[ky] - sy * bkz
    cxs = c[kx] - sx * ckz
    cys = c[ky] - sy * ckz
    U = cxs * bys - cys * bxs
    V = axs * cys - ays * cxs
    W = bxs * ays - bys * axs
    if U == _F0 or V == _F0 or W == _F0:
        # The paper's fallback: float32 products of float32 inputs are exact in float64.
        U = np.float32(np.float64(cxs) * np.float64(bys) - np.float64(cys) * np.float64(bxs))
        V = np.float32(np.float64(axs) * np.float64(cys) - np.float64(ays) * np.float64(cxs))
        W = np.float32(np.float64(bxs) * np.float64(ays) - np.float64(bys) * np.float64(axs))
    if (U < _F0 or V < _F0 or W < _F0) and (U > _F0 or V > _F0 or W > _F0):
        return False, _MISS_T, _F0, _F0
    det = U + V + W
    if not (det != _F0):  # zero or NaN
        return False, _MISS_T, _F0, _F0
    az_ = sz * akz
    bz_ = sz * bkz
    cz_ = sz * ckz
    T = U * az_ + V * bz_ + W * cz_
    inv = _F1 / det
    t = T * inv
    if not (t >= tmin and t <= tmax):
        return False, _MISS_T, _F0, _F0
    return True, t, V * inv, W * inv


@nb.njit(inline="always", cache=True)
def watertight(ox, oy, oz, dx, dy, dz, tmin, tmax, tri, i):
    """``moller_trumbore``-shaped call: (hit, t, u, v) of the ray and raw-vertex triangle ``i``."""
    ok, kx, ky, kz, sx, sy, sz = ray_setup(dx, dy, dz)
    if not ok:
        return False, _MISS_T, _F0, _F0
    return watertight_pre(ox, oy, oz, kx, ky, kz, sx, sy, sz, tmin, tmax, tri, i)


@nb.njit(inline="always", cache=True)
def ray_prepare(dx, dy, dz, robust):
    """Once per ray, the constants of the mode's triangle test: with ``robust``, ``ray_setup``'s
    (ok, kx, ky, kz, sx, sy, sz) for ``watertight_pre``; without, (True, 0, 1, 2, dx, dy, dz),
    the direction as ``moller_trumbore`` takes it. ``robust`` is a compile-time constant at
    every call site, so the fast mode keeps none of the setup."""
    if robust:
        return ray_setup(dx, dy, dz)
    return True, 0, 1, 2, dx, dy, dz
