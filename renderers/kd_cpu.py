"""``kd-cpu``: the paper's CPU KD-tree renderer, made correct and fast.

A numba traversal, parallel over rays, of the flat KD-tree that ``renderers._kdtree`` builds (the
arrays ``opencl-kd`` uploads, traversed as they are). ``intersect`` finds the closest hit, by
default in packets of 16 rays that walk the tree together and return exactly the single-ray
answers; ``occluded`` finds any hit, in packets of 16 consecutive rays. ``robust=True`` swaps in
the watertight triangle test and conservatively widened intervals, so no ray leaks through a
shared edge or vertex.

Choices and reasons
- **Tree**: spatial median (the paper's) or SAH, built by ``renderers._kdtree``; its flat
  8-byte-node layout is shared with ``opencl-kd``, so both renderers run one tree.
- **Packed leaf triangles**: triangles are copied in leaf order as ``[p0, e1, e2]`` rows, so a
  leaf's tests read one contiguous run without an indirection. They are reported as
  ``extra["leaf_tri_bytes"]``; ``accel_bytes`` is the shared layout (nodes + tri_index) alone.
- **Traversal** (pbrt's ``KdTreeAggregate::Intersect``, written anew): the ray is clipped to the
  root box by a slab test in which a zero direction component takes a branch (no 0 · inf = NaN
  when the origin lies on a slab), the far distance widened by 2γ₃ against rounding; then
  iterative, near child first, with a stack sized from the tree's ``max_depth`` (a fixed size is
  unsafe for deep trees). Split ties follow pbrt's ``belowFirst``: an origin on the plane goes to
  the side its direction points to, and a ray lying in the plane visits both children with the
  same interval, so triangles touching the plane from either side are found.
- **Closest hit**: pending nodes that start beyond the closest hit are skipped, and traversal ends
  when the stack is empty. The paper's Algorithm 1 (return the first hit found) was rejected: it
  is wrong when a triangle straddling the plane is hit beyond it while a nearer one waits in the
  far child (tests/renderers/test_kd_cpu.py). Stopping at the first such node was rejected too:
  the in-plane and on-plane cases leave the stack unsorted by entry distance. A hit exactly at a
  node's entry keeps traversing, so equal t resolves to the lowest prim id, like the oracle.
- **Triangle test**: float32 Möller–Trumbore (the paper's), in the one-branch form
  ``moller_trumbore_select``, which gives the same results without a mispredicted branch at each
  early exit of a leaf's short loop. It is not watertight, so the default mode does not declare
  ``robust_watertight``.
- **Robust mode**: the watertight test of Woop, Benthin & Wald (``renderers._watertight``) on
  leaf triangles packed as raw vertices, the ray shear set up once per ray; the root-slab
  distances are widened outward on both ends (pbrt widens the far one), and at a split the near
  child keeps the ray up to ``t_split·(1+2γ₃)`` and the far child starts at ``t_split·(1−2γ₃)``,
  so a hit on or near a plane lies in a visited interval. The tree needs no change: a triangle
  touching a plane is referenced on its own side, which the widened intervals always reach
  (tests/renderers/test_robust_modes.py).
- **One kernel per traversal**: closest hit and any hit are one kernel source each, built per
  mode by a factory that makes ``robust`` a closure constant, so numba folds the other mode's
  branches away and caches both on disk. ``numba.literally`` was rejected because it re-types
  the kernel on every call, a triangle-test function argument because it defeats the cache.
- **Packets** (``intersect``, fast mode): camera rays (``RayBatch.width`` set) are grouped into
  4×4 pixel tiles; a square tile spreads over fewer nodes than the 16×1, 2×8 and 8×2 shapes,
  which were slower. Other batches are traced one ray at a time: their consecutive rays need
  not be coherent (ray sets, diffuse bounces), and on such sets packets of 16 consecutive rays
  ran slower than single rays. Wald-style, each lane keeps its own
  interval and replays the single-ray decisions exactly, the packet visits a node if any lane
  does, and a leaf's triangles are tested against all lanes in a branch-free loop that LLVM
  vectorises. A packet whose active lanes disagree on a split's near/far order, or that has a
  lane whose origin lies on a split plane, is traced one ray at a time, so hits equal the
  single-ray ones bit for bit (tests/renderers/test_kd_cpu_packets.py). While one tile is
  traced, the rays of the tile a few packets later are prefetched (``renderers._prefetch``):
  a tile reads four image rows, four streams per ray array, and the hardware prefetchers left
  those loads waiting on memory. Shadow-ray packets read consecutive rays, one stream, and
  gained nothing from it.
- **Any-hit packets** (``occluded``, fast mode): 16 consecutive rays, because the pipeline's
  shadow rays come from neighbouring hit points (4×4-tile order of their pixels) and share a
  light. Whether a ray is occluded
  depends only on which leaves it reaches, not on their order, so lanes that disagree on a
  split's near/far order stay in the packet with their intervals swapped; a lane stops at its
  first hit and the packet when every lane has. Answers equal the single-ray any hit (same
  tests); only an origin on a split plane sends the packet to single rays.
- **Leaves test the active lanes only**: a packet reaches a leaf with few of its 16 lanes
  active (shadow rays' origins lie in different leaves near the surface; camera tiles part
  near the leaves too), yet the 16-lane loop does the arithmetic of all 16. Where at most 8
  are active, their lane numbers are gathered (branch-free), their rays (and, for closest
  hits, their best hits) copied into 8 slots once per leaf, and the leaf's triangles tested in
  8-lane loops, one AVX2 vector wide; the answers are mapped back to their lanes after the
  leaf. Same tests in the same order, same answers. Copying every lane branch-free, with the
  inactive ones overwritten, cost more than copying the active ones by number; packing only
  for leaves of several triangles saved nothing more; testing half the lanes in place (a half
  whose lanes are all inactive skipped) gained nothing, since the active lanes are spread over
  both halves.
- **Packets skip empty leaves**: at a split, a child whose node word says "leaf of 0 triangles"
  is treated as not reached, so the packet neither descends into it nor pushes it. The SAH
  tree's empty-space cuts make over half its leaves empty, and a packet otherwise paid a node
  fetch, a pop and a lane loop for each one it entered, which on shadow rays (which leave the
  surface through the cuts around it) was a large share of all its steps. Hits are unchanged,
  since an empty leaf tests nothing. The below child's word lies next to its parent's; the
  above child's is one more load, made only where some lane reaches that child. The one-ray
  path (counters, robust mode, a packet's fallback) still enters empty leaves, so its node
  counts stay those of the plain traversal, which opencl-kd counts too.
- **Packet lane state** lives in one flat float32 array with compile-time row offsets, so LLVM
  proves the lane loops free of aliasing; one array per quantity, or a 2-D array, needed runtime
  alias checks that LLVM judged not worth it. The best prim id is kept there as a float32, exact
  below 2²⁴ triangles (larger scenes run single rays). 16 lanes, because LLVM unrolls 8-lane
  loops into scalar code and 32 lanes lose coherence; both were slower. The lane loops are
  branch-free (min / max rather than ternaries, which stayed branches) and the "any lane" flags
  are boolean reductions (integer counts halved the vector width). A row updated only in some
  lanes is stored through ``renderers._lanes.unmasked``: otherwise LLVM emits masked stores,
  which AMD Zen cores microcode (same values, plain stores).
- **Counters** (nodes visited, triangles tested; no box tests, ``Hits.boxes`` None: a step is a
  split plane, and the root box is clipped once per ray) are compiled in only when requested: the counter
  arrays are None otherwise and numba prunes the counting code from that specialisation.
  Counting runs the single-ray path, so the counts are per ray; so does robust mode.
- **Float32 throughout, no fastmath**: every constant is ``np.float32`` (a Python float would
  promote the arithmetic to float64); ``fastmath`` contraction (FMA) was no faster and changes
  last bits, and its NaN/inf flags would break the zero-direction handling.
- **Scheduling**: rays are traced in chunks (64 to 1024 rays, sized to the thread count by
  ``renderers._sched.chunking``) that threads take from one atomic counter: image rows differ
  widely in cost, and on a shared machine a static split waits for its slowest, descheduled
  thread. The outputs start on a cache line (``worker_output``), so neighbouring chunks, which
  two threads write at the same time, never share one.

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
packets : bool, default True
    ``intersect`` traces 16 rays together: 4×4 pixel tiles of camera rays, else 16 consecutive
    rays (same hits bit for bit; not with counters, nor for scenes of 2^24 triangles or more);
    ``occluded`` 16 consecutive rays (same answers). False: one ray at a time. Ignored with
    ``robust``.
"""
from __future__ import annotations

import time

import numba as nb
import numpy as np

from harness.contract import BuildInfo, Capabilities, Hits, Param, RayBatch, Renderer
from renderers._lanes import unmasked
from renderers._prefetch import AHEAD, prefetch_tile
from renderers._kdtree import LEAF, FlatKdTree, build_kdtree, default_max_depth
from renderers._numba_tri import (load_triangle, moller_trumbore_select, mt_candidate, pack_triangles,
                                  replaces_best)
from renderers._watertight import pack_vertices, ray_prepare, watertight_pre
from renderers._robust import RobustMode
from renderers._sched import chunking, fetch_add, hit_outputs, parallel_launchers, run_workers, worker_output
from scenes.model import Scene

PACKET = 16
TILE = 4  # packets of image rays are TILE x TILE pixel tiles (TILE * TILE == PACKET)
# 2 * gamma(3) in float32 (pbrt's conservative slab widening)
_WIDEN = np.float32(1.0 + 2.0 * (3 * 2.0**-24) / (1 - 3 * 2.0**-24))
# Robust mode: the same factor both ways. A slab or split distance (p - o) * (1 / d) is three
# float32 roundings away from the exact one, so it lies within a relative gamma(3) of it;
# multiplying by _WUP / _WDN moves it outward by 2 gamma(3) whatever its sign, and keeps +-inf
# (from d = 0) infinite rather than NaN, as an additive widening |t| * eps would not.
_WUP = _WIDEN
_WDN = np.float32(1.0 - 2.0 * (3 * 2.0**-24) / (1 - 3 * 2.0**-24))
_F0 = np.float32(0.0)
_F1 = np.float32(1.0)


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def _clip_slab(o, d, inv, lo, hi, t0, t1, robust):
    """Clip the interval [t0, t1] to the root box's slab [lo, hi] on one axis, for a ray with
    origin ``o``, direction ``d`` and ``inv = 1 / d`` on that axis: (inside, t0, t1), inside
    False when the ray runs parallel to the slab outside it. ``d == 0`` takes a branch so that
    (lo - o) * inf never meets 0; a NaN distance leaves the interval as it is."""
    if d == _F0:
        return not (o < lo or o > hi), t0, t1
    ta = (lo - o) * inv
    tb = (hi - o) * inv
    if ta > tb:
        tc = ta
        ta = tb
        tb = tc
    if robust:
        # both ends outward, sign-aware (pbrt widens only the far end, by 1 + 2 gamma(3))
        ta = ta * (_WDN if ta >= _F0 else _WUP)
        tb = tb * (_WUP if tb >= _F0 else _WDN)
    else:
        tb = tb * _WIDEN
    if ta > t0:
        t0 = ta
    if tb < t1:
        t1 = tb
    return True, t0, t1


@nb.njit(inline="always", error_model="numpy", cache=True)
def _push(st_node, st_t0, st_t1, sp, node, t0, t1):
    """Push pending ``node`` with its interval [t0, t1]; returns the new stack size."""
    st_node[sp] = node
    st_t0[sp] = t0
    st_t1[sp] = t1
    return sp + 1


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def _trace(ox, oy, oz, dx, dy, dz, tmin, tmax, nodes, splits, ltri, lprim, lo, hi,
           st_node, st_t0, st_t1, any_hit, count, robust):
    """One ray. Returns (prim, t, u, v, nodes_visited, tris_tested); prim = -1 on miss.

    ``nodes`` / ``splits`` are the flat tree's (n_nodes, 2) arrays raveled (uint32 and its
    float32 view): one base pointer, node i at 2i. The ray stays in scalars and the axis is
    picked by a branch (indexing a per-ray array instead was markedly slower).
    ``any_hit``, ``count`` and ``robust`` are constants at every call site, so after inlining
    each kernel keeps only its own branches. ``robust``: ``ltri`` holds raw vertices for the
    watertight test, and every slab / split distance is widened outward (see _WUP)."""
    n_nodes = 0
    n_tris = 0
    miss_t = np.float32(np.inf)
    ok, kx, ky, kz, sx, sy, sz = ray_prepare(dx, dy, dz, robust)
    if not ok:  # zero direction: the watertight test hits nothing
        return -1, miss_t, _F0, _F0, n_nodes, n_tris
    ix = _F1 / dx
    iy = _F1 / dy
    iz = _F1 / dz
    t0 = tmin
    t1 = tmax
    for a in range(3):
        if a == 0:
            o = ox
            d = dx
            inv = ix
        elif a == 1:
            o = oy
            d = dy
            inv = iy
        else:
            o = oz
            d = dz
            inv = iz
        inside, t0, t1 = _clip_slab(o, d, inv, lo[a], hi[a], t0, t1, robust)
        if not inside:
            return -1, miss_t, _F0, _F0, n_nodes, n_tris
    if not (t0 <= t1):
        return -1, miss_t, _F0, _F0, n_nodes, n_tris
    best_t = tmax
    best_p = -1
    best_u = _F0
    best_v = _F0
    node = 0
    sp = 0
    while True:
        if count:
            n_nodes += 1
        info = nodes[2 * node + 1]
        axis = info & np.uint32(3)
        if axis != np.uint32(3):
            s = splits[2 * node]
            if axis == np.uint32(0):
                o = ox
                d = dx
                inv_a = ix
            elif axis == np.uint32(1):
                o = oy
                d = dy
                inv_a = iy
            else:
                o = oz
                d = dz
                inv_a = iz
            below = node + 1
            above = np.int32(info >> np.uint32(2))
            if o == s:
                if d == _F0:
                    # ray lies in the plane: both sides, same interval
                    sp = _push(st_node, st_t0, st_t1, sp, above, t0, t1)
                    node = below
                    continue
                # origin on the plane: only the side the ray enters, except that a hit at
                # t = 0 on the other side still counts when the interval starts at 0
                if d < _F0:
                    first = below
                    second = above
                else:
                    first = above
                    second = below
                if t0 <= _F0:
                    sp = _push(st_node, st_t0, st_t1, sp, second, t0, t0)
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
                if tp >= _F0:
                    tp_lo = tp * _WDN
                    tp_hi = tp * _WUP
                else:
                    tp_lo = tp * _WUP
                    tp_hi = tp * _WDN
                if tp_lo > t1 or tp < _F0:
                    node = first
                elif tp_hi < t0:
                    node = second
                else:
                    sp = _push(st_node, st_t0, st_t1, sp, second, tp_lo if tp_lo > t0 else t0, t1)
                    node = first
                    if tp_hi < t1:
                        t1 = tp_hi
                continue
            if tp > t1 or tp <= _F0:
                node = first
            elif tp < t0:
                node = second
            else:
                sp = _push(st_node, st_t0, st_t1, sp, second, tp, t1)
                node = first
                t1 = tp
            continue
        # leaf
        n = np.int32(info >> np.uint32(2))
        start = np.int32(nodes[2 * node])
        for j in range(start, start + n):
            if count:
                n_tris += 1
            if robust:
                hit, t, u, v = watertight_pre(ox, oy, oz, kx, ky, kz, sx, sy, sz, tmin, best_t, ltri, j)
            else:
                hit, t, u, v = moller_trumbore_select(ox, oy, oz, dx, dy, dz, tmin, best_t, ltri, j)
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
                    return -1, miss_t, _F0, _F0, n_nodes, n_tris
                return best_p, best_t, best_u, best_v, n_nodes, n_tris
            sp -= 1
            t0 = st_t0[sp]
            if best_p >= 0 and best_t < t0:
                continue
            node = st_node[sp]
            t1 = st_t1[sp]
            break


# Rows of the packet scratch ``L``: a flat float32 array, row i of lane k at i * PACKET + k. One
# array with compile-time row offsets lets LLVM prove that a lane loop's loads and stores do not
# overlap, so it vectorises the loops without runtime alias checks (with one array per quantity,
# or a 2-D array, it needs such checks and then judges an 8-iteration loop not worth it). The
# best prim id is kept as a float32 for the same reason: exact while ids < 2**24 (the renderer
# falls back to single rays above that).
_OX, _OY, _OZ, _DX, _DY, _DZ, _IX, _IY, _IZ = 0, 1, 2, 3, 4, 5, 6, 7, 8
_TMIN, _T0, _T1, _BT, _BU, _BV, _BP = 9, 10, 11, 12, 13, 14, 15
_HIT = 16  # any-hit packets: -1 no ray or missed the root box, 0 searching, 1 occluded
# Leaves: the active lanes' rays packed into slots (``_pack_active``), one row each for
# the origin and direction (_SO .. _SO + 5), tmin, tmax, the slot's hit flag and its lane.
_SO, _STMIN, _STMAX, _SHIT, _SLANE = 17, 23, 24, 25, 26
# closest-hit leaves also carry each slot's best u, v and prim (its best t is _STMAX)
_SBU, _SBV, _SBP = 27, 28, 29
_LANE_ROWS = 30
HALF = PACKET // 2
_NINF = np.float32(-np.inf)
_PINF = np.float32(np.inf)
MAX_PACKET_PRIMS = 1 << 24
_EMPTY = np.uint32(LEAF)  # the node word of a leaf with no triangles (LEAF | 0 << 2)


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def _split_lanes(L, RA, SF, spu, s, axis, any_hit):
    """Every lane's step at a split, ``_trace``'s three cases without a branch. With
    c = t_split where it is > 0, else +inf, the near child's interval is [t0, min(t1, c)] and
    the far child's [max(t0, c), t1]: c > t1 empties the far one, c < t0 the near one, and
    otherwise both are exactly ``_trace``'s. The near interval replaces the current one (_T0,
    _T1); the far one goes to stack slot ``spu`` as (t0, t1, pruning bound), the bound being c
    where ``_trace`` pushes the far child and -inf where it goes straight there (so the caller
    only moves ``sp``; nothing is copied on a push). Returns "some active lane" flags: (origin
    below the plane, origin on or above it, origin on it, entering near, entering far)."""
    # "any" reductions in booleans: integer counts (int64 in numba) halve the vector width
    any_lt = False
    any_ge = False
    any_eq = False
    any_near = False
    any_far = False
    for k in range(PACKET):
        oa = RA[axis, k]
        ia = RA[axis, PACKET + k]
        t0 = L[_T0 * PACKET + k]
        t1 = L[_T1 * PACKET + k]
        tp = (s - oa) * ia
        c = tp if tp > _F0 else _PINF
        nt1 = min(t1, c)
        ft0 = max(t0, c)
        L[_T1 * PACKET + k] = unmasked(nt1)
        SF[spu, k] = ft0
        SF[spu, PACKET + k] = t1
        if not any_hit:  # the prune bound: any hit prunes by its answers, not by distance
            SF[spu, 2 * PACKET + k] = c if c >= t0 else _NINF
        act = t0 <= t1
        any_lt |= act & (oa < s)
        any_ge |= act & (oa >= s)
        any_eq |= act & (oa == s)
        any_near |= t0 <= nt1
        any_far |= ft0 <= t1
    return any_lt, any_ge, any_eq, any_near, any_far


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def _swap_lanes(L, RA, SF, spu, s, axis):
    """Any-hit packets at a split whose lanes disagree on the near / far order: after
    ``_split_lanes`` the packet goes into the child below the plane first, so a lane whose origin
    is on or above the plane swaps its near interval (current) with its far one (stack slot
    ``spu``). Returns (some lane active in the child below, some lane active in the one above)."""
    any_below = False
    any_above = False
    for k in range(PACKET):
        swap = RA[axis, k] >= s
        t0 = L[_T0 * PACKET + k]
        t1 = L[_T1 * PACKET + k]
        f0 = SF[spu, k]
        f1 = SF[spu, PACKET + k]
        L[_T0 * PACKET + k] = unmasked(f0 if swap else t0)
        L[_T1 * PACKET + k] = unmasked(f1 if swap else t1)
        SF[spu, k] = t0 if swap else f0
        SF[spu, PACKET + k] = t1 if swap else f1
        any_below |= (f0 <= f1) if swap else (t0 <= t1)
        any_above |= (t0 <= t1) if swap else (f0 <= f1)
    return any_below, any_above


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def _pack_active(L, any_hit):
    """The lanes active at this node (interval not empty), in lane order: their numbers go to
    the slots' lane row, and where there are at most HALF of them, their rays (closest hit:
    with their best u, v, prim) to the slot rows. Returns how many there are. The numbers are
    written branch-free (each lane to the next free slot, which only an active lane advances),
    then only the active lanes' rays are copied, which costs less than copying every lane's
    branch-free."""
    n = 0
    for k in range(PACKET):
        L[_SLANE * PACKET + n] = np.float32(k)
        n += L[_T0 * PACKET + k] <= L[_T1 * PACKET + k]
    if n <= HALF:
        for i in range(n):
            k = np.int64(L[_SLANE * PACKET + i])
            for a in range(6):
                L[(_SO + a) * PACKET + i] = L[(_OX + a) * PACKET + k]
            L[_STMIN * PACKET + i] = L[_TMIN * PACKET + k]
            L[_STMAX * PACKET + i] = L[_BT * PACKET + k]
            if not any_hit:
                L[_SBU * PACKET + i] = L[_BU * PACKET + k]
                L[_SBV * PACKET + i] = L[_BV * PACKET + k]
                L[_SBP * PACKET + i] = L[_BP * PACKET + k]
    return n


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def _closest_hit_slots(L, ltri, lprim, start, nn, n):
    """``_any_hit_slots`` for closest hits: each slot's best (t, u, v, prim) updated as the
    PACKET-lane loop updates its lane's, then written back. A lane meets the same triangles in
    the same order with the same update, so its best hit is the same bit for bit."""
    for j in range(start, start + nn):
        p = np.float32(lprim[j])
        tri = load_triangle(ltri, j)
        for k in range(HALF):
            inside, t, u, v = _slot_candidate(L, k, tri)
            bt = L[_STMAX * PACKET + k]
            bu = L[_SBU * PACKET + k]
            bv = L[_SBV * PACKET + k]
            bp = L[_SBP * PACKET + k]
            upd = replaces_best(inside, t, p, L[_STMIN * PACKET + k], bt, bp)
            L[_STMAX * PACKET + k] = t if upd else bt
            L[_SBU * PACKET + k] = u if upd else bu
            L[_SBV * PACKET + k] = v if upd else bv
            L[_SBP * PACKET + k] = p if upd else bp
    for i in range(n):
        k = np.int64(L[_SLANE * PACKET + i])
        L[_BT * PACKET + k] = L[_STMAX * PACKET + i]
        L[_BU * PACKET + k] = L[_SBU * PACKET + i]
        L[_BV * PACKET + k] = L[_SBV * PACKET + i]
        L[_BP * PACKET + k] = L[_SBP * PACKET + i]


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def _slot_candidate(L, k, tri):
    """``mt_candidate`` of slot ``k``'s ray and a triangle's nine loaded values ``tri``."""
    p0x, p0y, p0z, e1x, e1y, e1z, e2x, e2y, e2z = tri
    return mt_candidate(L[_SO * PACKET + k], L[(_SO + 1) * PACKET + k], L[(_SO + 2) * PACKET + k],
                        L[(_SO + 3) * PACKET + k], L[(_SO + 4) * PACKET + k], L[(_SO + 5) * PACKET + k],
                        p0x, p0y, p0z, e1x, e1y, e1z, e2x, e2y, e2z)


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def _any_hit_slots(L, ltri, start, nn, n):
    """Any-hit leaf test of triangles ``start .. start + nn`` against the first ``n`` (<= HALF)
    slots of ``_pack_active``: HALF-lane loops, one vector wide on AVX2, half the arithmetic of
    the PACKET-lane loop. A slot that hits marks its lane occluded (and inactive) after the
    leaf. The same (ray, triangle) pairs are tested as in the PACKET-lane loop, with the same
    operations, so the answers are the same: a lane's answer is the OR of its tests, whatever
    their order."""
    for k in range(HALF):  # slots n.. hold stale rays (or none yet): tested, never read back
        L[_SHIT * PACKET + k] = _F0
    for j in range(start, start + nn):
        tri = load_triangle(ltri, j)
        for k in range(HALF):
            inside, t, u, v = _slot_candidate(L, k, tri)
            hit = inside & (t >= L[_STMIN * PACKET + k]) & (t <= L[_STMAX * PACKET + k])
            L[_SHIT * PACKET + k] = unmasked(_F1 if hit else L[_SHIT * PACKET + k])
    for k in range(n):
        if L[_SHIT * PACKET + k] > _F0:
            lane = np.int64(L[_SLANE * PACKET + k])
            L[_HIT * PACKET + lane] = _F1
            L[_T0 * PACKET + lane] = _PINF


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def _trace_packet(lane, o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi, L, RA, st_node, SF,
                  any_hit):
    """Rays ``lane[k]`` (k < PACKET; -1: no ray in that lane) traversed together, their answers
    left in ``L`` (``_store_hits`` writes closest hits out; ``_HIT`` holds any-hit answers).
    False when a lane's origin lies on a split plane, or (closest hit) when the lanes disagree
    on a split's near / far order: the caller then traces them one by one with ``_trace``.

    Each lane replays ``_trace``'s decisions exactly — its own interval [t0, t1] (empty: lane
    inactive at this node), the same three split cases, the same pop-time pruning, applied only
    to entries ``_trace`` would have pushed (the prune bound is the pushed t0, -inf where ``_trace``
    descends straight into the far child and so never prunes it) — and the packet walks the
    nodes in the same front-to-back order, so a lane tests exactly ``_trace``'s leaves in its
    order with the same best_t at each test (less the empty leaves, which the packet skips and
    which test nothing): results equal bit for bit. What the packet saves is
    one node fetch and one branch per node for all lanes, and lane loops without branches that
    LLVM turns into SIMD. ``SF``: the stack's per-lane (t0, t1, prune bound), flat like ``L``.

    ``any_hit`` (a compile-time constant): whether a lane is occluded depends only on which
    leaves its intervals reach, not on their order, so lanes that disagree on the near / far
    order stay in the packet (``_swap_lanes``); a lane stops at its first hit in [tmin, tmax],
    is never pruned otherwise, and the packet ends when every lane has stopped. The answers are
    ``_trace``'s any-hit answers exactly."""
    alive = 0
    for k in range(PACKET):
        t0 = _PINF
        t1 = _NINF
        L[_BT * PACKET + k] = _F0
        r = lane[k]
        if r >= 0:
            ok = True
            t0 = tmin[r]
            t1 = tmax[r]
            L[_TMIN * PACKET + k] = t0
            L[_BT * PACKET + k] = t1
            for a in range(3):
                oa = o[r, a]
                da = d[r, a]
                inv = _F1 / da
                L[(_OX + a) * PACKET + k] = oa
                RA[a, k] = oa
                RA[a, PACKET + k] = inv
                L[(_DX + a) * PACKET + k] = da
                L[(_IX + a) * PACKET + k] = inv
                inside, t0, t1 = _clip_slab(oa, da, inv, lo[a], hi[a], t0, t1, False)
                ok &= inside
            if not ok or not (t0 <= t1):
                t0 = _PINF
                t1 = _NINF
            else:
                alive += 1
            if any_hit:
                L[_HIT * PACKET + k] = _F0 if t0 <= t1 else np.float32(-1.0)
        else:
            if any_hit:
                L[_HIT * PACKET + k] = np.float32(-1.0)
            for a in range(_TMIN + 1):
                L[a * PACKET + k] = _F0
            for a in range(3):
                RA[a, k] = _F0
                RA[a, PACKET + k] = _F0
        L[_T0 * PACKET + k] = t0
        L[_T1 * PACKET + k] = t1
        L[_BU * PACKET + k] = _F0
        L[_BV * PACKET + k] = _F0
        L[_BP * PACKET + k] = np.float32(-1.0)
    node = 0
    sp = 0 if alive else -1  # -1: straight to the output
    while sp >= 0:
        info = nodes[2 * node + 1]
        axis = info & np.uint32(3)
        if axis != np.uint32(3):
            s = splits[2 * node]
            any_lt, any_ge, any_eq, any_near, any_far = _split_lanes(L, RA, SF, np.uint64(sp), s,
                                                                     np.uint64(axis), any_hit)
            if any_eq:
                return False
            if any_lt and any_ge:
                if not any_hit:
                    return False
                any_near, any_far = _swap_lanes(L, RA, SF, np.uint64(sp), s, np.uint64(axis))
            below = node + 1
            above = np.int32(info >> np.uint32(2))
            if any_lt:
                first = below
                second = above
            else:
                first = above
                second = below
            # an empty leaf is not entered (see the module docstring); neither child: next entry
            go_near = any_near and nodes[2 * first + 1] != _EMPTY
            go_far = any_far and nodes[2 * second + 1] != _EMPTY
            if go_near:
                st_node[sp] = second
                sp += np.int64(go_far)
                node = first
                continue
            if go_far:
                # far child only: every active lane descends straight into it, as _trace does
                spu = np.uint64(sp)  # unsigned: numba adds no negative-index wraparound
                for k in range(PACKET):
                    L[_T0 * PACKET + k] = SF[spu, k]
                    L[_T1 * PACKET + k] = SF[spu, PACKET + k]
                node = second
                continue
        else:
            # leaf: few lanes active (the usual case), test only those, packed; else every
            # triangle against every lane, inactive lanes masked out of the update
            nn = np.int32(info >> np.uint32(2))
            start = np.int32(nodes[2 * node])
            n_act = _pack_active(L, any_hit)
            if n_act <= HALF:
                if any_hit:
                    _any_hit_slots(L, ltri, start, nn, n_act)
                else:
                    _closest_hit_slots(L, ltri, lprim, start, nn, n_act)
                nn = 0
            for j in range(start, start + nn):
                p = np.float32(lprim[j])
                p0x, p0y, p0z, e1x, e1y, e1z, e2x, e2y, e2z = load_triangle(ltri, j)
                for k in range(PACKET):
                    ox = L[_OX * PACKET + k]
                    oy = L[_OY * PACKET + k]
                    oz = L[_OZ * PACKET + k]
                    dx = L[_DX * PACKET + k]
                    dy = L[_DY * PACKET + k]
                    dz = L[_DZ * PACKET + k]
                    best_t = L[_BT * PACKET + k]
                    bu = L[_BU * PACKET + k]
                    bv = L[_BV * PACKET + k]
                    bp = L[_BP * PACKET + k]
                    act = L[_T0 * PACKET + k] <= L[_T1 * PACKET + k]
                    inside, t, u, v = mt_candidate(ox, oy, oz, dx, dy, dz, p0x, p0y, p0z,
                                                   e1x, e1y, e1z, e2x, e2y, e2z)
                    if any_hit:
                        # best_t stays tmax; an occluded lane leaves the packet's later tests
                        hit = act & inside & (t >= L[_TMIN * PACKET + k]) & (t <= best_t)
                        L[_HIT * PACKET + k] = unmasked(_F1 if hit else L[_HIT * PACKET + k])
                        L[_T0 * PACKET + k] = unmasked(_PINF if hit else L[_T0 * PACKET + k])
                        continue
                    upd = act & replaces_best(inside, t, p, L[_TMIN * PACKET + k], best_t, bp)
                    L[_BT * PACKET + k] = t if upd else best_t
                    L[_BU * PACKET + k] = u if upd else bu
                    L[_BV * PACKET + k] = v if upd else bv
                    L[_BP * PACKET + k] = p if upd else bp
            if any_hit:
                searching = False
                for k in range(PACKET):
                    searching |= L[_HIT * PACKET + k] == _F0
                if not searching:
                    break
        # pop; a lane skips the entry where _trace would (its closest hit lies before the entry);
        # any hit: an occluded lane skips every entry
        while True:
            if sp == 0:
                sp = -1
                break
            sp -= 1
            spu = np.uint64(sp)  # unsigned: numba adds no negative-index wraparound
            any_act = False
            for k in range(PACKET):
                t0 = SF[spu, k]
                t1 = SF[spu, PACKET + k]
                if any_hit:
                    prune = L[_HIT * PACKET + k] != _F0
                else:
                    prune = (L[_BP * PACKET + k] >= _F0) & (L[_BT * PACKET + k] < SF[spu, 2 * PACKET + k])
                L[_T0 * PACKET + k] = _PINF if prune else t0
                L[_T1 * PACKET + k] = _NINF if prune else t1
                any_act |= (not prune) & (t0 <= t1)
            if any_act:
                node = st_node[sp]
                break
    return True


@nb.njit(inline="always", error_model="numpy", cache=True)
def _store_hits(lane, L, out_t, out_prim, out_u, out_v):
    """Write the closest hits a ``_trace_packet`` left in ``L`` to the outputs."""
    for k in range(PACKET):
        r = lane[k]
        if r < 0:
            continue
        bp = L[_BP * PACKET + k]
        if bp < _F0:
            out_prim[r] = -1
            out_t[r] = _PINF
            out_u[r] = _F0
            out_v[r] = _F0
        else:
            out_prim[r] = np.int32(bp)
            out_t[r] = L[_BT * PACKET + k]
            out_u[r] = L[_BU * PACKET + k]
            out_v[r] = L[_BV * PACKET + k]


@nb.njit(inline="always", error_model="numpy", cache=True)
def _packet_scratch(stack_size):
    """A chunk's packet state: lane rows ``L``, per-axis origins and reciprocals ``RA``, per-lane
    stack intervals ``SF`` and the lanes' ray ids."""
    return (np.empty(_LANE_ROWS * PACKET, np.float32), np.empty((3, 2 * PACKET), np.float32),
            np.empty((stack_size, 3 * PACKET), np.float32), np.empty(PACKET, np.int64))


@nb.njit(inline="always", error_model="numpy", cache=True)
def _packet_lanes(q, n, width, tiles_x, height, lane):
    """Fill ``lane`` with the rays of packet ``q`` (-1 where none). ``width`` 0: PACKET
    consecutive rays. Else the rays are a row-major image ``width`` pixels wide, and packet q is
    the TILE×TILE tile (q // tiles_x, q % tiles_x), lane k its pixel (k // TILE, k % TILE),
    clipped at the image's right and bottom edges."""
    if width == 0:
        for k in range(PACKET):
            r = q * PACKET + k
            lane[k] = r if r < n else -1
    else:
        row0 = (q // tiles_x) * TILE
        col0 = (q % tiles_x) * TILE
        for k in range(PACKET):
            row = row0 + k // TILE
            col = col0 + k % TILE
            lane[k] = row * width + col if (row < height and col < width) else -1


@nb.njit(inline="always", error_model="numpy", cache=True)
def _trace_into(r, o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi, st_node, st_t0, st_t1,
                out_t, out_prim, out_u, out_v, out_nodes, out_tris, robust):
    """Closest hit of ray ``r`` with ``_trace``, written to the outputs (counters where they are
    arrays, not None): the one-ray step of every intersect kernel."""
    p, t, u, v, cn, ct = _trace(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2],
                                 tmin[r], tmax[r], nodes, splits, ltri, lprim, lo, hi,
                                 st_node, st_t0, st_t1, False, out_nodes is not None, robust)
    out_prim[r] = p
    out_t[r] = t
    out_u[r] = u
    out_v[r] = v
    if out_nodes is not None:
        out_nodes[r] = cn
    if out_tris is not None:
        out_tris[r] = ct


@nb.njit(inline="always", error_model="numpy", cache=True)
def _occluded_one(r, o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi, st_node, st_t0, st_t1,
                  robust):
    """Whether ray ``r`` hits anything in [tmin, tmax] (``_trace``, exit at the first hit)."""
    p, t, u, v, cn, ct = _trace(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r],
                                 nodes, splits, ltri, lprim, lo, hi, st_node, st_t0, st_t1, True,
                                 False, robust)
    return p >= 0


@nb.njit(inline="always", error_model="numpy", cache=True)
def _stacks(stack_size):
    """One traversal stack (node, t0, t1), per worker."""
    return (np.empty(stack_size, np.int32), np.empty(stack_size, np.float32),
            np.empty(stack_size, np.float32))


# Each traversal is one kernel source, built once per mode by a factory with ``robust`` as a
# closure constant (see renderers/naive.py for why not ``numba.literally`` or a function
# argument): the fast kernel holds no robust code, and both stay in numba's on-disk cache.
#
# Compile time: numba inlines an ``inline="always"`` function by re-running its front end and
# deep-copying its IR at every call site, which costs more the bigger the callee, so each kernel
# calls the one-ray step (``_trace_into`` / ``_occluded_one``) at one site only, through the lane
# array in both the packet and the one-ray paths. A packet's fallback and the per-ray loop as
# two sites, with any-hit's chunk loop an inline function of its own, compiled much longer; the
# lane array's one extra load per ray does not show in the traversal times.
def _closest_hit_kernel(robust: bool):
    @nb.njit(nogil=True, error_model="numpy", cache=True)
    def closest_hit(o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi, stack_size,
                    out_t, out_prim, out_u, out_v, out_nodes, out_tris, packets, width, next_chunk):
        """Closest hit for every ray, one worker of ``renderers._sched.run_workers``.
        ``out_nodes``/``out_tris`` are (N,) int32 or None; ``packets`` (fast mode only): trace
        packets of PACKET rays with ``_trace_packet`` first, and where a packet's lanes
        disagree, its rays one by one; ``width`` (packets only): the rays' image width
        (``RayBatch.width``; 0 = unknown), packets are then TILE×TILE tiles."""
        n = o.shape[0]
        packets = packets and not robust
        height = n // width if width else 0
        tiles_x = (width + TILE - 1) // TILE
        if packets:
            n_items = tiles_x * ((height + TILE - 1) // TILE) if width else (n + PACKET - 1) // PACKET
        else:
            n_items = n
        size, n_chunks = chunking(next_chunk, n_items, PACKET if packets else 1)
        st_node, st_t0, st_t1 = _stacks(stack_size)
        L, RA, SF, lane = _packet_scratch(stack_size if packets else 0)
        lanes = PACKET if packets else 1
        # The chunk's work stays in the kernel: moved into an inline function, the packet path
        # ran measurably slower.
        while True:
            c = fetch_add(next_chunk, 0, np.int64(1))
            if c >= n_chunks:
                break
            first = c * size
            end = min(n_items, first + size)
            for q in range(first, end):
                if packets:
                    if width:  # the rays of a tile traced a few packets later (renderers._prefetch)
                        prefetch_tile(q + AHEAD, n, width, tiles_x, o, d, tmin, tmax)
                    _packet_lanes(q, n, width, tiles_x, height, lane)
                    if _trace_packet(lane, o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi,
                                     L, RA, st_node, SF, False):
                        _store_hits(lane, L, out_t, out_prim, out_u, out_v)
                        continue
                else:
                    lane[0] = q
                for k in range(lanes):
                    if lane[k] >= 0:
                        _trace_into(lane[k], o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi,
                                    st_node, st_t0, st_t1, out_t, out_prim, out_u, out_v, out_nodes,
                                    out_tris, robust)

    return closest_hit


def _any_hit_kernel(robust: bool):
    @nb.njit(nogil=True, error_model="numpy", cache=True)
    def any_hit(o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi, stack_size, out, packets,
                next_chunk):
        """``out[r]``: ray r hits something in [tmin, tmax], one worker of
        ``renderers._sched.run_workers``. ``packets`` (fast mode only): packets of PACKET
        consecutive rays (shadow rays of neighbouring pixels are neighbours in the batch) traced
        with ``_trace_packet``, one by one where a lane's origin lies on a split plane."""
        packets = packets and not robust
        n = o.shape[0]
        n_items = (n + PACKET - 1) // PACKET if packets else n
        size, n_chunks = chunking(next_chunk, n_items, PACKET if packets else 1)
        st_node, st_t0, st_t1 = _stacks(stack_size)
        L, RA, SF, lane = _packet_scratch(stack_size if packets else 0)
        lanes = PACKET if packets else 1
        while True:
            c = fetch_add(next_chunk, 0, np.int64(1))
            if c >= n_chunks:
                break
            for q in range(c * size, min(n_items, (c + 1) * size)):
                together = False
                if packets:
                    _packet_lanes(q, n, 0, 0, 0, lane)
                    together = _trace_packet(lane, o, d, tmin, tmax, nodes, splits, ltri, lprim, lo,
                                             hi, L, RA, st_node, SF, True)
                else:
                    lane[0] = q
                for k in range(lanes):
                    r = lane[k]
                    if r < 0:
                        continue
                    if together:
                        out[r] = L[_HIT * PACKET + k] > _F0
                    else:
                        out[r] = _occluded_one(r, o, d, tmin, tmax, nodes, splits, ltri, lprim, lo,
                                               hi, st_node, st_t0, st_t1, robust)

    return any_hit


_KERNELS = {robust: (_closest_hit_kernel(robust), _any_hit_kernel(robust)) for robust in (False, True)}
parallel_launchers(globals(), {f"_{'wt' if robust else 'fast'}_{kind}": k for robust, pair in _KERNELS.items()
                               for kind, k in zip(("closest_hit", "any_hit"), pair)})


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
        "packets": Param(bool, True, f"trace {PACKET} rays together: {TILE}x{TILE} pixel tiles of "
                                     "camera rays in intersect, consecutive rays in occluded (same "
                                     "answers; not with robust, nor intersect with counters)"),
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
        self._n_triangles = scene.n_triangles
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
        return (tree.nodes.reshape(-1), self._splits.reshape(-1), self._ltri, self._lprim, tree.lo, tree.hi,
                tree.max_depth + 2)

    def intersect(self, rays: RayBatch, counters: bool = False) -> Hits:
        n = len(rays)
        t, prim, u, v, cn, ct = hit_outputs(n, counters)
        if n:
            # packets keep the best prim id as a float32 (exact below 2**24, see L)
            packets = (self.params["packets"] and not counters and rays.width > 0
                       and self._n_triangles < MAX_PACKET_PRIMS)
            run_workers(_KERNELS[self.params["robust"]][0], *rays.kernel_arrays(), *self._args(), t,
                        prim, u, v, cn, ct, packets, int(rays.width))
        return Hits(t, prim, u, v, cn, ct)

    def occluded(self, rays: RayBatch) -> np.ndarray:
        n = len(rays)
        out = worker_output(n, np.bool_)
        if n:
            run_workers(_KERNELS[self.params["robust"]][1], *rays.kernel_arrays(), *self._args(), out,
                        self.params["packets"])
        return out
