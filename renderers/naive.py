"""``naive``: the paper's brute-force CPU renderer — every ray against every triangle.

Choices and reasons:

- **float32 Möller–Trumbore exactly as the paper** (``renderers._numba_tri.moller_trumbore``
  on triangles pre-packed as ``[p0, e1, e2]``): this is the baseline the paper's KD-tree is
  measured against, so it must not be cleverer than the paper's. It is *not* watertight: a ray
  through a shared edge can miss both triangles (``capabilities.robust_watertight`` is False in
  this, the default, mode).
- **numba, parallel over rays** (``prange``, all cores); each ray loops over all triangles.
- **Closest hit** keeps the first triangle with the strictly smallest t, so equal t resolves to
  the lowest prim id. **Any hit** (``occluded``) exits at the first triangle in [tmin, tmax].
- **Counters cost nothing when off**: the counter output is an array or None, so numba
  compiles one specialisation per type and prunes the counting code from the None one. ``Hits.tris`` is m for every ray (brute force tests every triangle); ``Hits.nodes``
  is None (there are no nodes). ``occluded_counts(rays)`` returns how many triangles each
  any-hit query tested before its early exit.
- **Two modes, two compiled kernel pairs** (``robust``): the fast mode is the paper's float32
  Möller–Trumbore above; ``robust=True`` runs the watertight test of Woop, Benthin & Wald
  (``renderers._watertight``, raw vertices ``[p0, p1, p2]``, ray shear set up once per ray), which
  cannot leak through shared edges or vertices, so ``capabilities_for`` declares
  ``robust_watertight``. Separate kernels rather than a flag tested per triangle: the fast mode
  pays nothing for the robust one's existence, and the speed–error trade is measured as is.
- **No acceleration structure**: ``BuildInfo.accel_bytes`` is 0 (the contract's value for brute
  force); the packed triangle array's size is reported as ``extra["packed_bytes"]``.

Parameters
----------
robust : bool, default False
    False: float32 Möller–Trumbore (the paper's; leaks through some shared edges and vertices).
    True: float32 watertight test (Woop et al. 2013): no leaks on closed meshes, slower.
"""
from __future__ import annotations

import time

import numba as nb
import numpy as np

from harness.contract import BuildInfo, Capabilities, Hits, Param, RayBatch, Renderer
from renderers._numba_tri import moller_trumbore, pack_triangles
from renderers._watertight import pack_vertices, ray_setup, watertight_pre
from renderers._robust import RobustMode
from scenes.model import Scene


@nb.njit(parallel=True, cache=True)
def _intersect_kernel(o, d, tmin, tmax, tri, out_t, out_prim, out_u, out_v, out_tris):
    """Closest hit. ``out_tris`` is an (N,) int32 array or None: numba compiles one
    specialisation per type and prunes the ``is not None`` branch, so counting is free when off."""
    n = o.shape[0]
    m = tri.shape[0]
    for r in nb.prange(n):
        ox = o[r, 0]
        oy = o[r, 1]
        oz = o[r, 2]
        dx = d[r, 0]
        dy = d[r, 1]
        dz = d[r, 2]
        lo = tmin[r]
        best_t = tmax[r]
        best_p = -1
        best_u = np.float32(0.0)
        best_v = np.float32(0.0)
        for i in range(m):
            hit, t, u, v = moller_trumbore(ox, oy, oz, dx, dy, dz, lo, best_t, tri, i)
            # moller_trumbore guarantees t <= best_t; strict < keeps the first (lowest id)
            # triangle on ties.
            if hit and (best_p < 0 or t < best_t):
                best_t = t
                best_p = i
                best_u = u
                best_v = v
        if best_p >= 0:
            out_t[r] = best_t
            out_prim[r] = best_p
            out_u[r] = best_u
            out_v[r] = best_v
        else:
            out_t[r] = np.float32(np.inf)
            out_prim[r] = -1
            out_u[r] = np.float32(0.0)
            out_v[r] = np.float32(0.0)
        if out_tris is not None:
            out_tris[r] = m


@nb.njit(parallel=True, cache=True)
def _occluded_kernel(o, d, tmin, tmax, tri, out, out_tris):
    """Any hit with early exit; ``out_tris`` as in ``_intersect_kernel``."""
    n = o.shape[0]
    m = tri.shape[0]
    for r in nb.prange(n):
        ox = o[r, 0]
        oy = o[r, 1]
        oz = o[r, 2]
        dx = d[r, 0]
        dy = d[r, 1]
        dz = d[r, 2]
        found = False
        tested = 0
        for i in range(m):
            tested += 1
            hit, t, u, v = moller_trumbore(ox, oy, oz, dx, dy, dz, tmin[r], tmax[r], tri, i)
            if hit:
                found = True
                break
        out[r] = found
        if out_tris is not None:
            out_tris[r] = tested


@nb.njit(parallel=True, cache=True)
def _intersect_kernel_wt(o, d, tmin, tmax, tri, out_t, out_prim, out_u, out_v, out_tris):
    """``_intersect_kernel`` with the watertight test; ``tri`` holds raw vertices [p0, p1, p2]."""
    n = o.shape[0]
    m = tri.shape[0]
    for r in nb.prange(n):
        ox = o[r, 0]
        oy = o[r, 1]
        oz = o[r, 2]
        lo = tmin[r]
        best_t = tmax[r]
        best_p = -1
        best_u = np.float32(0.0)
        best_v = np.float32(0.0)
        ok, kx, ky, kz, sx, sy, sz = ray_setup(d[r, 0], d[r, 1], d[r, 2])
        if ok:  # a zero direction hits nothing
            for i in range(m):
                hit, t, u, v = watertight_pre(ox, oy, oz, kx, ky, kz, sx, sy, sz, lo, best_t, tri, i)
                if hit and (best_p < 0 or t < best_t):
                    best_t = t
                    best_p = i
                    best_u = u
                    best_v = v
        if best_p >= 0:
            out_t[r] = best_t
            out_prim[r] = best_p
            out_u[r] = best_u
            out_v[r] = best_v
        else:
            out_t[r] = np.float32(np.inf)
            out_prim[r] = -1
            out_u[r] = np.float32(0.0)
            out_v[r] = np.float32(0.0)
        if out_tris is not None:
            out_tris[r] = m


@nb.njit(parallel=True, cache=True)
def _occluded_kernel_wt(o, d, tmin, tmax, tri, out, out_tris):
    """``_occluded_kernel`` with the watertight test."""
    n = o.shape[0]
    m = tri.shape[0]
    for r in nb.prange(n):
        ox = o[r, 0]
        oy = o[r, 1]
        oz = o[r, 2]
        found = False
        tested = 0
        ok, kx, ky, kz, sx, sy, sz = ray_setup(d[r, 0], d[r, 1], d[r, 2])
        if ok:
            for i in range(m):
                tested += 1
                hit, t, u, v = watertight_pre(ox, oy, oz, kx, ky, kz, sx, sy, sz, tmin[r], tmax[r], tri, i)
                if hit:
                    found = True
                    break
        out[r] = found
        if out_tris is not None:
            out_tris[r] = tested


class Naive(RobustMode, Renderer):
    __doc__ = __doc__
    name = "naive"
    capabilities = Capabilities(robust_watertight=False, counters=True, device="cpu", float64=False,
                                exact_tmin=True)
    PARAMS = {
        "robust": Param(bool, False, "watertight triangle test (Woop et al. 2013) instead of the "
                                     "paper's Möller–Trumbore: no leaks through shared edges, slower"),
    }

    def __init__(self, **params):
        super().__init__(**params)
        self._tri = None
        robust = self.params["robust"]
        self._kernels = (_intersect_kernel_wt, _occluded_kernel_wt) if robust else (_intersect_kernel,
                                                                                   _occluded_kernel)

    def build(self, scene: Scene) -> BuildInfo:
        start = time.perf_counter()
        pack = pack_vertices if self.params["robust"] else pack_triangles
        self._tri = pack(scene.vertices, scene.faces)
        return BuildInfo(build_s=time.perf_counter() - start, accel_bytes=0,
                         extra={"packed_bytes": int(self._tri.nbytes), "robust": self.params["robust"]})

    def _need_build(self):
        if self._tri is None:
            raise RuntimeError("naive: build(scene) must be called before intersect/occluded")

    def intersect(self, rays: RayBatch, counters: bool = False) -> Hits:
        self._need_build()
        n = len(rays)
        t = np.empty(n, np.float32)
        prim = np.empty(n, np.int32)
        u = np.empty(n, np.float32)
        v = np.empty(n, np.float32)
        tris = np.zeros(n, np.int32) if counters else None
        self._kernels[0](rays.origins, rays.directions, rays.tmin, rays.tmax, self._tri, t, prim, u, v, tris)
        return Hits(t, prim, u, v, None, tris)

    def occluded(self, rays: RayBatch) -> np.ndarray:
        return self.occluded_counts(rays, counters=False)[0]

    def occluded_counts(self, rays: RayBatch, counters: bool = True):
        """(occluded (N,) bool, triangles tested before the early exit (N,) int32 or None)."""
        self._need_build()
        n = len(rays)
        out = np.empty(n, np.bool_)
        tris = np.zeros(n, np.int32) if counters else None
        self._kernels[1](rays.origins, rays.directions, rays.tmin, rays.tmax, self._tri, out, tris)
        return out, tris
