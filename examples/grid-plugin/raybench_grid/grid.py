"""``grid``: a uniform grid over the scene, traversed cell by cell with 3D-DDA.

A third-party raybench renderer, packaged on its own (``examples/grid-plugin``): it imports
only numpy, numba, ``harness.contract`` and the scene model, and reaches raybench through the
``raybench.renderers`` entry point in its pyproject.toml.

Choices and their reasons
- **Resolution** (Cleary & Wyvill's heuristic): ``k = cbrt(density · N / volume)`` cells per
  unit length, so about ``density`` cells per triangle, each axis ``ceil(extent · k)`` cells,
  clamped to [1, max_cells]. A flat scene's zero extent would make the volume vanish; every
  extent used for the volume is at least ``max extent / max_cells``.
- **Binning by bounding box**: a triangle is listed in every cell its box (padded by 1e-6 of
  the scene's scale) overlaps. Conservative — a triangle may sit in cells it does not touch,
  which costs tests, never hits — and far simpler than exact triangle/box clipping.
- **Traversal** (Amanatides & Woo, "A Fast Voxel Traversal Algorithm", 1987): the ray is
  clipped to the grid's box, then steps to the neighbouring cell whose boundary it crosses
  first. A hit found in a cell is final once its t is not beyond the cell's exit: any triangle
  not tested yet is hit (if at all) in a later cell, further along. Triangles are tested once
  per cell they are listed in (no mailboxing: simpler, and the answer is the same).
- **Möller–Trumbore in float64** on float32 data, inclusive edges (u, v >= 0, u + v <= 1), so
  ``t`` is accurate to float32 rounding; not watertight (``robust_watertight=False``).
  Ties at equal t go to the lower triangle id, whatever order the cells list them in.
- Degenerate rays (zero-length or non-finite direction, non-finite origin) miss; a zero
  direction component never divides (its slab is tested as an interval).

Parameters
----------
density : float in [0.01, 100], default 2.0
    Target cells per triangle.
max_cells : int in [1, 512], default 128
    Most cells along one axis.

Counters: ``Hits.nodes`` = cells visited, ``Hits.tris`` = triangle tests.
"""
from __future__ import annotations

import math
import time

import numba as nb
import numpy as np

from harness.contract import BuildInfo, Capabilities, Hits, Param, RayBatch, Renderer
from scenes.model import Scene


@nb.njit(cache=True)
def _bin(tri, lo, cell, res, pad):
    """CSR lists (start (C+1,), items) of the triangles whose padded box overlaps each cell."""
    m = tri.shape[0]
    nx, ny, nz = res[0], res[1], res[2]
    rng = np.empty((m, 6), np.int64)
    counts = np.zeros(nx * ny * nz + 1, np.int64)
    for i in range(m):
        for a in range(3):
            mn = min(tri[i, a], tri[i, 3 + a], tri[i, 6 + a]) - pad
            mx = max(tri[i, a], tri[i, 3 + a], tri[i, 6 + a]) + pad
            c0 = int(math.floor((mn - lo[a]) / cell[a]))
            c1 = int(math.floor((mx - lo[a]) / cell[a]))
            rng[i, a] = min(max(c0, 0), res[a] - 1)
            rng[i, 3 + a] = min(max(c1, 0), res[a] - 1)
        for x in range(rng[i, 0], rng[i, 3] + 1):
            for y in range(rng[i, 1], rng[i, 4] + 1):
                for z in range(rng[i, 2], rng[i, 5] + 1):
                    counts[(x * ny + y) * nz + z + 1] += 1
    start = np.cumsum(counts)
    items = np.empty(start[-1], np.int32)
    fill = start[:-1].copy()
    for i in range(m):
        for x in range(rng[i, 0], rng[i, 3] + 1):
            for y in range(rng[i, 1], rng[i, 4] + 1):
                for z in range(rng[i, 2], rng[i, 5] + 1):
                    c = (x * ny + y) * nz + z
                    items[fill[c]] = i
                    fill[c] += 1
    return start, items


@nb.njit(inline="always", cache=True)
def _mt(tri, i, ox, oy, oz, dx, dy, dz):
    """Möller–Trumbore in float64: (hit, t, u, v) of triangle row ``tri[i]``, t unbounded."""
    e1x = tri[i, 3] - tri[i, 0]
    e1y = tri[i, 4] - tri[i, 1]
    e1z = tri[i, 5] - tri[i, 2]
    e2x = tri[i, 6] - tri[i, 0]
    e2y = tri[i, 7] - tri[i, 1]
    e2z = tri[i, 8] - tri[i, 2]
    px = dy * e2z - dz * e2y
    py = dz * e2x - dx * e2z
    pz = dx * e2y - dy * e2x
    det = e1x * px + e1y * py + e1z * pz
    if det == 0.0 or not np.isfinite(det):
        return False, 0.0, 0.0, 0.0
    inv = 1.0 / det
    sx = ox - tri[i, 0]
    sy = oy - tri[i, 1]
    sz = oz - tri[i, 2]
    u = (sx * px + sy * py + sz * pz) * inv
    if u < 0.0 or u > 1.0:
        return False, 0.0, 0.0, 0.0
    qx = sy * e1z - sz * e1y
    qy = sz * e1x - sx * e1z
    qz = sx * e1y - sy * e1x
    v = (dx * qx + dy * qy + dz * qz) * inv
    if v < 0.0 or u + v > 1.0:
        return False, 0.0, 0.0, 0.0
    t = (e2x * qx + e2y * qy + e2z * qz) * inv
    return True, t, u, v


@nb.njit(cache=True)
def _trace(tri, lo, hi, cell, res, start, items, o, d, tmin, tmax, any_hit, out_t, out_p, out_u, out_v,
           nodes, tris):
    for r in range(o.shape[0]):
        out_t[r] = np.inf
        out_p[r] = -1
        out_u[r] = 0.0
        out_v[r] = 0.0
        nodes[r] = 0
        tris[r] = 0
        ox, oy, oz = np.float64(o[r, 0]), np.float64(o[r, 1]), np.float64(o[r, 2])
        dx, dy, dz = np.float64(d[r, 0]), np.float64(d[r, 1]), np.float64(d[r, 2])
        if not (np.isfinite(ox) and np.isfinite(oy) and np.isfinite(oz)
                and np.isfinite(dx) and np.isfinite(dy) and np.isfinite(dz)):
            continue
        if dx == 0.0 and dy == 0.0 and dz == 0.0:
            continue
        t0 = np.float64(tmin[r])
        t1 = np.float64(tmax[r])
        orig = (ox, oy, oz)
        dirs = (dx, dy, dz)
        ok = True
        for a in range(3):
            if dirs[a] == 0.0:
                if orig[a] < lo[a] or orig[a] > hi[a]:
                    ok = False
            else:
                ta = (lo[a] - orig[a]) / dirs[a]
                tb = (hi[a] - orig[a]) / dirs[a]
                if ta > tb:
                    ta, tb = tb, ta
                t0 = max(t0, ta)
                t1 = min(t1, tb)
        if not ok or not (t0 <= t1):
            continue
        # First cell, and the DDA state per axis.
        idx = np.empty(3, np.int64)
        step = np.empty(3, np.int64)
        tnext = np.empty(3, np.float64)
        tdelta = np.empty(3, np.float64)
        for a in range(3):
            p = orig[a] + t0 * dirs[a]
            c = int(math.floor((p - lo[a]) / cell[a]))
            c = min(max(c, 0), res[a] - 1)
            idx[a] = c
            if dirs[a] > 0.0:
                step[a] = 1
                tnext[a] = (lo[a] + (c + 1) * cell[a] - orig[a]) / dirs[a]
                tdelta[a] = cell[a] / dirs[a]
            elif dirs[a] < 0.0:
                step[a] = -1
                tnext[a] = (lo[a] + c * cell[a] - orig[a]) / dirs[a]
                tdelta[a] = -cell[a] / dirs[a]
            else:
                step[a] = 0
                tnext[a] = np.inf
                tdelta[a] = np.inf
        lo_t = np.float64(tmin[r])
        best = np.float64(tmax[r])
        bp, bu, bv = -1, 0.0, 0.0
        while True:
            nodes[r] += 1
            c = (idx[0] * res[1] + idx[1]) * res[2] + idx[2]
            for k in range(start[c], start[c + 1]):
                i = items[k]
                tris[r] += 1
                hit, t, u, v = _mt(tri, i, ox, oy, oz, dx, dy, dz)
                if hit and t >= lo_t and (t < best or (t == best and (bp < 0 or i < bp))):
                    best, bp, bu, bv = t, i, u, v
            if bp >= 0 and any_hit:
                break
            a = 0
            if tnext[1] < tnext[a]:
                a = 1
            if tnext[2] < tnext[a]:
                a = 2
            texit = tnext[a]
            if (bp >= 0 and best <= texit) or texit > t1:
                break
            idx[a] += step[a]
            if idx[a] < 0 or idx[a] >= res[a]:
                break
            tnext[a] += tdelta[a]
        if bp >= 0:
            out_t[r] = best
            out_p[r] = bp
            out_u[r] = bu
            out_v[r] = bv


class UniformGrid(Renderer):
    """A uniform grid with 3D-DDA traversal (module docstring)."""

    name = "grid"
    capabilities = Capabilities(robust_watertight=False, counters=True, device="cpu", float64=False,
                                exact_tmin=True)
    PARAMS = {
        "density": Param(float, 2.0, "target cells per triangle", minimum=0.01, maximum=100.0),
        "max_cells": Param(int, 128, "most cells along one axis", minimum=1, maximum=512),
    }

    def __init__(self, **params):
        super().__init__(**params)
        self._grid = None

    def build(self, scene: Scene) -> BuildInfo:
        t_start = time.perf_counter()
        tri = np.ascontiguousarray(scene.vertices[scene.faces].reshape(-1, 9), np.float64)
        lo, hi = (np.asarray(b, np.float64) for b in scene.bounds())
        scale = float(np.max(np.abs(np.concatenate([lo, hi]))) + np.max(hi - lo)) or 1.0
        pad = 1e-6 * scale
        lo, hi = lo - pad, hi + pad
        ext = hi - lo
        cap = self.params["max_cells"]
        vol_ext = np.maximum(ext, ext.max() / cap)
        k = (self.params["density"] * max(len(tri), 1) / float(np.prod(vol_ext))) ** (1 / 3)
        res = np.clip(np.ceil(ext * k), 1, cap).astype(np.int64)
        cell = ext / res
        start, items = _bin(tri, lo, cell, res, pad)
        self._grid = (tri, lo, hi, cell, res, start, items)
        return BuildInfo(build_s=time.perf_counter() - t_start,
                         accel_bytes=int(start.nbytes + items.nbytes), nodes=int(np.prod(res)),
                         leaves=int(np.prod(res)), empty_leaves=int(np.count_nonzero(np.diff(start) == 0)),
                         tri_refs=int(len(items)), mean_leaf_tris=float(len(items) / np.prod(res)),
                         extra={"resolution": [int(x) for x in res]})

    def _run(self, rays: RayBatch, any_hit: bool):
        if self._grid is None:
            raise RuntimeError("grid: build() must be called before intersect()/occluded()")
        n = len(rays)
        t = np.empty(n, np.float64)
        p = np.empty(n, np.int32)
        u = np.empty(n, np.float64)
        v = np.empty(n, np.float64)
        nodes = np.empty(n, np.int32)
        tris = np.empty(n, np.int32)
        _trace(*self._grid, rays.origins, rays.directions, rays.tmin, rays.tmax, any_hit, t, p, u, v, nodes, tris)
        return t, p, u, v, nodes, tris

    def intersect(self, rays: RayBatch, counters: bool = False) -> Hits:
        t, p, u, v, nodes, tris = self._run(rays, False)
        f32 = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
        return Hits(f32(t), p, f32(u), f32(v), nodes if counters else None, tris if counters else None)

    def occluded(self, rays: RayBatch) -> np.ndarray:
        return self._run(rays, True)[1] >= 0
