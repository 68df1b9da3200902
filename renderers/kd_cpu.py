"""``kd-cpu``: the paper's CPU KD-tree renderer, made correct and fast — numba traversal of the
shared flat KD-tree (``renderers._kdtree``), parallel over rays.

Choices and reasons
- **Tree**: ``renderers._kdtree.build_kdtree`` (spatial median as in the paper, or SAH built in
  O(N log N)); the flat 8-byte-node layout is traversed as-is, the same arrays ``opencl-kd``
  uploads.
- **Packed leaf triangles**: triangles are copied in ``tri_index`` order as ``[p0, e1, e2]``
  rows, so a leaf's triangles are contiguous in memory and a test needs no indirection. Costs
  36 bytes per reference, reported as ``extra["leaf_tri_bytes"]`` (not in ``accel_bytes``, which
  is the shared layout: nodes + tri_index).
- **Traversal** (pbrt-v3/v4 ``KdTreeAggregate::Intersect`` style, written anew): the ray is first
  clipped to the root box with a slab test where a zero direction component is handled by a branch
  (no 0 * inf = NaN when the origin lies on a slab) and the far distance is widened by 2γ₃ against
  rounding. Then iterative with an explicit stack sized from the tree's ``max_depth`` (a fixed
  size is unsafe for deep trees), near child first, the interval [tmin, tmax] cut at
  ``t_split = (split - o) * inv_d``. Ties follow pbrt's ``belowFirst``: origin exactly on the plane
  goes to the side its direction points to; a ray lying *in* the plane (d = 0, o = split) visits
  both children with the same interval, so triangles touching the plane from either side are
  found.
- **Early exit only when the closest hit lies before every pending node**: pending nodes with
  ``t_enter > t_hit`` are skipped, and traversal ends when the stack is empty. (Skipped, not
  "stop at the first one": the in-plane and on-plane cases push nodes that start before nodes
  pushed later, so the stack is not sorted by ``t_enter``.) The paper's Algorithm 1 returns the
  first hit found in the near child, which is wrong when a triangle straddling the plane is hit
  beyond the plane while a nearer triangle waits in the far child
  (tests/renderers/test_kd_cpu.py shows it). A hit exactly at ``t_enter`` keeps traversing so that
  equal t resolves to the lowest prim id, like the oracle.
- **Intersection**: float32 Möller–Trumbore from ``renderers._numba_tri`` (like the paper); not
  watertight, so ``robust_watertight`` is False in the default (fast) mode.
- **Robust mode** (``robust=True``, ``capabilities_for`` then declares ``robust_watertight``):
  the watertight test of Woop, Benthin & Wald (``renderers._watertight``, leaf triangles packed
  as raw vertices, ray shear set up once per ray), and a traversal that never prunes a leaf the
  ray may touch: the root-box slab distances are widened outward by 2γ₃ on *both* ends (pbrt
  widens the far one), and at a split the near child keeps the ray up to ``t_split·(1+2γ₃)``,
  the far child starts at ``t_split·(1−2γ₃)`` (a distance ``(p − o)·(1/d)`` is within γ₃ of the
  exact one), so a hit on or near a split plane lies in a visited interval. The builder needs no
  change: a triangle touching a plane is referenced on its own side only, and a ray reaches it
  there whenever it reaches the plane, which the widened intervals guarantee; an in-plane ray
  visits both children anyway (tests/renderers/test_robust_modes.py tries both). The same tree
  serves both modes. The robust branches are compile-time constants in separate kernels, so the
  fast mode runs exactly the code it ran before.
- **Counters** (nodes visited, triangles tested) are compiled in only when requested: the counter
  arrays are None otherwise and numba prunes the counting code from that specialisation.
- **Scheduling**: rays are processed in chunks of 64 (one stack per chunk), and chunks are dealt
  to threads round-robin, because numba's prange splits its range into one contiguous block per
  thread and image rows differ widely in cost.

Parameters
----------
split : str, default "sah"
    "median" (the paper's spatial median of the longest axis) or "sah" (surface area heuristic).
max_depth : int or null, default null
    Deepest leaf (root = 0). null → round(8 + 1.3·log2 N) for sah (pbrt, Mitsuba), 8 for median
    (the paper's Table 1 optimum).
leaf_size : int, default 1
    A node with at most this many triangles becomes a leaf. The SAH decides before that anyway;
    for median this is the paper's behaviour (split down to max_depth).
traversal_cost : float, default 1.0
    SAH cost of one node step.
intersection_cost : float, default 2.0
    SAH cost of one triangle test (pbrt-v3 uses 1:80, pbrt-v4 1:5, Mitsuba 3 15:20; why 1:2,
    see renderers/_kdtree.py).
empty_bonus : float, default 0.5
    SAH discount for a split with one empty side (pbrt's value; Mitsuba uses 0.9).
robust : bool, default False
    False: float32 Möller–Trumbore, pbrt's far-end slab widening (fast; leaks through some shared
    edges and vertices). True: watertight test + conservatively widened slab and split intervals.
"""
from __future__ import annotations

import time

import numba as nb
import numpy as np

from harness.contract import BuildInfo, Capabilities, Hits, Param, RayBatch, Renderer
from renderers._kdtree import FlatKdTree, build_kdtree, default_max_depth
from renderers._numba_tri import moller_trumbore, pack_triangles
from renderers._watertight import pack_vertices, ray_setup, watertight_pre
from renderers._robust import RobustMode
from scenes.model import Scene

CHUNK = 64
# 2 * gamma(3) in float32 (pbrt's conservative slab widening)
_WIDEN = np.float32(1.0 + 2.0 * (3 * 2.0**-24) / (1 - 3 * 2.0**-24))
# Robust mode: the same factor both ways. A slab or split distance (p - o) * (1 / d) is three
# float32 roundings away from the exact one, so it lies within a relative gamma(3) of it;
# multiplying by _WUP / _WDN moves it outward by 2 gamma(3) whatever its sign, and keeps +-inf
# (from d = 0) infinite rather than NaN, as an additive widening |t| * eps would not.
_WUP = _WIDEN
_WDN = np.float32(1.0 - 2.0 * (3 * 2.0**-24) / (1 - 3 * 2.0**-24))


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def _trace(ox, oy, oz, dx, dy, dz, tmin, tmax, nodes, splits, ltri, lprim, lo, hi,
           ro, rd, rinv, st_node, st_t0, st_t1, any_hit, count, robust):
    """One ray. Returns (prim, t, u, v, nodes_visited, tris_tested); prim = -1 on miss.

    ``any_hit``, ``count`` and ``robust`` are constants at every call site, so after inlining
    each kernel keeps only its own branches. ``robust``: ``ltri`` holds raw vertices for the
    watertight test, and every slab / split distance is widened outward (see _WUP)."""
    ro[0] = ox
    ro[1] = oy
    ro[2] = oz
    rd[0] = dx
    rd[1] = dy
    rd[2] = dz
    t0 = tmin
    t1 = tmax
    n_nodes = 0
    n_tris = 0
    kx = 0
    ky = 1
    kz = 2
    sx = np.float32(0.0)
    sy = np.float32(0.0)
    sz = np.float32(0.0)
    if robust:
        ok, kx, ky, kz, sx, sy, sz = ray_setup(dx, dy, dz)
        if not ok:  # zero direction: the watertight test hits nothing
            return -1, np.float32(np.inf), np.float32(0.0), np.float32(0.0), n_nodes, n_tris
    # clip to the root box; d == 0 takes a branch so that (lo - o) * inf never meets 0
    for a in range(3):
        o = ro[a]
        d = rd[a]
        inv = np.float32(1.0) / d
        rinv[a] = inv
        if d == np.float32(0.0):
            if o < lo[a] or o > hi[a]:
                return -1, np.float32(np.inf), np.float32(0.0), np.float32(0.0), n_nodes, n_tris
        else:
            ta = (lo[a] - o) * inv
            tb = (hi[a] - o) * inv
            if ta > tb:
                tc = ta
                ta = tb
                tb = tc
            if robust:
                # both ends outward, sign-aware (pbrt widens only the far end, by 1 + 2 gamma(3))
                ta = ta * (_WDN if ta >= np.float32(0.0) else _WUP)
                tb = tb * (_WUP if tb >= np.float32(0.0) else _WDN)
            else:
                tb = tb * _WIDEN
            if ta > t0:
                t0 = ta
            if tb < t1:
                t1 = tb
    if not (t0 <= t1):
        return -1, np.float32(np.inf), np.float32(0.0), np.float32(0.0), n_nodes, n_tris
    best_t = tmax
    best_p = -1
    best_u = np.float32(0.0)
    best_v = np.float32(0.0)
    node = 0
    sp = 0
    while True:
        if count:
            n_nodes += 1
        info = nodes[node, 1]
        axis = info & np.uint32(3)
        if axis != np.uint32(3):
            s = splits[node, 0]
            if axis == np.uint32(0):
                o = ox
                d = dx
                inv_a = rinv[0]
            elif axis == np.uint32(1):
                o = oy
                d = dy
                inv_a = rinv[1]
            else:
                o = oz
                d = dz
                inv_a = rinv[2]
            below = node + 1
            above = np.int64(info >> np.uint32(2))
            if o == s:
                if d == np.float32(0.0):
                    # ray lies in the plane: both sides, same interval
                    st_node[sp] = above
                    st_t0[sp] = t0
                    st_t1[sp] = t1
                    sp += 1
                    node = below
                    continue
                # origin on the plane: only the side the ray enters, except that a hit at
                # t = 0 on the other side still counts when the interval starts at 0
                if d < np.float32(0.0):
                    first = below
                    second = above
                else:
                    first = above
                    second = below
                if t0 <= np.float32(0.0):
                    st_node[sp] = second
                    st_t0[sp] = t0
                    st_t1[sp] = t0
                    sp += 1
                node = first
                continue
            tp = (s - o) * inv_a
            if o < s:
                first = below
                second = above
            else:
                first = above
                second = below
            if robust:
                # The plane is crossed somewhere in [tp_lo, tp_hi]: the near child keeps the
                # ray up to tp_hi, the far child starts at tp_lo, so a hit on (or within
                # rounding of) the plane is in an interval that is visited. The sign of tp is
                # exact (o != s here), so "behind the origin" needs no widening.
                if tp >= np.float32(0.0):
                    tp_lo = tp * _WDN
                    tp_hi = tp * _WUP
                else:
                    tp_lo = tp * _WUP
                    tp_hi = tp * _WDN
                if tp_lo > t1 or tp < np.float32(0.0):
                    node = first
                elif tp_hi < t0:
                    node = second
                else:
                    st_node[sp] = second
                    st_t0[sp] = tp_lo if tp_lo > t0 else t0
                    st_t1[sp] = t1
                    sp += 1
                    node = first
                    if tp_hi < t1:
                        t1 = tp_hi
                continue
            if tp > t1 or tp <= np.float32(0.0):
                node = first
            elif tp < t0:
                node = second
            else:
                st_node[sp] = second
                st_t0[sp] = tp
                st_t1[sp] = t1
                sp += 1
                node = first
                t1 = tp
            continue
        # leaf
        n = np.int64(info >> np.uint32(2))
        start = np.int64(nodes[node, 0])
        for j in range(start, start + n):
            if count:
                n_tris += 1
            if robust:
                hit, t, u, v = watertight_pre(ox, oy, oz, kx, ky, kz, sx, sy, sz, tmin, best_t, ltri, j)
            else:
                hit, t, u, v = moller_trumbore(ox, oy, oz, dx, dy, dz, tmin, best_t, ltri, j)
            if hit:
                p = lprim[j]
                if any_hit:
                    return p, t, u, v, n_nodes, n_tris
                if best_p < 0 or t < best_t or p < best_p:
                    best_t = t
                    best_p = p
                    best_u = u
                    best_v = v
        # next pending node; skip those that start beyond the closest hit (strictly: equal t
        # may still meet a lower prim id). Skip, not stop: the in-plane and on-plane cases push
        # entries that start *before* entries pushed later, so the stack is not sorted by t0.
        while True:
            if sp == 0:
                if best_p < 0:
                    return -1, np.float32(np.inf), np.float32(0.0), np.float32(0.0), n_nodes, n_tris
                return best_p, best_t, best_u, best_v, n_nodes, n_tris
            sp -= 1
            t0 = st_t0[sp]
            if best_p >= 0 and best_t < t0:
                continue
            node = st_node[sp]
            t1 = st_t1[sp]
            break


@nb.njit(parallel=True, error_model="numpy", cache=True)
def _intersect_kernel(o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi, stack_size, nt,
                      out_t, out_prim, out_u, out_v, out_nodes, out_tris):
    """Closest hit for every ray. ``out_nodes``/``out_tris`` are (N,) int32 or None."""
    n = o.shape[0]
    n_chunks = (n + CHUNK - 1) // CHUNK
    per = (n_chunks + nt - 1) // nt
    for i in nb.prange(per * nt):
        c = (i % per) * nt + i // per  # deal chunks round-robin: thread k gets k, k+nt, ...
        if c >= n_chunks:
            continue
        ro = np.empty(3, np.float32)
        rd = np.empty(3, np.float32)
        rinv = np.empty(3, np.float32)
        st_node = np.empty(stack_size, np.int64)
        st_t0 = np.empty(stack_size, np.float32)
        st_t1 = np.empty(stack_size, np.float32)
        for r in range(c * CHUNK, min(n, (c + 1) * CHUNK)):
            p, t, u, v, cn, ct = _trace(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2],
                                         tmin[r], tmax[r], nodes, splits, ltri, lprim, lo, hi,
                                         ro, rd, rinv, st_node, st_t0, st_t1, False,
                                         out_nodes is not None, False)
            out_prim[r] = p
            out_t[r] = t
            out_u[r] = u
            out_v[r] = v
            if out_nodes is not None:
                out_nodes[r] = cn
            if out_tris is not None:
                out_tris[r] = ct


@nb.njit(parallel=True, error_model="numpy", cache=True)
def _occluded_kernel(o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi, stack_size, nt, out):
    n = o.shape[0]
    n_chunks = (n + CHUNK - 1) // CHUNK
    per = (n_chunks + nt - 1) // nt
    for i in nb.prange(per * nt):
        c = (i % per) * nt + i // per
        if c >= n_chunks:
            continue
        ro = np.empty(3, np.float32)
        rd = np.empty(3, np.float32)
        rinv = np.empty(3, np.float32)
        st_node = np.empty(stack_size, np.int64)
        st_t0 = np.empty(stack_size, np.float32)
        st_t1 = np.empty(stack_size, np.float32)
        for r in range(c * CHUNK, min(n, (c + 1) * CHUNK)):
            p, t, u, v, cn, ct = _trace(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2],
                                         tmin[r], tmax[r], nodes, splits, ltri, lprim, lo, hi,
                                         ro, rd, rinv, st_node, st_t0, st_t1, True, False, False)
            out[r] = p >= 0


@nb.njit(parallel=True, error_model="numpy", cache=True)
def _intersect_kernel_wt(o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi, stack_size, nt,
                      out_t, out_prim, out_u, out_v, out_nodes, out_tris):
    """``_intersect_kernel`` in robust mode (watertight test, widened intervals); ``ltri`` raw vertices."""
    n = o.shape[0]
    n_chunks = (n + CHUNK - 1) // CHUNK
    per = (n_chunks + nt - 1) // nt
    for i in nb.prange(per * nt):
        c = (i % per) * nt + i // per  # deal chunks round-robin: thread k gets k, k+nt, ...
        if c >= n_chunks:
            continue
        ro = np.empty(3, np.float32)
        rd = np.empty(3, np.float32)
        rinv = np.empty(3, np.float32)
        st_node = np.empty(stack_size, np.int64)
        st_t0 = np.empty(stack_size, np.float32)
        st_t1 = np.empty(stack_size, np.float32)
        for r in range(c * CHUNK, min(n, (c + 1) * CHUNK)):
            p, t, u, v, cn, ct = _trace(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2],
                                         tmin[r], tmax[r], nodes, splits, ltri, lprim, lo, hi,
                                         ro, rd, rinv, st_node, st_t0, st_t1, False,
                                         out_nodes is not None, True)
            out_prim[r] = p
            out_t[r] = t
            out_u[r] = u
            out_v[r] = v
            if out_nodes is not None:
                out_nodes[r] = cn
            if out_tris is not None:
                out_tris[r] = ct


@nb.njit(parallel=True, error_model="numpy", cache=True)
def _occluded_kernel_wt(o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi, stack_size, nt, out):
    """``_occluded_kernel`` in robust mode."""
    n = o.shape[0]
    n_chunks = (n + CHUNK - 1) // CHUNK
    per = (n_chunks + nt - 1) // nt
    for i in nb.prange(per * nt):
        c = (i % per) * nt + i // per
        if c >= n_chunks:
            continue
        ro = np.empty(3, np.float32)
        rd = np.empty(3, np.float32)
        rinv = np.empty(3, np.float32)
        st_node = np.empty(stack_size, np.int64)
        st_t0 = np.empty(stack_size, np.float32)
        st_t1 = np.empty(stack_size, np.float32)
        for r in range(c * CHUNK, min(n, (c + 1) * CHUNK)):
            p, t, u, v, cn, ct = _trace(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2],
                                         tmin[r], tmax[r], nodes, splits, ltri, lprim, lo, hi,
                                         ro, rd, rinv, st_node, st_t0, st_t1, True, False, True)
            out[r] = p >= 0


class KdCpu(RobustMode, Renderer):
    __doc__ = __doc__
    name = "kd-cpu"
    capabilities = Capabilities(robust_watertight=False, counters=True, device="cpu")
    PARAMS = {
        "split": Param(str, "sah", "median (the paper's spatial median) or sah", choices=("median", "sah")),
        "max_depth": Param(int, None, "deepest leaf; null: round(8+1.3 log2 N) for sah, 8 for median",
                           minimum=0, maximum=200, nullable=True),
        "leaf_size": Param(int, 1, "a node with <= this many triangles becomes a leaf", minimum=0),
        "traversal_cost": Param(float, 1.0, "SAH cost of a node step", minimum=0.0),
        "intersection_cost": Param(float, 2.0, "SAH cost of a triangle test", minimum=1e-9),
        "empty_bonus": Param(float, 0.5, "SAH discount for a split with an empty side",
                             minimum=0.0, maximum=1.0),
        "robust": Param(bool, False, "watertight triangle test and conservatively widened slab / "
                                     "split intervals: no leaks through shared edges, slower"),
    }

    def __init__(self, **params):
        super().__init__(**params)
        self._tree: FlatKdTree | None = None

    def build(self, scene: Scene) -> BuildInfo:
        p = self.params
        t_start = time.perf_counter()
        tree = build_kdtree(scene.vertices, scene.faces, split=p["split"], max_depth=p["max_depth"],
                            leaf_size=p["leaf_size"], traversal_cost=p["traversal_cost"],
                            intersection_cost=p["intersection_cost"], empty_bonus=p["empty_bonus"])
        pack = pack_vertices if p["robust"] else pack_triangles
        packed = pack(scene.vertices, scene.faces)
        self._ltri = np.ascontiguousarray(packed[tree.tri_index]) if tree.tri_refs else np.zeros((1, 9), np.float32)
        self._lprim = tree.tri_index
        self._splits = tree.nodes.view(np.float32)
        self._tree = tree
        build_s = time.perf_counter() - t_start
        m = scene.n_triangles
        return BuildInfo(
            build_s=build_s, accel_bytes=tree.nbytes, nodes=tree.n_nodes, leaves=tree.n_leaves,
            empty_leaves=tree.n_empty_leaves, max_depth=tree.max_depth,
            mean_leaf_tris=tree.mean_leaf_tris, tri_refs=tree.tri_refs,
            extra={
                "split": p["split"],
                "robust": p["robust"],
                "max_depth_limit": default_max_depth(m, p["split"]) if p["max_depth"] is None else p["max_depth"],
                "duplication": tree.tri_refs / m if m else 0.0,
                "leaf_tri_bytes": int(self._ltri.nbytes),
                "bytes_per_triangle": tree.nbytes / m if m else 0.0,
            },
        )

    def _need_tree(self) -> FlatKdTree:
        if self._tree is None:
            raise RuntimeError("kd-cpu: build(scene) must be called before intersect/occluded")
        return self._tree

    def _args(self):
        tree = self._need_tree()
        return (tree.nodes, self._splits, self._ltri, self._lprim, tree.lo, tree.hi, tree.max_depth + 2,
                nb.get_num_threads())

    def intersect(self, rays: RayBatch, counters: bool = False) -> Hits:
        n = len(rays)
        t = np.empty(n, np.float32)
        prim = np.empty(n, np.int32)
        u = np.empty(n, np.float32)
        v = np.empty(n, np.float32)
        cn = np.empty(n, np.int32) if counters else None
        ct = np.empty(n, np.int32) if counters else None
        if n:
            kernel = _intersect_kernel_wt if self.params["robust"] else _intersect_kernel
            kernel(rays.origins, rays.directions, rays.tmin, rays.tmax, *self._args(),
                              t, prim, u, v, cn, ct)
        return Hits(t, prim, u, v, cn, ct)

    def occluded(self, rays: RayBatch) -> np.ndarray:
        n = len(rays)
        out = np.empty(n, np.bool_)
        if n:
            kernel = _occluded_kernel_wt if self.params["robust"] else _occluded_kernel
            kernel(rays.origins, rays.directions, rays.tmin, rays.tmax, *self._args(), out)
        return out
