"""kd-cpu's packet traversal: PACKET rays walk the flat KD-tree together (``renderers.kd_cpu``
has the reasons: Wald-style lanes that replay the single-ray decisions exactly, any-hit lanes
that may disagree on the near / far order, leaves that test only the active lanes, empty
leaves skipped), plus the root-box clip that the packet and the one-ray path share.

The lane state is ``renderers._lanes``' flat layout (rows ``OX`` .. ``SBP``); ``RA`` holds the
lanes' origin and 1/d per axis, so a split reads one row by its axis, and ``SF`` the stack's
per-lane (t0, t1, prune bound), flat like ``L``. ``_trace`` in the docstrings below is kd-cpu's
one-ray traversal (``renderers.kd_cpu._trace``), whose decisions the lanes replay.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from renderers._kdtree import LEAF
from renderers._lanes import (BP, BT, BU, BV, DX, DY, DZ, F0, F1, HALF, HIT, IX, NINF, OX, OY, OZ, PACKET,
                              PINF, SBP, SBU, SBV, SHIT, SLANE, SO, STMAX, STMIN, T0, T1, TMIN, lane_scratch,
                              lane_candidate, unmasked, widen)
from renderers._numba_tri import load_triangle, mt_candidate, replaces_best

_EMPTY = np.uint32(LEAF)  # the node word of a leaf with no triangles (LEAF | 0 << 2)


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def clip_slab(o, d, inv, lo, hi, t0, t1, robust):
    """Clip the interval [t0, t1] to the root box's slab [lo, hi] on one axis, for a ray with
    origin ``o``, direction ``d`` and ``inv = 1 / d`` on that axis: (inside, t0, t1), inside
    False when the ray runs parallel to the slab outside it. ``d == 0`` takes a branch so that
    (lo - o) * inf never meets 0; a NaN distance leaves the interval as it is."""
    if d == F0:
        return not (o < lo or o > hi), t0, t1
    ta = (lo - o) * inv
    tb = (hi - o) * inv
    if ta > tb:
        tc = ta
        ta = tb
        tb = tc
    ta, tb = widen(ta, tb, robust)  # robust: both ends outward (pbrt widens only the far end)
    if ta > t0:
        t0 = ta
    if tb < t1:
        t1 = tb
    return True, t0, t1


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def _split_lanes(L, RA, SF, spu, s, axis, any_hit):
    """Every lane's step at a split, ``_trace``'s three cases without a branch. With
    c = t_split where it is > 0, else +inf, the near child's interval is [t0, min(t1, c)] and
    the far child's [max(t0, c), t1]: c > t1 empties the far one, c < t0 the near one, and
    otherwise both are exactly ``_trace``'s. The near interval replaces the current one (T0,
    T1); the far one goes to stack slot ``spu`` as (t0, t1, pruning bound), the bound being c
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
        t0 = L[T0 * PACKET + k]
        t1 = L[T1 * PACKET + k]
        tp = (s - oa) * ia
        c = tp if tp > F0 else PINF
        nt1 = min(t1, c)
        ft0 = max(t0, c)
        L[T1 * PACKET + k] = unmasked(nt1)
        SF[spu, k] = ft0
        SF[spu, PACKET + k] = t1
        if not any_hit:  # the prune bound: any hit prunes by its answers, not by distance
            SF[spu, 2 * PACKET + k] = c if c >= t0 else NINF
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
        t0 = L[T0 * PACKET + k]
        t1 = L[T1 * PACKET + k]
        f0 = SF[spu, k]
        f1 = SF[spu, PACKET + k]
        L[T0 * PACKET + k] = unmasked(f0 if swap else t0)
        L[T1 * PACKET + k] = unmasked(f1 if swap else t1)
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
        L[SLANE * PACKET + n] = np.float32(k)
        n += L[T0 * PACKET + k] <= L[T1 * PACKET + k]
    if n <= HALF:
        for i in range(n):
            k = np.int64(L[SLANE * PACKET + i])
            for a in range(6):
                L[(SO + a) * PACKET + i] = L[(OX + a) * PACKET + k]
            L[STMIN * PACKET + i] = L[TMIN * PACKET + k]
            L[STMAX * PACKET + i] = L[BT * PACKET + k]
            if not any_hit:
                L[SBU * PACKET + i] = L[BU * PACKET + k]
                L[SBV * PACKET + i] = L[BV * PACKET + k]
                L[SBP * PACKET + i] = L[BP * PACKET + k]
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
            inside, t, u, v = lane_candidate(L, SO, k, tri)
            bt = L[STMAX * PACKET + k]
            bu = L[SBU * PACKET + k]
            bv = L[SBV * PACKET + k]
            bp = L[SBP * PACKET + k]
            upd = replaces_best(inside, t, p, L[STMIN * PACKET + k], bt, bp)
            L[STMAX * PACKET + k] = t if upd else bt
            L[SBU * PACKET + k] = u if upd else bu
            L[SBV * PACKET + k] = v if upd else bv
            L[SBP * PACKET + k] = p if upd else bp
    for i in range(n):
        k = np.int64(L[SLANE * PACKET + i])
        L[BT * PACKET + k] = L[STMAX * PACKET + i]
        L[BU * PACKET + k] = L[SBU * PACKET + i]
        L[BV * PACKET + k] = L[SBV * PACKET + i]
        L[BP * PACKET + k] = L[SBP * PACKET + i]


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def _any_hit_slots(L, ltri, start, nn, n):
    """Any-hit leaf test of triangles ``start .. start + nn`` against the first ``n`` (<= HALF)
    slots of ``_pack_active``: HALF-lane loops, one vector wide on AVX2, half the arithmetic of
    the PACKET-lane loop. A slot that hits marks its lane occluded (and inactive) after the
    leaf. The same (ray, triangle) pairs are tested as in the PACKET-lane loop, with the same
    operations, so the answers are the same: a lane's answer is the OR of its tests, whatever
    their order."""
    for k in range(HALF):  # slots n.. hold stale rays (or none yet): tested, never read back
        L[SHIT * PACKET + k] = F0
    for j in range(start, start + nn):
        tri = load_triangle(ltri, j)
        for k in range(HALF):
            inside, t, u, v = lane_candidate(L, SO, k, tri)
            hit = inside & (t >= L[STMIN * PACKET + k]) & (t <= L[STMAX * PACKET + k])
            L[SHIT * PACKET + k] = unmasked(F1 if hit else L[SHIT * PACKET + k])
    for k in range(n):
        if L[SHIT * PACKET + k] > F0:
            lane = np.int64(L[SLANE * PACKET + k])
            L[HIT * PACKET + lane] = F1
            L[T0 * PACKET + lane] = PINF


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def trace_packet(lane, o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi, L, RA, st_node, SF,
                 any_hit):
    """Rays ``lane[k]`` (k < PACKET; -1: no ray in that lane) traversed together, their answers
    left in ``L`` (``renderers._lanes.store_hits`` / ``store_occluded`` write them out).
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
        t0 = PINF
        t1 = NINF
        L[BT * PACKET + k] = F0
        r = lane[k]
        if r >= 0:
            ok = True
            t0 = tmin[r]
            t1 = tmax[r]
            L[TMIN * PACKET + k] = t0
            L[BT * PACKET + k] = t1
            for a in range(3):
                oa = o[r, a]
                da = d[r, a]
                inv = F1 / da
                L[(OX + a) * PACKET + k] = oa
                RA[a, k] = oa
                RA[a, PACKET + k] = inv
                L[(DX + a) * PACKET + k] = da
                L[(IX + a) * PACKET + k] = inv
                inside, t0, t1 = clip_slab(oa, da, inv, lo[a], hi[a], t0, t1, False)
                ok &= inside
            if not ok or not (t0 <= t1):
                t0 = PINF
                t1 = NINF
            else:
                alive += 1
            if any_hit:
                L[HIT * PACKET + k] = F0 if t0 <= t1 else np.float32(-1.0)
        else:
            if any_hit:
                L[HIT * PACKET + k] = np.float32(-1.0)
            for a in range(TMIN + 1):
                L[a * PACKET + k] = F0
            for a in range(3):
                RA[a, k] = F0
                RA[a, PACKET + k] = F0
        L[T0 * PACKET + k] = t0
        L[T1 * PACKET + k] = t1
        L[BU * PACKET + k] = F0
        L[BV * PACKET + k] = F0
        L[BP * PACKET + k] = np.float32(-1.0)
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
                    L[T0 * PACKET + k] = SF[spu, k]
                    L[T1 * PACKET + k] = SF[spu, PACKET + k]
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
                    ox = L[OX * PACKET + k]
                    oy = L[OY * PACKET + k]
                    oz = L[OZ * PACKET + k]
                    dx = L[DX * PACKET + k]
                    dy = L[DY * PACKET + k]
                    dz = L[DZ * PACKET + k]
                    best_t = L[BT * PACKET + k]
                    bu = L[BU * PACKET + k]
                    bv = L[BV * PACKET + k]
                    bp = L[BP * PACKET + k]
                    act = L[T0 * PACKET + k] <= L[T1 * PACKET + k]
                    inside, t, u, v = mt_candidate(ox, oy, oz, dx, dy, dz, p0x, p0y, p0z,
                                                   e1x, e1y, e1z, e2x, e2y, e2z)
                    if any_hit:
                        # best_t stays tmax; an occluded lane leaves the packet's later tests
                        hit = act & inside & (t >= L[TMIN * PACKET + k]) & (t <= best_t)
                        L[HIT * PACKET + k] = unmasked(F1 if hit else L[HIT * PACKET + k])
                        L[T0 * PACKET + k] = unmasked(PINF if hit else L[T0 * PACKET + k])
                        continue
                    upd = act & replaces_best(inside, t, p, L[TMIN * PACKET + k], best_t, bp)
                    L[BT * PACKET + k] = t if upd else best_t
                    L[BU * PACKET + k] = u if upd else bu
                    L[BV * PACKET + k] = v if upd else bv
                    L[BP * PACKET + k] = p if upd else bp
            if any_hit:
                searching = False
                for k in range(PACKET):
                    searching |= L[HIT * PACKET + k] == F0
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
                    prune = L[HIT * PACKET + k] != F0
                else:
                    prune = (L[BP * PACKET + k] >= F0) & (L[BT * PACKET + k] < SF[spu, 2 * PACKET + k])
                L[T0 * PACKET + k] = PINF if prune else t0
                L[T1 * PACKET + k] = NINF if prune else t1
                any_act |= (not prune) & (t0 <= t1)
            if any_act:
                node = st_node[sp]
                break
    return True



@nb.njit(inline="always", error_model="numpy", cache=True)
def packet_scratch(stack_size, packets):
    """A worker's packet state: lane rows ``L``, per-axis origins and reciprocals ``RA``,
    per-lane stack intervals ``SF`` (``stack_size`` entries) and the lanes' ray ids."""
    L, lane = lane_scratch(packets)
    return (L, np.empty((3, 2 * PACKET), np.float32),
            np.empty((stack_size if packets else 0, 3 * PACKET), np.float32), lane)

