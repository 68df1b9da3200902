"""What the numba traversal kernels of kd-cpu and bvh-cpu share: float32 constants and pbrt's
γ₃ widening, the packets' lane layout, lane selection, a lane's triangle test, chunk taking
and hit storing.

Float32 constants. Every constant of a kernel is an ``np.float32`` (a Python float would
promote the arithmetic to float64). ``GAMMA3`` is pbrt's γ₃ = 3u / (1 − 3u), u = 2⁻²⁴: a slab
or split distance ``(p − o) · (1/d)`` is three float32 roundings away from the exact one, so
within a relative γ₃ of it. ``widen`` moves such a distance outward by 2γ₃ (``WUP`` / ``WDN``),
and multiplying keeps ±inf (from d = 0) infinite, which an additive |t|·ε would turn into NaN.
``renderers/opencl.cl`` holds the same constant for the OpenCL kernels.

Packets: ``PACKET`` rays traced together, camera rays as ``TILE``×``TILE`` pixel tiles (a square
tile spreads over fewer nodes than 16×1, 2×8 or 8×2 tiles, which were slower), other batches as
consecutive rays. A packet's lane state is one flat float32 array ``L``, row ``r`` of lane ``k``
at ``r * PACKET + k``, with the compile-time row offsets below: one array lets LLVM prove that a
lane loop's loads and stores do not overlap, so it vectorises the loops without runtime alias
checks (with one array per quantity, or a 2-D array, it needs such checks and then judges an
8-iteration loop not worth it). The best prim id is kept there as a float32 for the same
reason, exact below ``MAX_PACKET_PRIMS`` (2²⁴) triangles; larger scenes run single rays. 16
lanes, because LLVM unrolls 8-lane loops into scalar code and 32 lanes lose coherence; both were
slower. One layout serves both renderers: kd-cpu's lanes carry an interval per node (``T0``,
``T1``) and the packed leaf slots, bvh-cpu's a box-test flag (``ACT``); rows one of them does not
use cost it nothing but space.

``unmasked(x)``: ``x`` bit for bit, written so that a lane update ``a[i] = unmasked(y if c else
a[i])`` compiles to a plain vector store. Without it LLVM sees a select between a new value and
the value already at that address, keeps only the "changed" half as a conditional store, and
vectorises that into a masked store (``vmaskmovps``). On Intel cores such a store is cheap; on
AMD Zen it is microcoded and far slower than a blend and a store, and the packet loops hold one
per updated row, so the same source ran markedly slower on Zen than on Intel. ``x + 0`` would
also hide the select but turns -0 into +0 (a changed bit in a hit's t or u); ``x + copysign(0,
x)`` is x exactly (-0 + -0 = -0, NaN stays NaN), and LLVM does not fold it away.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from renderers._numba_tri import mt_candidate
from renderers._sched import fetch_add

F0 = np.float32(0.0)
F1 = np.float32(1.0)
PINF = np.float32(np.inf)
NINF = np.float32(-np.inf)
GAMMA3 = 3 * 2.0**-24 / (1 - 3 * 2.0**-24)  # pbrt's gamma(3), float64
WUP = np.float32(1.0 + 2.0 * GAMMA3)  # pbrt's far-end factor 1 + 2 gamma(3)
WDN = np.float32(1.0 - 2.0 * GAMMA3)

PACKET = 16
TILE = 4  # image packets are TILE x TILE pixel tiles (TILE * TILE == PACKET)
HALF = PACKET // 2
MAX_PACKET_PRIMS = 1 << 24  # prim ids are exact float32 below this

# Rows of ``L``. The ray and 1/d, tmin; the best hit (t, u, v, prim; any hit: BT holds tmax).
OX, OY, OZ, DX, DY, DZ, IX, IY, IZ = range(9)
TMIN = 9
BT, BU, BV, BP = 10, 11, 12, 13
T0, T1 = 14, 15  # kd-cpu: the lane's interval at this node (empty: inactive here)
ACT = 16  # bvh-cpu: 1 where the lane's box test passed at this node, else 0
HIT = 17  # any hit: -1 no ray (or missed the root box), 0 searching, 1 occluded
# kd-cpu's leaves: the active lanes' rays packed into slots, one row each for the origin and
# direction (SO .. SO + 5), tmin, tmax, the slot's hit flag and its lane; closest hits also
# carry each slot's best u, v and prim (its best t is STMAX)
SO, STMIN, STMAX, SHIT, SLANE, SBU, SBV, SBP = 18, 24, 25, 26, 27, 28, 29, 30
LANE_ROWS = 31


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def unmasked(x):
    """``x``, bit for bit, as a value LLVM does not turn into a masked store (module docstring)."""
    return x + np.copysign(F0, x)


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def lane_candidate(L, row, k, tri):
    """``renderers._numba_tri.mt_candidate`` of lane ``k``'s ray, its origin and direction in
    rows ``row`` .. ``row + 5`` of ``L`` (``OX``: the packet's lanes; ``SO``: kd-cpu's packed
    slots), against a triangle's nine values ``tri`` (``load_triangle``, loaded once for all
    lanes): (inside, t, u, v), the caller adding its t window."""
    p0x, p0y, p0z, e1x, e1y, e1z, e2x, e2y, e2z = tri
    return mt_candidate(L[row * PACKET + k], L[(row + 1) * PACKET + k], L[(row + 2) * PACKET + k],
                        L[(row + 3) * PACKET + k], L[(row + 4) * PACKET + k], L[(row + 5) * PACKET + k],
                        p0x, p0y, p0z, e1x, e1y, e1z, e2x, e2y, e2z)


@nb.njit(inline="always", cache=True)
def widen(near, far, robust):
    """A slab interval made conservative. Fast: far · (1 + 2γ₃), pbrt's widening. Robust: both
    ends outward by 2γ₃ whatever their sign (``robust`` is a compile-time constant)."""
    if robust:
        near = near * (WDN if near >= F0 else WUP)
        far = far * (WUP if far >= F0 else WDN)
    else:
        far = far * WUP
    return near, far


@nb.njit(inline="always", error_model="numpy", cache=True)
def packet_items(n, width, packets):
    """(height, tiles_x, items) for ``n`` rays: ``items`` work items, each a packet (a
    TILE×TILE tile of an image ``width`` wide, or PACKET consecutive rays when ``width`` is 0)
    or, without ``packets``, one ray."""
    height = n // width if width else 0
    tiles_x = (width + TILE - 1) // TILE
    if not packets:
        return height, tiles_x, n
    if width:
        return height, tiles_x, tiles_x * ((height + TILE - 1) // TILE)
    return height, tiles_x, (n + PACKET - 1) // PACKET


@nb.njit(inline="always", error_model="numpy", cache=True)
def take_chunk(counter, size, n_chunks, n_items):
    """Items [first, end) of the next chunk of ``size`` from the shared ``counter``
    (``renderers._sched``); first >= end once all ``n_chunks`` are taken."""
    c = fetch_add(counter, 0, np.int64(1))
    if c >= n_chunks:
        return n_items, n_items
    return c * size, min(n_items, (c + 1) * size)


@nb.njit(inline="always", error_model="numpy", cache=True)
def packet_lanes(q, n, width, tiles_x, height, lane):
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
def lane_scratch(packets):
    """A worker's lane rows ``L`` (empty without ``packets``) and its packet's ray ids."""
    return np.empty(LANE_ROWS * PACKET if packets else 0, np.float32), np.empty(PACKET, np.int64)


@nb.njit(inline="always", error_model="numpy", cache=True)
def store_hit(r, res, out_t, out_prim, out_u, out_v, out_nodes, out_tris):
    """Write one ray's (prim, t, u, v, nodes, tris) to the outputs (counters where they are
    arrays, not None)."""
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
def store_hits(lane, L, out_t, out_prim, out_u, out_v):
    """Write the closest hits a packet left in ``L`` (rows BT, BU, BV, BP) to the outputs."""
    for k in range(PACKET):
        r = lane[k]
        if r < 0:
            continue
        bp = L[BP * PACKET + k]
        if bp < F0:
            out_prim[r] = -1
            out_t[r] = PINF
            out_u[r] = F0
            out_v[r] = F0
        else:
            out_prim[r] = np.int32(bp)
            out_t[r] = L[BT * PACKET + k]
            out_u[r] = L[BU * PACKET + k]
            out_v[r] = L[BV * PACKET + k]


@nb.njit(inline="always", error_model="numpy", cache=True)
def store_occluded(lane, L, out):
    """Write the any-hit answers a packet left in ``L`` (row HIT) to ``out``."""
    for k in range(PACKET):
        r = lane[k]
        if r >= 0:
            out[r] = L[HIT * PACKET + k] > F0
