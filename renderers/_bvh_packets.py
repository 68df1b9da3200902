"""bvh-cpu's packets: PACKET rays walk the BVH2 together (``renderers.bvh_cpu`` has the reasons:
each lane prunes and updates as one ray does, a node is visited if any lane's box test passes,
children in the packet's majority direction order), and the near / far step that the packet and
the one-ray traversal share.

The lane state is ``renderers._lanes``' flat layout: rows ``OX`` .. ``BP`` for the rays and
their best hits, ``ACT`` for the box test at the current node, ``HIT`` for any-hit answers.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from renderers._bvh import LEAF_AXIS
from renderers._lanes import (ACT, BP, BT, BU, BV, DX, DY, DZ, F0, F1, HIT, IX, IY, IZ, NINF, OX, OY, OZ,
                              PACKET, PINF, TMIN, WUP, lane_candidate, unmasked)
from renderers._numba_tri import load_triangle

# word 7 of a node: n_tris | axis << 16 (renderers._bvh)
U16 = np.uint32(16)
MASK16 = np.uint32(0xFFFF)
LEAF = np.uint32(LEAF_AXIS)


@nb.njit(inline="always", error_model="numpy", cache=True)
def descend(stack, sp, cur, w7, nodes_u, neg_x, neg_y, neg_z):
    """At interior node ``cur`` (word 7 ``w7``), the next node and stack size: the child on the
    side the ray comes from (``neg_*``: the direction's sign per axis, True when negative, read on
    the node's split axis) is visited next, the other pushed. The left child is ``cur + 1``, the
    right one is word 6."""
    axis = w7 >> U16
    neg = neg_x if axis == np.uint32(0) else (neg_y if axis == np.uint32(1) else neg_z)
    second = np.int32(nodes_u[cur, 6])
    if neg:  # the ray comes from the second child's side: visit it first
        stack[sp] = cur + 1
        return second, sp + 1
    stack[sp] = second
    return cur + 1, sp + 1


@nb.njit(inline="always", error_model="numpy", cache=True)
def packet_load(lane, o, d, tmin, tmax, L):
    """Load the rays ``lane`` (-1: none) into L; returns the majority direction sign per axis
    (True: negative), which orders the packet's children. ``1/d`` of a zero component is stored
    as +inf whatever the zero's sign: the lane slab test takes min / max of the two plane
    distances (no per-lane plane select), and with +inf a NaN from ``0 · inf`` then lands where
    it is ignored, giving the same box decisions as ``renderers.bvh_cpu._span`` (accept iff lo <= o <= hi)."""
    neg_x = 0
    neg_y = 0
    neg_z = 0
    for k in range(PACKET):
        r = lane[k]
        if r >= 0:
            L[OX * PACKET + k] = o[r, 0]
            L[OY * PACKET + k] = o[r, 1]
            L[OZ * PACKET + k] = o[r, 2]
            L[DX * PACKET + k] = d[r, 0]
            L[DY * PACKET + k] = d[r, 1]
            L[DZ * PACKET + k] = d[r, 2]
            ix = F1 / d[r, 0] if d[r, 0] != F0 else PINF
            iy = F1 / d[r, 1] if d[r, 1] != F0 else PINF
            iz = F1 / d[r, 2] if d[r, 2] != F0 else PINF
            L[IX * PACKET + k] = ix
            L[IY * PACKET + k] = iy
            L[IZ * PACKET + k] = iz
            L[TMIN * PACKET + k] = tmin[r]
            L[BT * PACKET + k] = tmax[r]
            neg_x += ix < F0
            neg_y += iy < F0
            neg_z += iz < F0
        else:  # an empty lane: its interval [inf, -inf] is never active
            for row in range(IZ + 1):
                L[row * PACKET + k] = F1
            L[TMIN * PACKET + k] = PINF
            L[BT * PACKET + k] = NINF
        L[BU * PACKET + k] = F0
        L[BV * PACKET + k] = F0
        L[BP * PACKET + k] = np.float32(-1.0)
    half = PACKET // 2
    return neg_x > half, neg_y > half, neg_z > half


@nb.njit(inline="always", error_model="numpy", cache=True)
def packet_box(L, nodes, cur):
    """Slab test of node ``cur`` against every lane's [tmin, best t]: sets row ACT (1 / 0) and
    returns whether any lane is active. Branch-free min / max only, so the loop vectorises."""
    b0 = nodes[cur, 0]
    b1 = nodes[cur, 1]
    b2 = nodes[cur, 2]
    b3 = nodes[cur, 3]
    b4 = nodes[cur, 4]
    b5 = nodes[cur, 5]
    any_act = False
    for k in range(PACKET):
        ox = L[OX * PACKET + k]
        oy = L[OY * PACKET + k]
        oz = L[OZ * PACKET + k]
        ix = L[IX * PACKET + k]
        iy = L[IY * PACKET + k]
        iz = L[IZ * PACKET + k]
        ax = (b0 - ox) * ix
        bx = (b3 - ox) * ix
        ay = (b1 - oy) * iy
        by = (b4 - oy) * iy
        az = (b2 - oz) * iz
        bz = (b5 - oz) * iz
        # min(lo, hi) is NaN only when the lo distance is (origin on lo, 1/d = +inf): ignored
        # by the outer max; max(hi, lo) likewise for the far end (see packet_load)
        near = max(max(max(L[TMIN * PACKET + k], min(ax, bx)), min(ay, by)), min(az, bz))
        far = min(min(min(PINF, max(bx, ax)), max(by, ay)), max(bz, az)) * WUP
        far = min(far, L[BT * PACKET + k])
        act = near <= far
        L[ACT * PACKET + k] = F1 if act else F0
        any_act |= act
    return any_act



@nb.njit(inline="always", error_model="numpy", cache=True)
def _closest_leaf(L, ltri, lprim, first, n):
    """Triangles [first, first + n) against the lanes whose box test passed: each lane's best
    (t, u, v, prim) updated as ``renderers._numba_tri.leaf_hits`` updates one ray's (the same
    tie rule). Every row is read into a local before the select: a read inside the select
    compiled to masked loads and stores (``renderers._lanes.unmasked`` says why those cost)."""
    for j in range(first, first + n):
        p = np.float32(lprim[j])
        tri = load_triangle(ltri, j)
        for k in range(PACKET):
            inside, t, u, v = lane_candidate(L, OX, k, tri)
            bt = L[BT * PACKET + k]
            bu = L[BU * PACKET + k]
            bv = L[BV * PACKET + k]
            bp = L[BP * PACKET + k]
            upd = ((L[ACT * PACKET + k] > F0) & inside & (t >= L[TMIN * PACKET + k])
                   & (t <= bt) & ((bp < F0) | (t < bt) | (p < bp)))
            L[BT * PACKET + k] = t if upd else bt
            L[BU * PACKET + k] = u if upd else bu
            L[BV * PACKET + k] = v if upd else bv
            L[BP * PACKET + k] = p if upd else bp


@nb.njit(inline="always", error_model="numpy", cache=True)
def _occlude_leaf(L, ltri, first, n, live):
    """Triangles [first, first + n) against the lanes whose box test passed: a lane that hits
    one in [tmin, tmax] is occluded (row HIT) and retired (tmin = +inf fails every later box
    test). Returns whether all ``live`` lanes are occluded."""
    for j in range(first, first + n):
        tri = load_triangle(ltri, j)
        for k in range(PACKET):
            inside, t, u, v = lane_candidate(L, OX, k, tri)
            act = L[ACT * PACKET + k]
            occ = L[HIT * PACKET + k]
            hit = ((act > F0) & inside & (t >= L[TMIN * PACKET + k])
                   & (t <= L[BT * PACKET + k]))
            L[HIT * PACKET + k] = unmasked(F1 if hit else occ)
            L[ACT * PACKET + k] = unmasked(F0 if hit else act)
    done = 0
    for k in range(PACKET):
        occ = L[HIT * PACKET + k] > F0
        done += occ
        L[TMIN * PACKET + k] = PINF if occ else L[TMIN * PACKET + k]
    return done >= live


@nb.njit(inline="always", error_model="numpy", cache=True)
def trace_packet(lane, o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, L, stack, any_hit):
    """The PACKET rays ``lane`` (-1: no ray) through the BVH2, their answers left in ``L``
    (``renderers._lanes.store_hits`` / ``store_occluded`` write them out). One skeleton for both
    hit kinds, ``any_hit`` a compile-time constant. Closest hit: each lane prunes and updates as
    ``renderers.bvh_cpu._trace2`` does. Any hit: a lane that finds a hit is retired and the
    packet stops when every lane is; the answer per ray does not depend on the visiting order,
    since the box tests use the fixed [tmin, tmax]."""
    neg_x, neg_y, neg_z = packet_load(lane, o, d, tmin, tmax, L)
    live = 0
    if any_hit:
        for k in range(PACKET):
            L[HIT * PACKET + k] = F0  # 1: occluded
            live += lane[k] >= 0
    cur = 0
    sp = 0
    while True:
        if packet_box(L, nodes, cur):
            w7 = nodes_u[cur, 7]
            if (w7 >> U16) != LEAF:
                cur, sp = descend(stack, sp, cur, w7, nodes_u, neg_x, neg_y, neg_z)
                continue
            first = np.int32(nodes_u[cur, 6])
            n = np.int32(w7 & MASK16)
            if any_hit:
                if _occlude_leaf(L, ltri, first, n, live):
                    break
            else:
                _closest_leaf(L, ltri, lprim, first, n)
        if sp == 0:
            break
        sp -= 1
        cur = stack[sp]
