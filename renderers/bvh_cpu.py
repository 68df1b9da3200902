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
  split axis) is visited first and the other pushed. **Wide traversal**: one loop over the
  ``width`` slots tests every child box (vectorised), the hit children are sorted by entry
  distance and pushed far-to-near, so the nearest is visited next (Embree's order; a
  direction-sign order per slot pair is not defined for 4 or 8 children). Entries whose entry
  distance exceeds the closest hit so far are skipped when popped.
- **Closest hit, ties**: a node is pruned only when it starts strictly beyond the closest hit,
  and a hit at the same ``t`` replaces the current one only with a lower triangle id, so the
  answer is the lowest (t, prim) over all hit triangles whatever order the nodes are visited
  in: widths 2, 4, 8 give the same hits (tests/renderers/test_bvh_cpu.py). ``occluded`` returns
  at the first hit (pbrt-v4 ``IntersectP``).
- **Intersection**: float32 Möller–Trumbore (``renderers._numba_tri``, one-branch form) in fast
  mode; robust mode: the watertight test (``renderers._watertight``, ray shear set up once per
  ray) on raw vertices.
- **Packets** (``packets=True``, width 2, ``intersect`` without counters, fast mode): 16 rays
  walk the BVH2 together, a 4×4 pixel tile when the batch says it is an image
  (``RayBatch.width``), else 16 consecutive rays. A node is tested against all lanes in one
  branch-free lane loop, visited if any lane hits it, and its children are ordered by the
  packet's majority direction sign; leaf triangles are tested against the lanes whose own box
  test passed. Each lane prunes and updates exactly as one ray does, so the answers are those of
  the single-ray path (the same lowest (t, prim)). Lane state lives in one flat float32 array
  with compile-time row offsets so LLVM proves the lane loops alias-free (kd-cpu's layout); the
  prim id is kept there as float32, exact below 2²⁴ triangles, above which single rays run.
- **Counters** (``intersect(rays, counters=True)``): nodes visited (BVH2 nodes, or wide nodes,
  whose visit tests ``width`` boxes) and triangles tested per ray; compiled in only when
  requested (the counter arrays are None otherwise and numba prunes the code). Counting runs the
  single-ray path, like kd-cpu.
- **Float32, no fastmath**, every constant ``np.float32``; rays in chunks of 64 dealt to threads
  round-robin (image rows differ widely in cost; prange would give each thread one block).

Parameters
----------
width : int, default 2
    Children per node: 2 (the BVH2 as flattened, pbrt-v4 layout), 4 or 8 (collapsed wide nodes).
bins : int, default 16
    SAH bins per node (12..32; pbrt-v4 uses 12).
max_leaf : int, default 8
    Largest leaf the SAH may choose (nodes with more triangles are always split).
traversal_cost : float, default 0.5
    SAH cost of a node step relative to one triangle test (pbrt-v4: 1/2).
robust : bool, default False
    False: Möller–Trumbore and pbrt's far-end slab widening (fast; can leak through shared edges).
    True: watertight triangle test and a conservative slab test widened at both ends.
packets : bool, default True
    ``intersect`` traces 16-ray packets (4×4 pixel tiles of camera rays) through the BVH2 (width
    2 only; same hits). Ignored with ``robust``, counters, width 4/8 and scenes of 2^24 triangles
    or more.
"""
from __future__ import annotations

import time

import numba as nb
import numpy as np

from harness.contract import BuildInfo, Capabilities, Hits, Param, RayBatch, Renderer
from renderers._bvh import LEAF_AXIS, FlatBvh, WideBvh, build_bvh, collapse_wide, stack_size
from renderers._numba_tri import moller_trumbore_select, mt_candidate, pack_triangles
from renderers._robust import RobustMode
from renderers._watertight import pack_vertices, ray_setup, watertight_pre
from scenes.model import Scene

CHUNK = 64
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
    its axis unconstrained: every comparison below is False for it."""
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
    near = _NINF
    far = _PINF
    near = t0x if t0x > near else near
    near = t0y if t0y > near else near
    near = t0z if t0z > near else near
    far = t1x if t1x < far else far
    far = t1y if t1y < far else far
    far = t1z if t1z < far else far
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


@nb.njit(inline="always", error_model="numpy", cache=True)
def _tracew(ox, oy, oz, dx, dy, dz, tmin, tmax, boxes, child, cnt, ltri, lprim, st_node, st_cnt,
            st_t, s_near, s_hit, s_ord, any_hit, count, robust):
    """One ray through the wide BVH. ``s_near`` (W,) float32, ``s_hit`` (W,) bool, ``s_ord`` (W,)
    int64 are per-thread scratch. Returns (prim, t, u, v, nodes_visited, tris_tested)."""
    W = boxes.shape[2]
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
    nx = ix < _F0  # d = -0 gives 1/d = -inf: negative, as it must be
    ny = iy < _F0
    nz = iz < _F0
    # rows of the near / far planes per axis (boxes rows: lo x, y, z, hi x, y, z)
    rnx = 3 if nx else 0
    rny = 4 if ny else 1
    rnz = 5 if nz else 2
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
        # every slot in one branch-free loop (LLVM vectorises it)
        for k in range(W):
            t0x = (boxes[node, rnx, k] - ox) * ix
            t1x = (boxes[node, 3 - rnx, k] - ox) * ix
            t0y = (boxes[node, rny, k] - oy) * iy
            t1y = (boxes[node, 5 - rny, k] - oy) * iy
            t0z = (boxes[node, rnz, k] - oz) * iz
            t1z = (boxes[node, 7 - rnz, k] - oz) * iz
            near = _NINF
            far = _PINF
            near = t0x if t0x > near else near
            near = t0y if t0y > near else near
            near = t0z if t0z > near else near
            far = t1x if t1x < far else far
            far = t1y if t1y < far else far
            far = t1z if t1z < far else far
            near, far = _widen(near, far, robust)
            near = near if near > tmin else tmin
            far = far if far < best_t else best_t
            s_near[k] = near
            s_hit[k] = near <= far
        # hit slots sorted by entry distance, pushed far to near so the nearest is popped next
        nh = 0
        for k in range(W):
            if s_hit[k]:
                j = nh
                while j > 0 and s_near[s_ord[j - 1]] < s_near[k]:
                    s_ord[j] = s_ord[j - 1]
                    j -= 1
                s_ord[j] = k
                nh += 1
        for j in range(nh):
            k = s_ord[j]
            st_node[sp] = child[node, k]
            st_cnt[sp] = cnt[node, k]
            st_t[sp] = s_near[k]
            sp += 1
    if best_p < 0:
        return -1, _PINF, _F0, _F0, n_nodes, n_tris
    return best_p, best_t, best_u, best_v, n_nodes, n_tris


# --------------------------------------------------------------------------- packets (BVH2)

# rows of the packet's lane state L (flat float32, row r of lane k at r * PACKET + k)
_OX, _OY, _OZ, _DX, _DY, _DZ, _IX, _IY, _IZ, _TMIN, _BT, _BU, _BV, _BP, _ACT = range(15)
_LANE_ROWS = 15


@nb.njit(inline="always", error_model="numpy", cache=True)
def _trace_packet(lane, o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, L, stack,
                  out_t, out_prim, out_u, out_v):
    """Closest hits of the PACKET rays ``lane`` (-1: no ray) through the BVH2, written to the
    outputs. Each lane prunes and updates as ``_trace2`` does (see the module docstring)."""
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
            ix = _F1 / d[r, 0]
            iy = _F1 / d[r, 1]
            iz = _F1 / d[r, 2]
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
    mneg_x = neg_x > half
    mneg_y = neg_y > half
    mneg_z = neg_z > half
    cur = 0
    sp = 0
    while True:
        b0 = nodes[cur, 0]
        b1 = nodes[cur, 1]
        b2 = nodes[cur, 2]
        b3 = nodes[cur, 3]
        b4 = nodes[cur, 4]
        b5 = nodes[cur, 5]
        any_act = False
        for k in range(PACKET):
            ix = L[_IX * PACKET + k]
            iy = L[_IY * PACKET + k]
            iz = L[_IZ * PACKET + k]
            near, far = _span(b0, b1, b2, b3, b4, b5, L[_OX * PACKET + k], L[_OY * PACKET + k],
                              L[_OZ * PACKET + k], ix, iy, iz, ix < _F0, iy < _F0, iz < _F0)
            far = far * _WUP
            tlo = L[_TMIN * PACKET + k]
            thi = L[_BT * PACKET + k]
            near = near if near > tlo else tlo
            far = far if far < thi else thi
            act = near <= far
            L[_ACT * PACKET + k] = _F1 if act else _F0
            any_act |= act
        if any_act:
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
                        bp = L[_BP * PACKET + k]
                        upd = ((L[_ACT * PACKET + k] > _F0) & inside & (t >= L[_TMIN * PACKET + k])
                               & (t <= bt) & ((bp < _F0) | (t < bt) | (p < bp)))
                        L[_BT * PACKET + k] = t if upd else bt
                        L[_BU * PACKET + k] = u if upd else L[_BU * PACKET + k]
                        L[_BV * PACKET + k] = v if upd else L[_BV * PACKET + k]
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


@nb.njit(inline="always", error_model="numpy", cache=True)
def _deal(i, per, nt):
    """Chunk of prange iteration i when chunks are dealt round-robin (thread k: k, k+nt, ...)."""
    return (i % per) * nt + i // per


@nb.njit(parallel=True, error_model="numpy", cache=True)
def _intersect2(o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, ssize, nt,
                out_t, out_prim, out_u, out_v, out_nodes, out_tris, packets, width):
    """Closest hits through the BVH2, fast mode; ``packets``: PACKET-ray packets (tiles of an
    image ``width`` wide when width > 0)."""
    n = o.shape[0]
    if packets:
        height = n // width if width else 0
        tiles_x = (width + TILE - 1) // TILE
        n_units = tiles_x * ((height + TILE - 1) // TILE) if width else (n + PACKET - 1) // PACKET
        per_chunk = CHUNK // PACKET
    else:
        height = 0
        tiles_x = 0
        n_units = n
        per_chunk = CHUNK
    n_chunks = (n_units + per_chunk - 1) // per_chunk
    per = (n_chunks + nt - 1) // nt
    for i in nb.prange(per * nt):
        c = _deal(i, per, nt)
        if c >= n_chunks:
            continue
        stack = np.empty(ssize, np.int32)
        if packets:
            L = np.empty(_LANE_ROWS * PACKET, np.float32)
            lane = np.empty(PACKET, np.int64)
            for q in range(c * per_chunk, min(n_units, (c + 1) * per_chunk)):
                _packet_lanes(q, n, width, tiles_x, height, lane)
                _trace_packet(lane, o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, L, stack,
                              out_t, out_prim, out_u, out_v)
            continue
        for r in range(c * CHUNK, min(n, (c + 1) * CHUNK)):
            res = _trace2(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r],
                          nodes, nodes_u, ltri, lprim, stack, False, out_nodes is not None, False)
            _store(r, res, out_t, out_prim, out_u, out_v, out_nodes, out_tris)


@nb.njit(parallel=True, error_model="numpy", cache=True)
def _intersect2_wt(o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, ssize, nt,
                   out_t, out_prim, out_u, out_v, out_nodes, out_tris):
    """``_intersect2`` in robust mode (watertight test, conservative slabs), single rays."""
    n = o.shape[0]
    n_chunks = (n + CHUNK - 1) // CHUNK
    per = (n_chunks + nt - 1) // nt
    for i in nb.prange(per * nt):
        c = _deal(i, per, nt)
        if c >= n_chunks:
            continue
        stack = np.empty(ssize, np.int32)
        for r in range(c * CHUNK, min(n, (c + 1) * CHUNK)):
            res = _trace2(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r],
                          nodes, nodes_u, ltri, lprim, stack, False, out_nodes is not None, True)
            _store(r, res, out_t, out_prim, out_u, out_v, out_nodes, out_tris)


@nb.njit(parallel=True, error_model="numpy", cache=True)
def _occluded2(o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, ssize, nt, out, robust):
    """Any hit through the BVH2; ``robust`` picks the kernel's mode (both compiled, one branch
    per ray: occlusion ends at its first hit, so the mode test is not in a hot loop)."""
    n = o.shape[0]
    n_chunks = (n + CHUNK - 1) // CHUNK
    per = (n_chunks + nt - 1) // nt
    for i in nb.prange(per * nt):
        c = _deal(i, per, nt)
        if c >= n_chunks:
            continue
        stack = np.empty(ssize, np.int32)
        for r in range(c * CHUNK, min(n, (c + 1) * CHUNK)):
            if robust:
                res = _trace2(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r],
                              nodes, nodes_u, ltri, lprim, stack, True, False, True)
            else:
                res = _trace2(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r],
                              nodes, nodes_u, ltri, lprim, stack, True, False, False)
            out[r] = res[0] >= 0


@nb.njit(parallel=True, error_model="numpy", cache=True)
def _intersectw(o, d, tmin, tmax, boxes, child, cnt, ltri, lprim, ssize, nt,
                out_t, out_prim, out_u, out_v, out_nodes, out_tris, robust):
    """Closest hits through the wide BVH (fast or robust mode, single rays)."""
    n = o.shape[0]
    W = boxes.shape[2]
    n_chunks = (n + CHUNK - 1) // CHUNK
    per = (n_chunks + nt - 1) // nt
    for i in nb.prange(per * nt):
        c = _deal(i, per, nt)
        if c >= n_chunks:
            continue
        st_node = np.empty(ssize, np.int32)
        st_cnt = np.empty(ssize, np.int32)
        st_t = np.empty(ssize, np.float32)
        s_near = np.empty(W, np.float32)
        s_hit = np.empty(W, np.bool_)
        s_ord = np.empty(W, np.int64)
        for r in range(c * CHUNK, min(n, (c + 1) * CHUNK)):
            if robust:
                res = _tracew(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r],
                              boxes, child, cnt, ltri, lprim, st_node, st_cnt, st_t, s_near, s_hit,
                              s_ord, False, out_nodes is not None, True)
            else:
                res = _tracew(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r],
                              boxes, child, cnt, ltri, lprim, st_node, st_cnt, st_t, s_near, s_hit,
                              s_ord, False, out_nodes is not None, False)
            _store(r, res, out_t, out_prim, out_u, out_v, out_nodes, out_tris)


@nb.njit(parallel=True, error_model="numpy", cache=True)
def _occludedw(o, d, tmin, tmax, boxes, child, cnt, ltri, lprim, ssize, nt, out, robust):
    """Any hit through the wide BVH."""
    n = o.shape[0]
    W = boxes.shape[2]
    n_chunks = (n + CHUNK - 1) // CHUNK
    per = (n_chunks + nt - 1) // nt
    for i in nb.prange(per * nt):
        c = _deal(i, per, nt)
        if c >= n_chunks:
            continue
        st_node = np.empty(ssize, np.int32)
        st_cnt = np.empty(ssize, np.int32)
        st_t = np.empty(ssize, np.float32)
        s_near = np.empty(W, np.float32)
        s_hit = np.empty(W, np.bool_)
        s_ord = np.empty(W, np.int64)
        for r in range(c * CHUNK, min(n, (c + 1) * CHUNK)):
            if robust:
                res = _tracew(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r],
                              boxes, child, cnt, ltri, lprim, st_node, st_cnt, st_t, s_near, s_hit,
                              s_ord, True, False, True)
            else:
                res = _tracew(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r],
                              boxes, child, cnt, ltri, lprim, st_node, st_cnt, st_t, s_near, s_hit,
                              s_ord, True, False, False)
            out[r] = res[0] >= 0


# --------------------------------------------------------------------------- the renderer


class BvhCpu(RobustMode, Renderer):
    __doc__ = __doc__
    name = "bvh-cpu"
    capabilities = Capabilities(robust_watertight=False, counters=True, device="cpu")
    CONFORMANCE_VARIANTS = [{}, {"robust": True}, {"width": 4}, {"width": 8, "robust": True}]
    PARAMS = {
        "width": Param(int, 2, "children per node: 2 (BVH2), 4 or 8 (wide nodes)", choices=(2, 4, 8)),
        "bins": Param(int, 16, "SAH bins per node", minimum=12, maximum=32),
        "max_leaf": Param(int, 8, "largest leaf the SAH may choose", minimum=1, maximum=255),
        "traversal_cost": Param(float, 0.5, "SAH cost of a node step relative to a triangle test",
                                minimum=0.0),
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
        nt = nb.get_num_threads()
        if self._wide is not None:
            w = self._wide
            return (w.boxes, w.child, w.count, self._ltri, self._lprim,
                    stack_size(w.max_depth, w.width), nt)
        return (bvh.nodes, bvh.nodes_u32, self._ltri, self._lprim, bvh.max_depth + 2, nt)

    def intersect(self, rays: RayBatch, counters: bool = False) -> Hits:
        n = len(rays)
        t = np.empty(n, np.float32)
        prim = np.empty(n, np.int32)
        u = np.empty(n, np.float32)
        v = np.empty(n, np.float32)
        cn = np.empty(n, np.int32) if counters else None
        ct = np.empty(n, np.int32) if counters else None
        if n:
            ray_args = (rays.origins, rays.directions, rays.tmin, rays.tmax)
            robust = self.params["robust"]
            if self._wide is not None:
                _intersectw(*ray_args, *self._args(), t, prim, u, v, cn, ct, robust)
            elif robust:
                _intersect2_wt(*ray_args, *self._args(), t, prim, u, v, cn, ct)
            else:
                packets = (self.params["packets"] and not counters
                           and self._n_triangles < MAX_PACKET_PRIMS)
                _intersect2(*ray_args, *self._args(), t, prim, u, v, cn, ct, packets, int(rays.width))
        return Hits(t, prim, u, v, cn, ct)

    def occluded(self, rays: RayBatch) -> np.ndarray:
        n = len(rays)
        out = np.empty(n, np.bool_)
        if n:
            kernel = _occludedw if self._wide is not None else _occluded2
            kernel(rays.origins, rays.directions, rays.tmin, rays.tmax, *self._args(), out,
                   self.params["robust"])
        return out
