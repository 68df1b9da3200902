"""``bvh-cpu``: a bounding volume hierarchy on the CPU — binned SAH build (``renderers._bvh``),
numba traversal of a BVH2 (pbrt-v4's 32-byte depth-first nodes) or of wide nodes (4 or 8
children, boxes structure-of-arrays), parallel over rays.

Choices and reasons
- **Build**: ``renderers._bvh.build_bvh`` (binned SAH, pbrt-v4's cost model, O(N log N),
  subtrees in parallel); ``width`` 4 / 8 collapses the same BVH2 (``collapse_wide``), so every
  width references the same leaves and answers the same.
- **Packed leaf triangles**: as in kd-cpu, triangles are copied in leaf order as
  ``[p0, e1, e2]`` rows (raw vertices in robust mode), so a leaf's triangles are contiguous and a
  test needs no indirection: 36 bytes per triangle, reported as ``extra["leaf_tri_bytes"]`` and
  not in ``accel_bytes`` (nodes + triangle index), which is what the ≤ 40 bytes per triangle
  budget counts.
- **Slab test** (pbrt-v4 ``Bounds3::IntersectP`` with precomputed ``1/d`` and direction signs):
  the near and far planes are picked per axis by the sign of ``1/d`` (so ``d = −0`` picks like
  a negative direction and yields −inf, not +inf), and the interval is combined with
  comparisons that ignore a NaN: ``0 · inf`` (a zero direction component and an origin exactly
  on the slab plane) leaves that axis unconstrained, which visits the box — the conservative
  answer for a ray lying in the box's face plane — without a branch per axis. An unused wide
  slot holds the empty box (lo = +inf, hi = −inf), which this test always misses.
  Fast mode widens the far distance by 1 + 2γ₃ as pbrt does; robust mode widens both ends
  outward by 2γ₃, sign-aware (Ize 2013, "Robust BVH ray traversal": a distance
  ``(p − o)·(1/d)`` is three roundings away from the exact one), so no box the ray touches is
  missed.
- **BVH2 traversal** (pbrt-v4 ``BVHAggregate::Intersect``): a node's box is tested when it is
  visited; at an interior node the child on the side the ray comes from (direction sign on the
  split axis) is visited first and the other pushed. **Wide traversal**: one branch-free loop
  over the ``width`` slots (a compile-time constant: kernels are made per width) tests every
  child box and gathers a hit mask without stores; the hit children are pushed sorted by entry
  distance, far to near, so the nearest is visited next (Embree's order; a direction-sign order
  is not defined for 4 or 8 children). Entries that start beyond the closest hit so far are
  skipped when popped. The slot loop is laid out for SIMD but stays scalar under numba, whose
  pipeline runs LLVM's SLP vectoriser off and whose loop vectoriser does not take 4- or
  8-iteration loops (checked in the generated assembly); wide nodes still cut node visits and
  stack traffic, but the 16-lane packets on the BVH2 are where the SIMD width is used.
- **Closest hit, ties**: a node is pruned only when it starts strictly beyond the closest hit,
  and a hit at the same ``t`` replaces the current one only with a lower triangle id, so the
  answer is the lowest (t, prim) over all hit triangles whatever order the nodes are visited
  in: widths 2, 4, 8 give the same hits (tests/renderers/test_bvh_cpu.py). ``occluded`` returns
  at the first hit (pbrt-v4 ``IntersectP``).
- **Intersection**: float32 Möller–Trumbore (``renderers._numba_tri``, one-branch form) in fast
  mode; robust mode: the watertight test (``renderers._watertight``, ray shear set up once per
  ray) on raw vertices.
- **Packets** (``packets=True``, width 2, fast mode; ``intersect`` without counters, and
  ``occluded``): 16 rays walk the BVH2 together: for ``intersect`` a 4×4 pixel tile of a batch
  that says it is an image (``RayBatch.width``; other batches go one ray at a time, since their
  consecutive rays need not be coherent and on incoherent ray sets packets ran slower), for
  ``occluded`` 16 consecutive rays (the pipeline's shadow rays come in 4×4-tile order of their
  pixels, toward one light: coherent). A node is tested against all lanes in one branch-free
  lane loop (min / max only; it vectorises), visited if any lane hits it, and its children are
  ordered by the packet's majority direction sign; leaf triangles are tested against the lanes
  whose own box test passed. Each lane prunes and updates exactly as one ray does, so the
  answers are those of the single-ray path (the same lowest (t, prim)); an occlusion lane
  retires at its first hit and the packet ends when all have. Lane state lives in one flat
  float32 array with compile-time row offsets so LLVM proves the lane loops alias-free
  (kd-cpu's layout); the prim id is kept there as float32, exact below 2²⁴ triangles, above
  which single rays run. A leaf's lane update reads every row into a local first and the
  any-hit rows go through ``renderers._lanes.unmasked``: a read inside the select, or a select
  of a constant against the old value, compiled to masked loads and stores, which AMD Zen cores
  microcode. Unlike kd-cpu's packets no lane disagreement forces a fallback: a BVH
  node is one box for every lane, whatever their directions. Camera tiles prefetch the rays
  of the tile a few packets ahead (``renderers._prefetch``; kd-cpu does the same, for the same
  reason).
- **SAH constants**: pbrt-v4's cost model with a node step worth 4 triangle tests and leaves of
  up to 16 (pbrt-v4: 1/2 and 255). The 16-lane leaf loop makes a triangle test cheap next to a
  node visit (a stack pop, a box, a branch), so bigger leaves pay: of traversal_cost 0.5, 2, 4
  and 6 tried on the dragon's camera rays, the packet rate rose up to 4 and was flat beyond,
  while the tree shrank (0.5 gives over 40 bytes per triangle); single rays lose a little
  from the bigger leaves.
- **Counters** (``intersect(counters=True)``, single rays): nodes visited (BVH2: every node
  whose box is tested, leaves included; wide: interior nodes, whose W child boxes are tested
  together), triangles tested, and box tests (``Hits.boxes``: the BVH2's node count, W times the
  wide node count), so widths compare on the work their box tests do as well as on node visits.
- **Float32, no fastmath**, every constant ``np.float32``. Rays go in chunks of 64 to 1024
  (``renderers._sched.chunking``) that ``nt`` threads take from one atomic counter: on a shared
  machine a static split waits for its slowest, descheduled thread. The outputs start on a
  cache line (``worker_output``), so neighbouring chunks, which two threads write at the same
  time, never share one.

Parameters
----------
width : int, default 2
    Children per node: 2 (the BVH2 as flattened, pbrt-v4 layout), 4 or 8 (collapsed wide nodes).
bins : int, default 16
    SAH bins per node (12..32; pbrt-v4 uses 12).
max_leaf : int, default 16
    Largest leaf the SAH may choose (nodes with more triangles are always split).
traversal_cost : float, default 4.0
    SAH cost of a node step relative to one triangle test (pbrt-v4: 1/2; see SAH constants).
robust : bool, default False
    False: Möller–Trumbore and pbrt's far-end slab widening (fast; can leak through shared edges).
    True: watertight triangle test and a conservative slab test widened at both ends.
packets : bool, default True
    ``intersect`` (camera rays: 4×4 pixel tiles) and ``occluded`` (16 consecutive rays) trace
    16-ray packets through the BVH2 (width 2 only; same answers). Ignored with ``robust``, width
    4/8, by ``intersect`` with counters or on batches without an image width, and for scenes of
    2^24 triangles or more.
"""
from __future__ import annotations

import time

import numba as nb
import numpy as np

from harness.contract import BuildInfo, Capabilities, Hits, Param, RayBatch, Renderer
from renderers._bvh import (DEFAULT_BINS, DEFAULT_MAX_LEAF, DEFAULT_TRAVERSAL_COST, LEAF_AXIS, FlatBvh,
                            WideBvh, box_tests, build_bvh, collapse_wide, stack_size)
from renderers._lanes import unmasked
from renderers._prefetch import AHEAD, prefetch_tile
from renderers._sched import chunking, fetch_add, hit_outputs, parallel_launchers, run_workers, worker_output
from renderers._numba_tri import moller_trumbore_select, mt_candidate, pack_triangles
from renderers._robust import RobustMode
from renderers._watertight import pack_vertices, ray_setup, watertight_pre
from scenes.model import Scene

PACKET = 16
TILE = 4
MAX_PACKET_PRIMS = 1 << 24
_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_PINF = np.float32(np.inf)
_NINF = np.float32(-np.inf)
_G3 = 3 * 2.0**-24 / (1 - 3 * 2.0**-24)
_WUP = np.float32(1.0 + 2.0 * _G3)   # pbrt's far-end factor 1 + 2 gamma(3)
_WDN = np.float32(1.0 - 2.0 * _G3)
_U16 = np.uint32(16)
_MASK16 = np.uint32(0xFFFF)
_LEAF = np.uint32(LEAF_AXIS)


@nb.njit(inline="always", cache=True)
def _widen(near, far, robust):
    """Fast: far · (1 + 2γ₃) (pbrt). Robust: both ends outward by 2γ₃ whatever their sign
    (a product keeps ±inf infinite, where an additive widening would not)."""
    if robust:
        near = near * (_WDN if near >= _F0 else _WUP)
        far = far * (_WUP if far >= _F0 else _WDN)
    else:
        far = far * _WUP
    return near, far


@nb.njit(inline="always", cache=True)
def _span(b0, b1, b2, b3, b4, b5, ox, oy, oz, ix, iy, iz, nx, ny, nz):
    """Slab distances (near, far) of box [b0..b2, b3..b5] for a ray with 1/d = (ix, iy, iz);
    nx/ny/nz: 1 where that component of 1/d is negative (near plane = hi). A NaN (0 · inf) leaves
    its axis unconstrained: numba's max / min keep their first argument when the second is NaN."""
    lx = b3 if nx else b0
    hx = b0 if nx else b3
    ly = b4 if ny else b1
    hy = b1 if ny else b4
    lz = b5 if nz else b2
    hz = b2 if nz else b5
    t0x = (lx - ox) * ix
    t1x = (hx - ox) * ix
    t0y = (ly - oy) * iy
    t1y = (hy - oy) * iy
    t0z = (lz - oz) * iz
    t1z = (hz - oz) * iz
    # numba's max(a, b) / min(a, b) return a unless b compares greater / smaller: a NaN
    # second argument is ignored, and the results compile to selects, not branches
    near = max(max(max(_NINF, t0x), t0y), t0z)
    far = min(min(min(_PINF, t1x), t1y), t1z)
    return near, far


@nb.njit(inline="always", cache=True)
def _leaf(ox, oy, oz, dx, dy, dz, kx, ky, kz, sx, sy, sz, tmin, first, n, ltri, lprim,
          best_t, best_p, best_u, best_v, any_hit, robust):
    """Test triangles [first, first + n) of the packed leaf arrays; returns the updated best
    (t, prim, u, v) and whether the search is over (any_hit and something was hit)."""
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


@nb.njit(inline="always", error_model="numpy", cache=True)
def _trace2(ox, oy, oz, dx, dy, dz, tmin, tmax, nodes, nodes_u, ltri, lprim, stack,
            any_hit, count, robust):
    """One ray through the BVH2. Returns (prim, t, u, v, nodes_visited, tris_tested)."""
    n_nodes = 0
    n_tris = 0
    kx = 0
    ky = 1
    kz = 2
    sx = _F0
    sy = _F0
    sz = _F0
    if robust:
        ok, kx, ky, kz, sx, sy, sz = ray_setup(dx, dy, dz)
        if not ok:  # zero direction: the watertight test hits nothing
            return -1, _PINF, _F0, _F0, n_nodes, n_tris
    ix = _F1 / dx
    iy = _F1 / dy
    iz = _F1 / dz
    nx = ix < _F0  # d = -0 gives 1/d = -inf: negative, as it must be
    ny = iy < _F0
    nz = iz < _F0
    best_t = tmax
    best_p = -1
    best_u = _F0
    best_v = _F0
    cur = 0
    sp = 0
    while True:
        if count:
            n_nodes += 1
        near, far = _span(nodes[cur, 0], nodes[cur, 1], nodes[cur, 2], nodes[cur, 3], nodes[cur, 4],
                          nodes[cur, 5], ox, oy, oz, ix, iy, iz, nx, ny, nz)
        near, far = _widen(near, far, robust)
        if near < tmin:
            near = tmin
        if far > best_t:
            far = best_t
        if near <= far:
            w7 = nodes_u[cur, 7]
            if (w7 >> _U16) == _LEAF:
                n = np.int32(w7 & _MASK16)
                first = np.int32(nodes_u[cur, 6])
                if count:
                    n_tris += n
                best_t, best_p, best_u, best_v, done = _leaf(
                    ox, oy, oz, dx, dy, dz, kx, ky, kz, sx, sy, sz, tmin, first, n, ltri, lprim,
                    best_t, best_p, best_u, best_v, any_hit, robust)
                if done:
                    return best_p, best_t, best_u, best_v, n_nodes, n_tris
            else:
                axis = w7 >> _U16
                neg = nx if axis == np.uint32(0) else (ny if axis == np.uint32(1) else nz)
                second = np.int32(nodes_u[cur, 6])
                if neg:  # the ray comes from the second child's side: visit it first
                    stack[sp] = cur + 1
                    cur = second
                else:
                    stack[sp] = second
                    cur = cur + 1
                sp += 1
                continue
        if sp == 0:
            break
        sp -= 1
        cur = stack[sp]
    if best_p < 0:
        return -1, _PINF, _F0, _F0, n_nodes, n_tris
    return best_p, best_t, best_u, best_v, n_nodes, n_tris


# --------------------------------------------------------------------------- packets (BVH2)

# rows of the packet's lane state L (flat float32, row r of lane k at r * PACKET + k)
_OX, _OY, _OZ, _DX, _DY, _DZ, _IX, _IY, _IZ, _TMIN, _BT, _BU, _BV, _BP, _ACT = range(15)
_LANE_ROWS = 15


@nb.njit(inline="always", error_model="numpy", cache=True)
def _packet_load(lane, o, d, tmin, tmax, L):
    """Load the rays ``lane`` (-1: none) into L; returns the majority direction sign per axis
    (True: negative), which orders the packet's children. ``1/d`` of a zero component is stored
    as +inf whatever the zero's sign: the lane slab test takes min / max of the two plane
    distances (no per-lane plane select), and with +inf a NaN from ``0 · inf`` then lands where
    it is ignored, giving the same box decisions as ``_span`` (accept iff lo <= o <= hi)."""
    neg_x = 0
    neg_y = 0
    neg_z = 0
    for k in range(PACKET):
        r = lane[k]
        if r >= 0:
            L[_OX * PACKET + k] = o[r, 0]
            L[_OY * PACKET + k] = o[r, 1]
            L[_OZ * PACKET + k] = o[r, 2]
            L[_DX * PACKET + k] = d[r, 0]
            L[_DY * PACKET + k] = d[r, 1]
            L[_DZ * PACKET + k] = d[r, 2]
            ix = _F1 / d[r, 0] if d[r, 0] != _F0 else _PINF
            iy = _F1 / d[r, 1] if d[r, 1] != _F0 else _PINF
            iz = _F1 / d[r, 2] if d[r, 2] != _F0 else _PINF
            L[_IX * PACKET + k] = ix
            L[_IY * PACKET + k] = iy
            L[_IZ * PACKET + k] = iz
            L[_TMIN * PACKET + k] = tmin[r]
            L[_BT * PACKET + k] = tmax[r]
            neg_x += ix < _F0
            neg_y += iy < _F0
            neg_z += iz < _F0
        else:  # an empty lane: its interval [inf, -inf] is never active
            for row in range(_IZ + 1):
                L[row * PACKET + k] = _F1
            L[_TMIN * PACKET + k] = _PINF
            L[_BT * PACKET + k] = _NINF
        L[_BU * PACKET + k] = _F0
        L[_BV * PACKET + k] = _F0
        L[_BP * PACKET + k] = np.float32(-1.0)
    half = PACKET // 2
    return neg_x > half, neg_y > half, neg_z > half


@nb.njit(inline="always", error_model="numpy", cache=True)
def _packet_box(L, nodes, cur):
    """Slab test of node ``cur`` against every lane's [tmin, best t]: sets row _ACT (1 / 0) and
    returns whether any lane is active. Branch-free min / max only, so the loop vectorises."""
    b0 = nodes[cur, 0]
    b1 = nodes[cur, 1]
    b2 = nodes[cur, 2]
    b3 = nodes[cur, 3]
    b4 = nodes[cur, 4]
    b5 = nodes[cur, 5]
    any_act = False
    for k in range(PACKET):
        ox = L[_OX * PACKET + k]
        oy = L[_OY * PACKET + k]
        oz = L[_OZ * PACKET + k]
        ix = L[_IX * PACKET + k]
        iy = L[_IY * PACKET + k]
        iz = L[_IZ * PACKET + k]
        ax = (b0 - ox) * ix
        bx = (b3 - ox) * ix
        ay = (b1 - oy) * iy
        by = (b4 - oy) * iy
        az = (b2 - oz) * iz
        bz = (b5 - oz) * iz
        # min(lo, hi) is NaN only when the lo distance is (origin on lo, 1/d = +inf): ignored
        # by the outer max; max(hi, lo) likewise for the far end (see _packet_load)
        near = max(max(max(L[_TMIN * PACKET + k], min(ax, bx)), min(ay, by)), min(az, bz))
        far = min(min(min(_PINF, max(bx, ax)), max(by, ay)), max(bz, az)) * _WUP
        far = min(far, L[_BT * PACKET + k])
        act = near <= far
        L[_ACT * PACKET + k] = _F1 if act else _F0
        any_act |= act
    return any_act


@nb.njit(inline="always", error_model="numpy", cache=True)
def _trace_packet(lane, o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, L, stack,
                  out_t, out_prim, out_u, out_v):
    """Closest hits of the PACKET rays ``lane`` (-1: no ray) through the BVH2, written to the
    outputs. Each lane prunes and updates as ``_trace2`` does (see the module docstring)."""
    mneg_x, mneg_y, mneg_z = _packet_load(lane, o, d, tmin, tmax, L)
    cur = 0
    sp = 0
    while True:
        if _packet_box(L, nodes, cur):
            w7 = nodes_u[cur, 7]
            if (w7 >> _U16) == _LEAF:
                first = np.int32(nodes_u[cur, 6])
                for j in range(first, first + np.int32(w7 & _MASK16)):
                    p = np.float32(lprim[j])
                    p0x = ltri[j, 0]
                    p0y = ltri[j, 1]
                    p0z = ltri[j, 2]
                    e1x = ltri[j, 3]
                    e1y = ltri[j, 4]
                    e1z = ltri[j, 5]
                    e2x = ltri[j, 6]
                    e2y = ltri[j, 7]
                    e2z = ltri[j, 8]
                    for k in range(PACKET):
                        inside, t, u, v = mt_candidate(
                            L[_OX * PACKET + k], L[_OY * PACKET + k], L[_OZ * PACKET + k],
                            L[_DX * PACKET + k], L[_DY * PACKET + k], L[_DZ * PACKET + k],
                            p0x, p0y, p0z, e1x, e1y, e1z, e2x, e2y, e2z)
                        bt = L[_BT * PACKET + k]
                        bu = L[_BU * PACKET + k]
                        bv = L[_BV * PACKET + k]
                        bp = L[_BP * PACKET + k]
                        upd = ((L[_ACT * PACKET + k] > _F0) & inside & (t >= L[_TMIN * PACKET + k])
                               & (t <= bt) & ((bp < _F0) | (t < bt) | (p < bp)))
                        L[_BT * PACKET + k] = t if upd else bt
                        L[_BU * PACKET + k] = u if upd else bu
                        L[_BV * PACKET + k] = v if upd else bv
                        L[_BP * PACKET + k] = p if upd else bp
            else:
                axis = w7 >> _U16
                neg = mneg_x if axis == np.uint32(0) else (mneg_y if axis == np.uint32(1) else mneg_z)
                second = np.int32(nodes_u[cur, 6])
                if neg:
                    stack[sp] = cur + 1
                    cur = second
                else:
                    stack[sp] = second
                    cur = cur + 1
                sp += 1
                continue
        if sp == 0:
            break
        sp -= 1
        cur = stack[sp]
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
def _occlude_packet(lane, o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, L, stack, out):
    """Any hit of the PACKET rays ``lane`` through the BVH2. A lane that finds a hit is retired
    (its interval emptied), and the packet stops when every lane is retired; the answer per ray
    does not depend on the visiting order, since the box tests use the fixed [tmin, tmax]."""
    mneg_x, mneg_y, mneg_z = _packet_load(lane, o, d, tmin, tmax, L)
    for k in range(PACKET):
        L[_BP * PACKET + k] = _F0  # 1: occluded
    live = 0
    for k in range(PACKET):
        live += lane[k] >= 0
    cur = 0
    sp = 0
    while True:
        if _packet_box(L, nodes, cur):
            w7 = nodes_u[cur, 7]
            if (w7 >> _U16) == _LEAF:
                first = np.int32(nodes_u[cur, 6])
                for j in range(first, first + np.int32(w7 & _MASK16)):
                    p0x = ltri[j, 0]
                    p0y = ltri[j, 1]
                    p0z = ltri[j, 2]
                    e1x = ltri[j, 3]
                    e1y = ltri[j, 4]
                    e1z = ltri[j, 5]
                    e2x = ltri[j, 6]
                    e2y = ltri[j, 7]
                    e2z = ltri[j, 8]
                    for k in range(PACKET):
                        inside, t, u, v = mt_candidate(
                            L[_OX * PACKET + k], L[_OY * PACKET + k], L[_OZ * PACKET + k],
                            L[_DX * PACKET + k], L[_DY * PACKET + k], L[_DZ * PACKET + k],
                            p0x, p0y, p0z, e1x, e1y, e1z, e2x, e2y, e2z)
                        act = L[_ACT * PACKET + k]
                        bp = L[_BP * PACKET + k]
                        hit = ((act > _F0) & inside & (t >= L[_TMIN * PACKET + k])
                               & (t <= L[_BT * PACKET + k]))
                        L[_BP * PACKET + k] = unmasked(_F1 if hit else bp)
                        L[_ACT * PACKET + k] = unmasked(_F0 if hit else act)
                done = 0
                for k in range(PACKET):
                    occ = L[_BP * PACKET + k] > _F0
                    done += occ
                    L[_TMIN * PACKET + k] = _PINF if occ else L[_TMIN * PACKET + k]
                if done >= live:
                    break
            else:
                axis = w7 >> _U16
                neg = mneg_x if axis == np.uint32(0) else (mneg_y if axis == np.uint32(1) else mneg_z)
                second = np.int32(nodes_u[cur, 6])
                if neg:
                    stack[sp] = cur + 1
                    cur = second
                else:
                    stack[sp] = second
                    cur = cur + 1
                sp += 1
                continue
        if sp == 0:
            break
        sp -= 1
        cur = stack[sp]
    for k in range(PACKET):
        r = lane[k]
        if r >= 0:
            out[r] = L[_BP * PACKET + k] > _F0


@nb.njit(inline="always", error_model="numpy", cache=True)
def _packet_lanes(q, n, width, tiles_x, height, lane):
    """Rays of packet ``q`` into ``lane`` (-1 where none): PACKET consecutive rays (``width`` 0),
    or the TILE×TILE tile (q // tiles_x, q % tiles_x) of a row-major image ``width`` wide,
    clipped at the right and bottom edges."""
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


# --------------------------------------------------------------------------- kernels


@nb.njit(inline="always", error_model="numpy", cache=True)
def _store(r, res, out_t, out_prim, out_u, out_v, out_nodes, out_tris):
    p, t, u, v, cn, ct = res
    out_prim[r] = p
    out_t[r] = t
    out_u[r] = u
    out_v[r] = v
    if out_nodes is not None:
        out_nodes[r] = cn
    if out_tris is not None:
        out_tris[r] = ct


@nb.njit(nogil=True, error_model="numpy", cache=True)
def _intersect2(o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, ssize,
                out_t, out_prim, out_u, out_v, out_nodes, out_tris, packets, width, next_chunk):
    """Closest hits through the BVH2, fast mode; ``packets``: PACKET-ray packets (tiles of an
    image ``width`` wide when width > 0)."""
    n = o.shape[0]
    if packets:
        height = n // width if width else 0
        tiles_x = (width + TILE - 1) // TILE
        n_units = tiles_x * ((height + TILE - 1) // TILE) if width else (n + PACKET - 1) // PACKET
    else:
        height = 0
        tiles_x = 0
        n_units = n
    per_chunk, n_chunks = chunking(next_chunk, n_units, PACKET if packets else 1)
    stack = np.empty(ssize, np.int32)
    L = np.empty(_LANE_ROWS * PACKET if packets else 0, np.float32)
    lane = np.empty(PACKET, np.int64)
    while True:
        c = fetch_add(next_chunk, 0, np.int64(1))
        if c >= n_chunks:
            break
        if packets:
            for q in range(c * per_chunk, min(n_units, (c + 1) * per_chunk)):
                if width:  # the rays of a tile traced a few packets later (renderers._prefetch)
                    prefetch_tile(q + AHEAD, n, width, tiles_x, o, d, tmin, tmax)
                _packet_lanes(q, n, width, tiles_x, height, lane)
                _trace_packet(lane, o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, L, stack,
                              out_t, out_prim, out_u, out_v)
            continue
        for r in range(c * per_chunk, min(n, (c + 1) * per_chunk)):
            res = _trace2(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r],
                          nodes, nodes_u, ltri, lprim, stack, False, out_nodes is not None, False)
            _store(r, res, out_t, out_prim, out_u, out_v, out_nodes, out_tris)


@nb.njit(nogil=True, error_model="numpy", cache=True)
def _intersect2_wt(o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, ssize,
                   out_t, out_prim, out_u, out_v, out_nodes, out_tris, next_chunk):
    """``_intersect2`` in robust mode (watertight test, conservative slabs), single rays."""
    n = o.shape[0]
    size, n_chunks = chunking(next_chunk, n, 1)
    stack = np.empty(ssize, np.int32)
    while True:
        c = fetch_add(next_chunk, 0, np.int64(1))
        if c >= n_chunks:
            break
        for r in range(c * size, min(n, (c + 1) * size)):
            res = _trace2(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r],
                          nodes, nodes_u, ltri, lprim, stack, False, out_nodes is not None, True)
            _store(r, res, out_t, out_prim, out_u, out_v, out_nodes, out_tris)


@nb.njit(nogil=True, error_model="numpy", cache=True)
def _occluded2(o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, ssize, out, packets, next_chunk):
    """Any hit through the BVH2, fast mode; ``packets``: PACKET consecutive rays at a time
    (shadow rays of neighbouring pixels toward one light are coherent)."""
    n = o.shape[0]
    n_units = (n + PACKET - 1) // PACKET if packets else n
    per_chunk, n_chunks = chunking(next_chunk, n_units, PACKET if packets else 1)
    stack = np.empty(ssize, np.int32)
    L = np.empty(_LANE_ROWS * PACKET if packets else 0, np.float32)
    lane = np.empty(PACKET, np.int64)
    while True:
        c = fetch_add(next_chunk, 0, np.int64(1))
        if c >= n_chunks:
            break
        if packets:
            for q in range(c * per_chunk, min(n_units, (c + 1) * per_chunk)):
                _packet_lanes(q, n, 0, 0, 0, lane)
                _occlude_packet(lane, o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, L, stack, out)
            continue
        for r in range(c * per_chunk, min(n, (c + 1) * per_chunk)):
            res = _trace2(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r],
                          nodes, nodes_u, ltri, lprim, stack, True, False, False)
            out[r] = res[0] >= 0


@nb.njit(nogil=True, error_model="numpy", cache=True)
def _occluded2_wt(o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, ssize, out, next_chunk):
    """``_occluded2`` in robust mode, single rays. Apart from the fast kernel, as
    ``_intersect2_wt`` is, so that each inlines ``_trace2`` once: numba re-runs and deep-copies
    an inline callee at every call site, and one kernel with a runtime ``robust`` branch
    compiled both modes for a run that uses one."""
    n = o.shape[0]
    size, n_chunks = chunking(next_chunk, n, 1)
    stack = np.empty(ssize, np.int32)
    while True:
        c = fetch_add(next_chunk, 0, np.int64(1))
        if c >= n_chunks:
            break
        for r in range(c * size, min(n, (c + 1) * size)):
            res = _trace2(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r],
                          nodes, nodes_u, ltri, lprim, stack, True, False, True)
            out[r] = res[0] >= 0


# --------------------------------------------------------------------------- wide nodes


@nb.njit(inline="always", error_model="numpy", cache=True)
def _wide_slab(boxes, base, onx, ofx, ony, ofy, onz, ofz, k, ox, oy, oz, ix, iy, iz, tmin, best_t,
               robust):
    """(near, far) of slot ``k``'s box clipped to [tmin, best_t]; hit when near <= far."""
    uk = np.uint64(k)
    t0x = (boxes[base + onx + uk] - ox) * ix
    t1x = (boxes[base + ofx + uk] - ox) * ix
    t0y = (boxes[base + ony + uk] - oy) * iy
    t1y = (boxes[base + ofy + uk] - oy) * iy
    t0z = (boxes[base + onz + uk] - oz) * iz
    t1z = (boxes[base + ofz + uk] - oz) * iz
    # numba's max(a, b) / min(a, b) return a unless b compares greater / smaller: a NaN
    # second argument is ignored, and the results compile to selects, not branches
    near = max(max(max(_NINF, t0x), t0y), t0z)
    far = min(min(min(_PINF, t1x), t1y), t1z)
    near, far = _widen(near, far, robust)
    return max(near, tmin), min(far, best_t)


@nb.njit(inline="always", error_model="numpy", cache=True)
def _wide_trace(ox, oy, oz, dx, dy, dz, tmin, tmax, boxes, child, cnt, ltri, lprim, st_node,
                st_cnt, st_t, any_hit, count, robust, W):
    """One ray through the wide BVH; ``boxes`` raveled (K · 6 · W,), ``child`` / ``cnt``
    raveled (K · W,); ``W`` slots per node (a constant where it is inlined). Returns
    (prim, t, u, v, nodes_visited, tris_tested)."""
    row = W  # boxes rows, raveled: node base + row * W + slot
    node_words = 6 * W
    n_nodes = 0
    n_tris = 0
    kx = 0
    ky = 1
    kz = 2
    sx = _F0
    sy = _F0
    sz = _F0
    if robust:
        ok, kx, ky, kz, sx, sy, sz = ray_setup(dx, dy, dz)
        if not ok:
            return -1, _PINF, _F0, _F0, n_nodes, n_tris
    ix = _F1 / dx
    iy = _F1 / dy
    iz = _F1 / dz
    # offsets of the near / far plane rows per axis (rows: lo x, y, z, hi x, y, z); unsigned
    # so that numba adds no negative-index wraparound to the slot loop
    onx = np.uint64(3 * row if ix < _F0 else 0)
    ofx = np.uint64(0 if ix < _F0 else 3 * row)
    ony = np.uint64(4 * row if iy < _F0 else row)
    ofy = np.uint64(row if iy < _F0 else 4 * row)
    onz = np.uint64(5 * row if iz < _F0 else 2 * row)
    ofz = np.uint64(2 * row if iz < _F0 else 5 * row)
    best_t = tmax
    best_p = -1
    best_u = _F0
    best_v = _F0
    st_node[0] = 0
    st_cnt[0] = 0
    st_t[0] = tmin
    sp = 1
    while sp > 0:
        sp -= 1
        if st_t[sp] > best_t:
            continue
        node = st_node[sp]
        c = st_cnt[sp]
        if c > 0:
            if count:
                n_tris += c
            best_t, best_p, best_u, best_v, done = _leaf(
                ox, oy, oz, dx, dy, dz, kx, ky, kz, sx, sy, sz, tmin, node, c, ltri, lprim,
                best_t, best_p, best_u, best_v, any_hit, robust)
            if done:
                return best_p, best_t, best_u, best_v, n_nodes, n_tris
            continue
        if count:
            n_nodes += 1
        base = np.uint64(node) * np.uint64(node_words)
        hits = np.uint32(0)
        for k in range(W):  # every slot in one branch-free loop, no stores (vectorised)
            near, far = _wide_slab(boxes, base, onx, ofx, ony, ofy, onz, ofz, k, ox, oy, oz,
                                   ix, iy, iz, tmin, best_t, robust)
            hits |= np.uint32(near <= far) << np.uint32(k)
        # hit slots go on the stack sorted far to near (insertion sort of at most W entries;
        # a hit slot's entry distance is recomputed, which keeps the loop above store-free),
        # so the nearest child is popped next
        cbase = np.uint64(node) * np.uint64(W)
        first = sp
        for k in range(W):
            if hits & (np.uint32(1) << np.uint32(k)):
                t, _ = _wide_slab(boxes, base, onx, ofx, ony, ofy, onz, ofz, k, ox, oy, oz,
                                  ix, iy, iz, tmin, best_t, robust)
                ch = child[cbase + np.uint64(k)]
                cc = cnt[cbase + np.uint64(k)]
                j = sp
                while j > first and st_t[j - 1] < t:
                    st_t[j] = st_t[j - 1]
                    st_node[j] = st_node[j - 1]
                    st_cnt[j] = st_cnt[j - 1]
                    j -= 1
                st_t[j] = t
                st_node[j] = ch
                st_cnt[j] = cc
                sp += 1
    if best_p < 0:
        return -1, _PINF, _F0, _F0, n_nodes, n_tris
    return best_p, best_t, best_u, best_v, n_nodes, n_tris


def _wide_kernels(W, robust):
    """(intersect, occluded) kernels for wide nodes of ``W`` slots in one mode. Made per width so
    that ``W`` is a compile-time constant: ``_wide_trace`` is inlined into them, so its slot loops
    have a known trip count (LLVM unrolls them fully; numba's pipeline does not vectorise them
    either way, see the module docstring). Made per mode so that each kernel inlines
    ``_wide_trace`` once: numba re-runs and deep-copies an inline callee at every call site, and
    a runtime ``robust`` branch with both modes inlined took twice the compile time of the mode a
    run uses. The closures capture ``W`` and ``robust`` alone, an int and a bool, so numba's disk
    cache finds them again in a new process (a captured dispatcher pickles with a per-process
    id and made every process compile them afresh)."""

    @nb.njit(nogil=True, error_model="numpy", cache=True)
    def intersect(o, d, tmin, tmax, boxes, child, cnt, ltri, lprim, ssize,
                  out_t, out_prim, out_u, out_v, out_nodes, out_tris, next_chunk):
        """Closest hits through the wide BVH (single rays)."""
        n = o.shape[0]
        size, n_chunks = chunking(next_chunk, n, 1)
        st_node = np.empty(ssize, np.int32)
        st_cnt = np.empty(ssize, np.int32)
        st_t = np.empty(ssize, np.float32)
        while True:
            c = fetch_add(next_chunk, 0, np.int64(1))
            if c >= n_chunks:
                break
            for r in range(c * size, min(n, (c + 1) * size)):
                res = _wide_trace(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r],
                                  tmax[r], boxes, child, cnt, ltri, lprim, st_node, st_cnt, st_t,
                                  False, out_nodes is not None, robust, W)
                _store(r, res, out_t, out_prim, out_u, out_v, out_nodes, out_tris)

    @nb.njit(nogil=True, error_model="numpy", cache=True)
    def occluded(o, d, tmin, tmax, boxes, child, cnt, ltri, lprim, ssize, out, next_chunk):
        """Any hit through the wide BVH."""
        n = o.shape[0]
        size, n_chunks = chunking(next_chunk, n, 1)
        st_node = np.empty(ssize, np.int32)
        st_cnt = np.empty(ssize, np.int32)
        st_t = np.empty(ssize, np.float32)
        while True:
            c = fetch_add(next_chunk, 0, np.int64(1))
            if c >= n_chunks:
                break
            for r in range(c * size, min(n, (c + 1) * size)):
                res = _wide_trace(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r],
                                  tmax[r], boxes, child, cnt, ltri, lprim, st_node, st_cnt, st_t,
                                  True, False, robust, W)
                out[r] = res[0] >= 0

    return intersect, occluded


_WIDE = {(w, robust): _wide_kernels(w, robust) for w in (4, 8) for robust in (False, True)}
parallel_launchers(globals(), {
    "_intersect2": _intersect2, "_intersect2_wt": _intersect2_wt, "_occluded2": _occluded2,
    "_occluded2_wt": _occluded2_wt,
    **{f"_wide{w}_{'wt' if robust else 'fast'}_{kind}": k
       for (w, robust), pair in _WIDE.items() for kind, k in zip(("intersect", "occluded"), pair)}})


# --------------------------------------------------------------------------- the renderer


class BvhCpu(RobustMode, Renderer):
    __doc__ = __doc__
    name = "bvh-cpu"
    capabilities = Capabilities(robust_watertight=False, counters=True, device="cpu")
    CONFORMANCE_VARIANTS = [{}, {"robust": True}, {"width": 4}, {"width": 8, "robust": True}]
    PARAMS = {
        "width": Param(int, 2, "children per node: 2 (BVH2), 4 or 8 (wide nodes)", choices=(2, 4, 8)),
        "bins": Param(int, DEFAULT_BINS, "SAH bins per node", minimum=12, maximum=32),
        "max_leaf": Param(int, DEFAULT_MAX_LEAF, "largest leaf the SAH may choose",
                          minimum=1, maximum=255),
        "traversal_cost": Param(float, DEFAULT_TRAVERSAL_COST,
                                "SAH cost of a node step relative to a triangle test", minimum=0.0),
        "robust": Param(bool, False, "watertight triangle test and conservative slab test: no leaks "
                                     "through shared edges, slower"),
        "packets": Param(bool, True, f"intersect: {PACKET}-ray packets (4x4 pixel tiles of camera "
                                     "rays) through the BVH2 (width 2, fast mode; same hits)"),
    }

    def __init__(self, **params):
        super().__init__(**params)
        self._bvh: FlatBvh | None = None
        self._wide: WideBvh | None = None

    def build(self, scene: Scene) -> BuildInfo:
        p = self.params
        t_start = time.perf_counter()
        bvh = build_bvh(scene.vertices, scene.faces, bins=p["bins"], max_leaf=p["max_leaf"],
                        traversal_cost=p["traversal_cost"])
        wide = collapse_wide(bvh, p["width"]) if p["width"] > 2 else None
        pack = pack_vertices if p["robust"] else pack_triangles
        m = scene.n_triangles
        self._ltri = (np.ascontiguousarray(pack(scene.vertices, scene.faces)[bvh.tri_index]) if m
                      else np.zeros((1, 9), np.float32))
        self._lprim = bvh.tri_index
        self._bvh = bvh
        self._wide = wide
        self._n_triangles = m
        build_s = time.perf_counter() - t_start
        accel = wide.nbytes + bvh.tri_index.nbytes if wide is not None else bvh.nbytes
        return BuildInfo(
            build_s=build_s, accel_bytes=accel,
            nodes=wide.n_nodes if wide is not None else bvh.n_nodes, leaves=bvh.n_leaves,
            empty_leaves=0, max_depth=wide.max_depth if wide is not None else bvh.max_depth,
            mean_leaf_tris=bvh.mean_leaf_tris, tri_refs=len(bvh.tri_index),
            extra={
                "width": p["width"],
                "sah_cost": bvh.sah_cost,
                "robust": p["robust"],
                "bins": p["bins"],
                "bvh2_nodes": bvh.n_nodes,
                "bvh2_max_depth": bvh.max_depth,
                "leaf_tri_bytes": int(self._ltri.nbytes),
                "bytes_per_triangle": accel / m if m else 0.0,
            },
        )

    def _need(self) -> FlatBvh:
        if self._bvh is None:
            raise RuntimeError("bvh-cpu: build(scene) must be called before intersect/occluded")
        return self._bvh

    def _args(self):
        bvh = self._need()
        if self._wide is not None:
            w = self._wide
            return (w.boxes.reshape(-1), w.child.reshape(-1), w.count.reshape(-1), self._ltri,
                    self._lprim, stack_size(w.max_depth, w.width))
        return (bvh.nodes, bvh.nodes_u32, self._ltri, self._lprim, bvh.max_depth + 2)

    def intersect(self, rays: RayBatch, counters: bool = False) -> Hits:
        n = len(rays)
        t, prim, u, v, cn, ct = hit_outputs(n, counters)
        if n:
            ray_args = rays.kernel_arrays()
            robust = self.params["robust"]
            if self._wide is not None:
                run_workers(_WIDE[self._wide.width, robust][0], *ray_args, *self._args(), t, prim, u, v, cn, ct)
            elif robust:
                run_workers(_intersect2_wt, *ray_args, *self._args(), t, prim, u, v, cn, ct)
            else:
                # Packets for camera rays only (``RayBatch.width`` set): the consecutive rays
                # of other batches (ray sets, bounces) need not be coherent, and on incoherent
                # sets 16-ray packets ran slower than single rays.
                packets = (self.params["packets"] and not counters and rays.width > 0
                           and self._n_triangles < MAX_PACKET_PRIMS)
                run_workers(_intersect2, *ray_args, *self._args(), t, prim, u, v, cn, ct, packets,
                            int(rays.width))
        boxes = box_tests(cn, self.params["width"]) if counters else None
        return Hits(t, prim, u, v, cn, ct, boxes)

    def occluded(self, rays: RayBatch) -> np.ndarray:
        n = len(rays)
        out = worker_output(n, np.bool_)
        if n:
            ray_args = rays.kernel_arrays()
            robust = self.params["robust"]
            if self._wide is not None:
                run_workers(_WIDE[self._wide.width, robust][1], *ray_args, *self._args(), out)
            elif robust:
                run_workers(_occluded2_wt, *ray_args, *self._args(), out)
            else:
                run_workers(_occluded2, *ray_args, *self._args(), out, self.params["packets"])
        return out
