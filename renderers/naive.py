"""``naive``: the paper's brute-force CPU renderer — every ray against every triangle.

The baseline the paper's KD-tree is measured against: a numba kernel, parallel over rays, tests
each ray against all triangles with the paper's float32 Möller–Trumbore, keeping the closest hit
(``intersect``) or stopping at the first (``occluded``). ``robust=True`` runs the watertight test
instead, which cannot leak through shared edges or vertices.

Choices and reasons
- **Float32 Möller–Trumbore exactly as the paper** (``renderers._numba_tri.moller_trumbore`` on
  triangles pre-packed as ``[p0, e1, e2]``): the baseline must not be cleverer than the paper's.
  It is not watertight: a ray through a shared edge can miss both triangles, so the default mode
  does not declare ``robust_watertight``.
- **Numba, parallel over rays** (``prange``, all cores); each ray loops over all triangles.
- **Closest hit** keeps the first triangle with the strictly smallest t, so equal t resolves to
  the lowest prim id; **any hit** exits at the first triangle in [tmin, tmax].
- **Robust mode**: the watertight test of Woop, Benthin & Wald (``renderers._watertight``, raw
  vertices ``[p0, p1, p2]``, ray shear set up once per ray); ``capabilities_for`` then declares
  ``robust_watertight``.
- **One kernel per traversal**: closest hit and any hit are one kernel source each, built per
  mode by a factory that makes ``robust`` a closure constant, so the fast kernel contains only the
  paper's test and both stay in numba's on-disk cache. A flag tested per triangle was rejected
  (the fast mode would pay for the robust one), and so were ``numba.literally`` (it re-types the
  kernel on every call) and the test as a function argument (it defeats the cache).
- **Counters cost nothing when off**: the counter output is an array or None, so numba compiles
  one specialisation per type and prunes the counting code from the None one. ``Hits.tris`` is
  the triangle count for every ray (brute force tests them all); ``Hits.nodes`` is None (there are
  no nodes). ``occluded_counts(rays)`` returns how many triangles each any-hit query tested
  before its early exit.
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
from renderers._watertight import pack_vertices, ray_prepare, watertight_pre
from renderers._robust import RobustMode
from scenes.model import Scene


# The two modes are one kernel source each, built by a factory with ``robust`` as a closure
# constant: numba folds ``if robust`` away, so the fast kernel holds only the paper's test, and
# its on-disk cache keys a closure by its captured values, so both variants are cached. Rejected:
# ``numba.literally(robust)`` (cached, but every call re-runs type inference before it finds the
# literal overload, which costs more than tracing a small batch) and the triangle test passed as
# a function argument (a kernel with a dispatcher-typed argument misses the cache in every new
# process and recompiles).


@nb.njit(inline="always", cache=True)
def _ray(o, d, r, robust):
    """Ray ``r``'s origin and the constants of its triangle test (``ray_prepare``)."""
    ok, kx, ky, kz, sx, sy, sz = ray_prepare(d[r, 0], d[r, 1], d[r, 2], robust)
    return ok, o[r, 0], o[r, 1], o[r, 2], kx, ky, kz, sx, sy, sz


@nb.njit(inline="always", cache=True)
def _test(ox, oy, oz, kx, ky, kz, sx, sy, sz, tmin, tmax, tri, i, robust):
    """(hit, t, u, v) of triangle ``i``: watertight on raw vertices, or the paper's
    Möller–Trumbore on packed edges (``sx, sy, sz`` is then the direction)."""
    if robust:
        return watertight_pre(ox, oy, oz, kx, ky, kz, sx, sy, sz, tmin, tmax, tri, i)
    return moller_trumbore(ox, oy, oz, sx, sy, sz, tmin, tmax, tri, i)


def _closest_hit_kernel(robust: bool):
    @nb.njit(parallel=True, cache=True)
    def closest_hit(o, d, tmin, tmax, tri, out_t, out_prim, out_u, out_v, out_tris):
        """Closest hit of every ray. ``out_tris`` is an (N,) int32 array or None: numba compiles
        one specialisation per type and prunes the ``is not None`` branch, so counting is free
        when off."""
        m = tri.shape[0]
        for r in nb.prange(o.shape[0]):
            ok, ox, oy, oz, kx, ky, kz, sx, sy, sz = _ray(o, d, r, robust)
            lo = tmin[r]
            best_t = tmax[r]
            best_p = -1
            best_u = np.float32(0.0)
            best_v = np.float32(0.0)
            if ok:  # a zero direction hits nothing in the watertight test
                for i in range(m):
                    hit, t, u, v = _test(ox, oy, oz, kx, ky, kz, sx, sy, sz, lo, best_t, tri, i, robust)
                    # the test guarantees t <= best_t; strict < keeps the first (lowest id)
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

    return closest_hit


def _any_hit_kernel(robust: bool):
    @nb.njit(parallel=True, cache=True)
    def any_hit(o, d, tmin, tmax, tri, out, out_tris):
        """Any hit with early exit; ``out_tris`` (triangles tested) as in the closest-hit kernel."""
        for r in nb.prange(o.shape[0]):
            ok, ox, oy, oz, kx, ky, kz, sx, sy, sz = _ray(o, d, r, robust)
            found = False
            tested = 0
            if ok:
                for i in range(tri.shape[0]):
                    tested += 1
                    hit, t, u, v = _test(ox, oy, oz, kx, ky, kz, sx, sy, sz, tmin[r], tmax[r], tri, i,
                                         robust)
                    if hit:
                        found = True
                        break
            out[r] = found
            if out_tris is not None:
                out_tris[r] = tested

    return any_hit


_KERNELS = {robust: (_closest_hit_kernel(robust), _any_hit_kernel(robust)) for robust in (False, True)}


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
        self._kernels = _KERNELS[self.params["robust"]]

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
        self._kernels[0](*rays.kernel_arrays(), self._tri, t, prim, u, v, tris)
        return Hits(t, prim, u, v, None, tris)

    def occluded(self, rays: RayBatch) -> np.ndarray:
        return self.occluded_counts(rays, counters=False)[0]

    def occluded_counts(self, rays: RayBatch, counters: bool = True):
        """(occluded (N,) bool, triangles tested before the early exit (N,) int32 or None)."""
        self._need_build()
        n = len(rays)
        out = np.empty(n, np.bool_)
        tris = np.zeros(n, np.int32) if counters else None
        self._kernels[1](*rays.kernel_arrays(), self._tri, out, tris)
        return out, tris
