"""Software prefetch of the rays a packet kernel will load next (kd-cpu, bvh-cpu).

A 4×4 tile of camera rays reads four rows of the image, each a short run of the batch's
origin, direction, tmin and tmax arrays one image row (a few kB) apart from the next. Tiles
go left to right, so each of those arrays is read as four interleaved streams, and on the
machines measured the hardware prefetchers did not keep up: with the scene's nodes and
triangles already in cache, a packet's ray loads cost several times what they cost on rays in
cache. The tile a worker will trace a few packets later is known exactly, so its rows are
asked for ahead with ``llvm.prefetch``, which never faults and changes no result.

``prefetch(a, i)``: a read prefetch of element ``i`` (an int, or a tuple for a 2-d array) of
``a``, through the array's strides. numba has no prefetch of its own; this is an
``numba.extending.intrinsic`` emitting the LLVM intrinsic. Tried and not kept: prefetching
for write the hit outputs of the same rows (no gain beyond noise), and prefetching the far
child's node or a leaf's triangles at each traversal step (no gain: those are mostly in cache
and the prefetch comes too late).
"""
from __future__ import annotations

import numba as nb
from llvmlite import ir
from numba.core import cgutils
from numba.extending import intrinsic

# how many packets ahead of the one being traced its successor's rays are asked for: one
# packet is too close to hide a miss; beyond a few, more distance gained nothing
AHEAD = 4
_TILE = 4


@intrinsic
def prefetch(typingctx, arr, idx):
    """Read prefetch (high temporal locality, data cache) of ``arr[idx]``; no bounds check and
    no effect on any value: an address outside the array is harmless to a prefetch, but the
    callers keep to valid indices anyway."""
    sig = nb.types.void(arr, idx)

    def codegen(context, builder, signature, args):
        aty, ity = signature.args
        a, i = args
        ary = context.make_array(aty)(context, builder, a)
        if isinstance(ity, nb.types.BaseTuple):
            inds = cgutils.unpack_tuple(builder, i, count=len(ity))
            inds = [context.cast(builder, x, t, nb.types.intp) for x, t in zip(inds, ity)]
        else:
            inds = [context.cast(builder, i, ity, nb.types.intp)]
        ptr = cgutils.get_item_pointer(context, builder, aty, ary, inds, wraparound=False)
        i8p = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        # declare_intrinsic mangles the name for the pointer type (llvm.prefetch.p0i8)
        fn = builder.module.declare_intrinsic(
            "llvm.prefetch", [i8p], ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]))
        builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return sig, codegen


@nb.njit(inline="always", cache=True)
def tile_row(q, row, n, width, tiles_x):
    """Index of the first ray of row ``row`` of TILE×TILE tile ``q`` (row-major tiles of an image
    ``width`` wide, ``tiles_x`` per row), or -1 where that row is not a whole run of TILE rays
    inside the batch (a partial tile at the right edge, rows past the last one)."""
    col0 = (q % tiles_x) * _TILE
    r = ((q // tiles_x) * _TILE + row) * width + col0
    return r if (col0 + _TILE <= width and r + _TILE <= n) else -1


@nb.njit(inline="always", cache=True)
def prefetch_tile(q, n, width, tiles_x, o, d, tmin, tmax):
    """Prefetch the rays of tile ``q`` (see ``tile_row``): each row's first and last origin and
    direction component, and its tmin and tmax runs."""
    for row in range(_TILE):
        r = tile_row(q, row, n, width, tiles_x)
        if r >= 0:
            prefetch(o, (r, 0))
            prefetch(o, (r + _TILE - 1, 2))
            prefetch(d, (r, 0))
            prefetch(d, (r + _TILE - 1, 2))
            prefetch(tmin, r)
            prefetch(tmax, r)
