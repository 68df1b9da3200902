"""bvh-cpu's wide nodes: one ray through a BVH of 4 or 8 children per node (``renderers._bvh``'s
``WideBvh``: child boxes structure-of-arrays), and the kernels made per width and mode.

The reasons are in ``renderers.bvh_cpu`` ("Wide traversal"): one branch-free loop over the
``W`` slots tests every child box and gathers a hit mask without stores; the hit children are
pushed sorted by entry distance, far to near, so the nearest is visited next; entries that
start beyond the closest hit so far are skipped when popped. The kernels are handed to
``renderers._sched.run_workers`` by ``bvh_cpu``, whose module holds their native launchers.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from renderers._lanes import F0, NINF, PINF, store_hit, take_chunk, widen
from renderers._numba_tri import leaf_hits, ray_start
from renderers._sched import chunking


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
    near = max(max(max(NINF, t0x), t0y), t0z)
    far = min(min(min(PINF, t1x), t1y), t1z)
    near, far = widen(near, far, robust)
    return max(near, tmin), min(far, best_t)


@nb.njit(inline="always", error_model="numpy", cache=True)
def wide_trace(ox, oy, oz, dx, dy, dz, tmin, tmax, boxes, child, cnt, ltri, lprim, st_node,
                st_cnt, st_t, any_hit, count, robust, W):
    """One ray through the wide BVH; ``boxes`` raveled (K · 6 · W,), ``child`` / ``cnt``
    raveled (K · W,); ``W`` slots per node (a constant where it is inlined). Returns
    (prim, t, u, v, nodes_visited, tris_tested)."""
    row = W  # boxes rows, raveled: node base + row * W + slot
    node_words = 6 * W
    n_nodes = 0
    n_tris = 0
    ok, kx, ky, kz, sx, sy, sz, ix, iy, iz = ray_start(dx, dy, dz, robust)
    if not ok:  # zero direction: the watertight test hits nothing
        return -1, PINF, F0, F0, n_nodes, n_tris
    # offsets of the near / far plane rows per axis (rows: lo x, y, z, hi x, y, z); unsigned
    # so that numba adds no negative-index wraparound to the slot loop
    onx = np.uint64(3 * row if ix < F0 else 0)
    ofx = np.uint64(0 if ix < F0 else 3 * row)
    ony = np.uint64(4 * row if iy < F0 else row)
    ofy = np.uint64(row if iy < F0 else 4 * row)
    onz = np.uint64(5 * row if iz < F0 else 2 * row)
    ofz = np.uint64(2 * row if iz < F0 else 5 * row)
    best_t = tmax
    best_p = -1
    best_u = F0
    best_v = F0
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
            best_t, best_p, best_u, best_v, done = leaf_hits(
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
        return -1, PINF, F0, F0, n_nodes, n_tris
    return best_p, best_t, best_u, best_v, n_nodes, n_tris


def wide_kernel(W, robust, any_hit):
    """The kernel for wide nodes of ``W`` slots in one mode and hit kind. Made per width so that
    ``W`` is a compile-time constant: ``wide_trace`` is inlined into it, so its slot loops have a
    known trip count (LLVM unrolls them fully; numba's pipeline does not vectorise them either
    way, see the module docstring). Made per mode so that each kernel inlines ``wide_trace``
    once: numba re-runs and deep-copies an inline callee at every call site, and a runtime
    ``robust`` branch with both modes inlined took twice the compile time of the mode a run
    uses. Made per hit kind as renderers/bvh_cpu.py's BVH2 kernels are: one source, the other
    kind's branch dropped before typing, its outputs None. The closures capture ``W``,
    ``robust`` and ``any_hit`` alone, an int and two bools, so numba's disk cache finds them
    again in a new process (a captured dispatcher pickles with a per-process id and made every
    process compile them afresh)."""

    @nb.njit(nogil=True, error_model="numpy", cache=True)
    def trace(o, d, tmin, tmax, boxes, child, cnt, ltri, lprim, ssize, out_t, out_prim, out_u, out_v,
              out_nodes, out_tris, out_occluded, next_chunk):
        """Single rays through the wide BVH. Closest hit: to ``out_t`` .. ``out_tris`` (counters
        where arrays). Any hit: ``out_occluded[r]`` (the closest-hit outputs are None)."""
        n = o.shape[0]
        size, n_chunks = chunking(next_chunk, n, 1)
        st_node = np.empty(ssize, np.int32)
        st_cnt = np.empty(ssize, np.int32)
        st_t = np.empty(ssize, np.float32)
        while True:
            first, end = take_chunk(next_chunk, size, n_chunks, n)
            if first >= end:
                break
            for r in range(first, end):
                res = wide_trace(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r],
                                  tmax[r], boxes, child, cnt, ltri, lprim, st_node, st_cnt, st_t,
                                  any_hit, out_nodes is not None, robust, W)
                if any_hit:
                    out_occluded[r] = res[0] >= 0
                else:
                    store_hit(r, res, out_t, out_prim, out_u, out_v, out_nodes, out_tris)

    return trace
