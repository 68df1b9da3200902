"""``oracle``: the float64 watertight reference renderer that decides disputes.

Every other renderer is checked against this one, so its choices favour being right over being
fast: a float64 watertight ray/triangle test, reached through a conservative BVH that never
prunes a true hit (or by brute force). Hits carry float64 t, u, v; counters are not provided
(``capabilities.counters`` is False).

Choices and reasons

- **Watertight ray/triangle test** (Woop, Benthin & Wald, "Watertight Ray/Triangle
  Intersection", JCGT 2013). The ray's dominant axis becomes z, the other two are permuted so
  the winding is kept, and the triangle's vertices are translated to the ray origin and sheared
  so the ray is the +z axis. The hit test is then three 2-D edge functions at the origin.
  Because every vertex is transformed once per ray (independently of the triangle it belongs
  to) and an edge function of the edge (P, Q) is ``Px*Qy - Py*Qx``, the neighbour triangle
  computes exactly the negated value for the same edge: a ray can never pass between them.
- **Everything in float64.** float32 vertices and rays convert to float64 exactly; the
  translation ``p - o`` of two float32 values is exact in float64 for all but absurd exponent
  ranges, so the shear is the first rounding step.
- **Tie rule for edge functions (documented, consistent):** an edge function that is exactly
  0.0 counts as *inside* for either winding (the paper's two-sided test: miss only if some
  edge function is < 0 and some is > 0). A ray through a shared edge or vertex therefore hits
  every triangle that touches that point, never none. We do not recompute zero edge functions
  in higher precision: the watertightness argument above needs only the exact antisymmetry,
  and a zero in float64 is already far below any float32 renderer's error. A zero
  determinant (ray in the triangle's plane, or a degenerate triangle) is a miss.
- **Closest-hit ties:** two triangles at exactly the same t (a ray through a shared edge)
  resolve to the **lowest prim id**, whatever the traversal order.
- **tmin/tmax exactly:** a hit needs ``tmin <= t <= tmax`` with t in float64 and the
  float32 bounds converted exactly.
- **Degenerate rays:** the dominant axis is the component of largest magnitude, so it is never
  a zero component; a zero-length or non-finite direction, or a non-finite origin, is a miss.
  Zero and -0.0 components give infinite slab reciprocals, handled without NaN.
- **Conservative BVH for speed only.** Real meshes (200k triangles, 262k rays) are too slow
  brute force, so by default a BVH (median split on the longest centroid axis, 4 triangles per
  leaf) prunes work. It must never prune a true hit: boxes are exact float64 bounds of the
  float32 vertices, and every slab test pads the box outward by ``1e-9 * (scene scale + |o|)``
  (six orders of magnitude above the float64 error of the triangle test) and widens the
  resulting t-interval by a relative 1e-12 (pbrt's 1 + 2γ(3) idea with margin); a NaN from
  ``0 * inf`` (origin on a slab plane, zero direction component) never prunes.
  ``brute=True`` tests every triangle and is what the tests compare the BVH against.

Parameters
----------
brute : bool, default False
    Test every ray against every triangle (no BVH). Slow; for cross-checking the BVH.
leaf_size : int ≥ 1, default 4
    Maximum triangles per BVH leaf (ignored when brute).
"""
from __future__ import annotations

import time

import numba as nb
import numpy as np

from harness.contract import BuildInfo, Capabilities, Hits, Param, RayBatch, Renderer
from scenes.model import Scene

_PAD_REL = 1e-9    # spatial box padding relative to (scene scale + |origin|)
_T_WIDEN = 1e-12   # relative widening of each slab t-interval
_STACK = 128       # median split halves the count: depth <= log2(m) + 1, so 128 is ample


# --------------------------------------------------------------------------- triangle test


@nb.njit(inline="always", cache=True, error_model="numpy")
def _ray_setup(ox, oy, oz, dx, dy, dz):
    """Woop et al. ray pre-computation: (valid, kx, ky, kz, Sx, Sy, Sz)."""
    ax = abs(dx)
    ay = abs(dy)
    az = abs(dz)
    finite = (np.isfinite(ox) and np.isfinite(oy) and np.isfinite(oz)
              and np.isfinite(dx) and np.isfinite(dy) and np.isfinite(dz))
    if not finite or (ax == 0.0 and ay == 0.0 and az == 0.0):
        return False, 0, 1, 2, 0.0, 0.0, 0.0
    # Dominant axis: strictly the largest magnitude, so dz below is never zero.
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
    if dkz < 0.0:  # swap to keep the triangle's winding
        kx, ky = ky, kx
    sx = d[kx] / dkz
    sy = d[ky] / dkz
    sz = 1.0 / dkz
    return True, kx, ky, kz, sx, sy, sz


@nb.njit(inline="always", cache=True, error_model="numpy")
def _ray(o, d, r):
    """Ray ``r`` in float64 (exact from float32) with its ``_ray_setup``:
    (valid, ox, oy, oz, dx, dy, dz, kx, ky, kz, Sx, Sy, Sz)."""
    ox = np.float64(o[r, 0])
    oy = np.float64(o[r, 1])
    oz = np.float64(o[r, 2])
    dx = np.float64(d[r, 0])
    dy = np.float64(d[r, 1])
    dz = np.float64(d[r, 2])
    ok, kx, ky, kz, sx, sy, sz = _ray_setup(ox, oy, oz, dx, dy, dz)
    return ok, ox, oy, oz, dx, dy, dz, kx, ky, kz, sx, sy, sz


@nb.njit(inline="always", cache=True, error_model="numpy")
def _watertight(ox, oy, oz, kx, ky, kz, sx, sy, sz, tri, i):
    """(hit, t, u, v) of float64 triangle row ``tri[i] = [p0, p1, p2]``; t unbounded."""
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
    # Edge functions; U weights p0, V weights p1, W weights p2.
    U = cxs * bys - cys * bxs
    V = axs * cys - ays * cxs
    W = bxs * ays - bys * axs
    # Two-sided test, zero counts as inside for both windings (module docstring: tie rule).
    if (U < 0.0 or V < 0.0 or W < 0.0) and (U > 0.0 or V > 0.0 or W > 0.0):
        return False, np.inf, 0.0, 0.0
    det = U + V + W
    if det == 0.0 or not np.isfinite(det):
        return False, np.inf, 0.0, 0.0
    T = U * (sz * akz) + V * (sz * bkz) + W * (sz * ckz)
    inv = 1.0 / det
    return True, T * inv, V * inv, W * inv


# --------------------------------------------------------------------------- brute force


@nb.njit(parallel=True, cache=True, error_model="numpy")
def _brute_intersect(o, d, tmin, tmax, tri, out_t, out_prim, out_u, out_v):
    n = o.shape[0]
    m = tri.shape[0]
    for r in nb.prange(n):
        ok, ox, oy, oz, dx, dy, dz, kx, ky, kz, sx, sy, sz = _ray(o, d, r)
        best_t = np.inf
        best_p = -1
        best_u = 0.0
        best_v = 0.0
        if ok:
            lo = np.float64(tmin[r])
            hi = np.float64(tmax[r])
            for i in range(m):
                hit, t, u, v = _watertight(ox, oy, oz, kx, ky, kz, sx, sy, sz, tri, i)
                # Strict < with ascending i: equal t keeps the lowest prim id.
                if hit and t >= lo and t <= hi and t < best_t:
                    best_t = t
                    best_p = i
                    best_u = u
                    best_v = v
        out_t[r] = best_t
        out_prim[r] = best_p
        out_u[r] = best_u
        out_v[r] = best_v


@nb.njit(parallel=True, cache=True, error_model="numpy")
def _brute_occluded(o, d, tmin, tmax, tri, out):
    n = o.shape[0]
    m = tri.shape[0]
    for r in nb.prange(n):
        ok, ox, oy, oz, dx, dy, dz, kx, ky, kz, sx, sy, sz = _ray(o, d, r)
        found = False
        if ok:
            lo = np.float64(tmin[r])
            hi = np.float64(tmax[r])
            for i in range(m):
                hit, t, u, v = _watertight(ox, oy, oz, kx, ky, kz, sx, sy, sz, tri, i)
                if hit and t >= lo and t <= hi:
                    found = True
                    break
        out[r] = found


# --------------------------------------------------------------------------- BVH build


@nb.njit(cache=True, error_model="numpy")
def _build_bvh(tlo, thi, cen, leaf_size):
    """Median-split BVH. Returns (box_lo, box_hi, child_or_start, count, order, n_nodes, depth).

    Node i: count[i] > 0 -> leaf over order[child_or_start[i] : + count[i]];
            count[i] == 0 -> interior with children child_or_start[i] and child_or_start[i] + 1.
    """
    m = tlo.shape[0]
    cap = max(1, 2 * m)
    box_lo = np.empty((cap, 3))
    box_hi = np.empty((cap, 3))
    first = np.zeros(cap, np.int64)
    count = np.zeros(cap, np.int64)
    order = np.arange(m)
    st_node = np.empty(_STACK, np.int64)
    st_s = np.empty(_STACK, np.int64)
    st_e = np.empty(_STACK, np.int64)
    st_d = np.empty(_STACK, np.int64)
    sp = 0
    st_node[0] = 0
    st_s[0] = 0
    st_e[0] = m
    st_d[0] = 0
    sp = 1
    n_nodes = 1
    max_depth = 0
    while sp > 0:
        sp -= 1
        node = st_node[sp]
        s = st_s[sp]
        e = st_e[sp]
        depth = st_d[sp]
        if depth > max_depth:
            max_depth = depth
        clo = np.full(3, np.inf)
        chi = np.full(3, -np.inf)
        for k in range(3):
            box_lo[node, k] = np.inf
            box_hi[node, k] = -np.inf
        for j in range(s, e):
            t = order[j]
            for k in range(3):
                box_lo[node, k] = min(box_lo[node, k], tlo[t, k])
                box_hi[node, k] = max(box_hi[node, k], thi[t, k])
                clo[k] = min(clo[k], cen[t, k])
                chi[k] = max(chi[k], cen[t, k])
        if e - s <= leaf_size or sp + 2 > _STACK:
            first[node] = s
            count[node] = e - s
            continue
        axis = 0
        ext = chi[0] - clo[0]
        for k in range(1, 3):
            if chi[k] - clo[k] > ext:
                ext = chi[k] - clo[k]
                axis = k
        # Stable sort of the range by centroid: deterministic, and identical centroids
        # still split by count (correct: boxes stay exact bounds of their triangles).
        keys = np.empty(e - s)
        for j in range(s, e):
            keys[j - s] = cen[order[j], axis]
        perm = np.argsort(keys, kind="mergesort")
        seg = order[s:e].copy()
        for j in range(e - s):
            order[s + j] = seg[perm[j]]
        mid = (s + e) // 2
        left = n_nodes
        n_nodes += 2
        first[node] = left
        count[node] = 0
        st_node[sp] = left
        st_s[sp] = s
        st_e[sp] = mid
        st_d[sp] = depth + 1
        sp += 1
        st_node[sp] = left + 1
        st_s[sp] = mid
        st_e[sp] = e
        st_d[sp] = depth + 1
        sp += 1
    return box_lo[:n_nodes].copy(), box_hi[:n_nodes].copy(), first[:n_nodes].copy(), \
        count[:n_nodes].copy(), order, n_nodes, max_depth


# --------------------------------------------------------------------------- BVH traversal


@nb.njit(inline="always", cache=True, error_model="numpy")
def _slab(box_lo, box_hi, node, ox, oy, oz, ix, iy, iz, pad, t0, t1):
    """Conservative ray/box overlap of the padded box with [t0, t1]; returns (overlap, tnear)."""
    tn = t0
    tf = t1
    for k in range(3):
        if k == 0:
            o, inv = ox, ix
        elif k == 1:
            o, inv = oy, iy
        else:
            o, inv = oz, iz
        a = (box_lo[node, k] - pad - o) * inv
        b = (box_hi[node, k] + pad - o) * inv
        # NaN (0 * inf: origin on the padded plane with a zero component) never prunes.
        if a != a or b != b:
            continue
        lo = min(a, b)
        hi = max(a, b)
        lo -= _T_WIDEN * abs(lo)
        hi += _T_WIDEN * abs(hi)
        if lo > tn:
            tn = lo
        if hi < tf:
            tf = hi
    return tn <= tf, tn


@nb.njit(inline="always", cache=True, error_model="numpy")
def _recip(x):
    # 1/±0 is ±inf, which is what the slab test wants.
    if x != 0.0:
        return 1.0 / x
    return -np.inf if np.signbit(x) else np.inf


@nb.njit(parallel=True, cache=True, error_model="numpy")
def _bvh_trace(o, d, tmin, tmax, tri, box_lo, box_hi, first, count, order, scale, any_hit,
               out_t, out_prim, out_u, out_v, out_occ):
    n = o.shape[0]
    for r in nb.prange(n):
        stack = np.empty(_STACK, np.int64)
        ok, ox, oy, oz, dx, dy, dz, kx, ky, kz, sx, sy, sz = _ray(o, d, r)
        best_t = np.inf
        best_p = -1
        best_u = 0.0
        best_v = 0.0
        found = False
        if ok:
            lo_t = np.float64(tmin[r])
            hi_t = np.float64(tmax[r])
            ix = _recip(dx)
            iy = _recip(dy)
            iz = _recip(dz)
            pad = _PAD_REL * (scale + max(abs(ox), abs(oy), abs(oz)))
            sp = 0
            hit0, _tn = _slab(box_lo, box_hi, 0, ox, oy, oz, ix, iy, iz, pad, lo_t, hi_t)
            if hit0 and first.shape[0] > 0:
                stack[0] = 0
                sp = 1
            while sp > 0:
                sp -= 1
                node = stack[sp]
                if count[node] > 0:
                    for j in range(first[node], first[node] + count[node]):
                        i = order[j]
                        hit, t, u, v = _watertight(ox, oy, oz, kx, ky, kz, sx, sy, sz, tri, i)
                        if hit and t >= lo_t and t <= hi_t:
                            if any_hit:
                                found = True
                                break
                            # Equal t resolves to the lowest prim id, independent of order.
                            if t < best_t or (t == best_t and i < best_p):
                                best_t = t
                                best_p = i
                                best_u = u
                                best_v = v
                    if found:
                        break
                    continue
                # Children are tested against [tmin, best_t] inclusive, so a tie at best_t
                # is still visited; push the far child first so the near one pops first.
                c0 = first[node]
                c1 = c0 + 1
                limit = min(hi_t, best_t)
                h0, n0 = _slab(box_lo, box_hi, c0, ox, oy, oz, ix, iy, iz, pad, lo_t, limit)
                h1, n1 = _slab(box_lo, box_hi, c1, ox, oy, oz, ix, iy, iz, pad, lo_t, limit)
                if h0 and h1:
                    if n0 <= n1:
                        stack[sp] = c1
                        stack[sp + 1] = c0
                    else:
                        stack[sp] = c0
                        stack[sp + 1] = c1
                    sp += 2
                elif h0:
                    stack[sp] = c0
                    sp += 1
                elif h1:
                    stack[sp] = c1
                    sp += 1
        out_t[r] = best_t
        out_prim[r] = best_p
        out_u[r] = best_u
        out_v[r] = best_v
        out_occ[r] = found


# --------------------------------------------------------------------------- the renderer


class Oracle(Renderer):
    __doc__ = __doc__
    name = "oracle"
    capabilities = Capabilities(robust_watertight=True, counters=False, device="cpu", float64=True,
                                exact_tmin=True)
    PARAMS = {
        "brute": Param(bool, False, "test every triangle (no BVH); for cross-checking the BVH"),
        "leaf_size": Param(int, 4, "maximum triangles per BVH leaf", minimum=1),
    }

    def __init__(self, **params):
        super().__init__(**params)
        self._tri = None

    def build(self, scene: Scene) -> BuildInfo:
        start = time.perf_counter()
        tri = scene.vertices[scene.faces].astype(np.float64).reshape(-1, 9)
        self._tri = np.ascontiguousarray(tri)
        self._m = scene.n_triangles
        info = dict(build_s=0.0, accel_bytes=0)
        if not self.params["brute"] and self._m > 0:
            t3 = self._tri.reshape(-1, 3, 3)
            tlo = np.ascontiguousarray(t3.min(axis=1))
            thi = np.ascontiguousarray(t3.max(axis=1))
            cen = np.ascontiguousarray(t3.mean(axis=1))
            box_lo, box_hi, first, count, order, n_nodes, depth = _build_bvh(
                tlo, thi, cen, self.params["leaf_size"])
            self._bvh = (box_lo, box_hi, first, count, order)
            lo, hi = scene.bounds()
            self._scale = float(np.max(np.abs(np.concatenate([lo, hi]))) + np.max(hi - lo))
            leaves = int(np.count_nonzero(count > 0))
            nbytes = sum(a.nbytes for a in self._bvh)
            info.update(accel_bytes=int(nbytes), nodes=int(n_nodes), leaves=leaves, empty_leaves=0,
                        max_depth=int(depth), mean_leaf_tris=float(self._m / max(leaves, 1)),
                        tri_refs=int(self._m))
        else:
            self._bvh = None
        info["build_s"] = time.perf_counter() - start
        info["extra"] = {"structure": "brute force" if self._bvh is None else "conservative BVH"}
        return BuildInfo(**info)

    def _need_build(self):
        if self._tri is None:
            raise RuntimeError("oracle: build(scene) must be called before intersect/occluded")

    def _trace(self, rays: RayBatch, any_hit: bool):
        n = len(rays)
        t = np.full(n, np.inf)
        prim = np.full(n, -1, np.int32)
        u = np.zeros(n)
        v = np.zeros(n)
        occ = np.zeros(n, np.bool_)
        if n == 0 or self._m == 0:
            return t, prim, u, v, occ
        if self._bvh is None:
            if any_hit:
                _brute_occluded(*rays.kernel_arrays(), self._tri, occ)
            else:
                _brute_intersect(*rays.kernel_arrays(), self._tri,
                                 t, prim, u, v)
        else:
            _bvh_trace(*rays.kernel_arrays(), self._tri, *self._bvh,
                       self._scale, any_hit, t, prim, u, v, occ)
        return t, prim, u, v, occ

    def intersect(self, rays: RayBatch, counters: bool = False) -> Hits:
        self._need_build()
        t, prim, u, v, _ = self._trace(rays, any_hit=False)
        return Hits(t, prim, u, v)

    def occluded(self, rays: RayBatch) -> np.ndarray:
        self._need_build()
        return self._trace(rays, any_hit=True)[4]
