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
- **One kernel source**: closest hit and any hit share one kernel source (the chunk loop, the
  packets and their one-ray fallback), built per mode and hit kind by a factory that makes
  ``robust`` and ``any_hit`` closure constants, so numba folds the other mode's and the other
  kind's branches away and caches all four on disk. ``numba.literally`` was rejected because it re-types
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
- **Packet lane state** (``renderers._lanes``, one layout shared with bvh-cpu; the packet path
  itself is ``renderers._kd_packets``) lives in one flat float32 array with compile-time row
  offsets, so LLVM proves the lane loops free of aliasing; one array per quantity, or a 2-D array,
  needed runtime alias checks that LLVM judged not worth it. The best prim id is kept there as a
  float32, exact below 2²⁴ triangles (larger scenes run single rays). 16 lanes, because LLVM
  unrolls 8-lane loops into scalar code and 32 lanes lose coherence; both were slower. The lane
  loops are branch-free (min / max rather than ternaries, which stayed branches) and the "any
  lane" flags are boolean reductions (integer counts halved the vector width). A row updated only
  in some lanes is stored through ``renderers._lanes.unmasked``: otherwise LLVM emits masked
  stores, which AMD Zen cores microcode (same values, plain stores).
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
from renderers._kd_packets import clip_slab, packet_scratch, trace_packet
from renderers._kdtree import FlatKdTree, build_kdtree, default_max_depth
from renderers._lanes import (F0, MAX_PACKET_PRIMS, PACKET, TILE, WDN, WUP, packet_items, packet_lanes,
                              store_hit, store_hits, store_occluded, take_chunk)
from renderers._numba_tri import leaf_hits, pack_triangles, ray_start
from renderers._prefetch import AHEAD, prefetch_tile
from renderers._robust import RobustMode
from renderers._sched import NO_HITS, chunking, hit_outputs, parallel_launchers, run_workers, worker_output
from renderers._watertight import pack_vertices
from scenes.model import Scene

__all__ = ["KdCpu", "MAX_PACKET_PRIMS", "PACKET", "TILE"]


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
    watertight test, and every slab / split distance is widened outward (see WUP)."""
    n_nodes = 0
    n_tris = 0
    miss_t = np.float32(np.inf)
    ok, kx, ky, kz, sx, sy, sz, ix, iy, iz = ray_start(dx, dy, dz, robust)
    if not ok:  # zero direction: the watertight test hits nothing
        return -1, miss_t, F0, F0, n_nodes, n_tris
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
        inside, t0, t1 = clip_slab(o, d, inv, lo[a], hi[a], t0, t1, robust)
        if not inside:
            return -1, miss_t, F0, F0, n_nodes, n_tris
    if not (t0 <= t1):
        return -1, miss_t, F0, F0, n_nodes, n_tris
    best_t = tmax
    best_p = -1
    best_u = F0
    best_v = F0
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
                if d == F0:
                    # ray lies in the plane: both sides, same interval
                    sp = _push(st_node, st_t0, st_t1, sp, above, t0, t1)
                    node = below
                    continue
                # origin on the plane: only the side the ray enters, except that a hit at
                # t = 0 on the other side still counts when the interval starts at 0
                if d < F0:
                    first = below
                    second = above
                else:
                    first = above
                    second = below
                if t0 <= F0:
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
                if tp >= F0:
                    tp_lo = tp * WDN
                    tp_hi = tp * WUP
                else:
                    tp_lo = tp * WUP
                    tp_hi = tp * WDN
                if tp_lo > t1 or tp < F0:
                    node = first
                elif tp_hi < t0:
                    node = second
                else:
                    sp = _push(st_node, st_t0, st_t1, sp, second, tp_lo if tp_lo > t0 else t0, t1)
                    node = first
                    if tp_hi < t1:
                        t1 = tp_hi
                continue
            if tp > t1 or tp <= F0:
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
        if count:  # counting runs closest hits only, so every triangle of the leaf is tested
            n_tris += n
        best_t, best_p, best_u, best_v, done = leaf_hits(
            ox, oy, oz, dx, dy, dz, kx, ky, kz, sx, sy, sz, tmin, start, n, ltri, lprim,
            best_t, best_p, best_u, best_v, any_hit, robust)
        if done:
            return best_p, best_t, best_u, best_v, n_nodes, n_tris
        # next pending node; skip those that start beyond the closest hit (strictly: equal t
        # may still meet a lower prim id). Skip, not stop: the in-plane and on-plane cases push
        # entries that start *before* entries pushed later, so the stack is not sorted by t0.
        while True:
            if sp == 0:
                if best_p < 0:
                    return -1, miss_t, F0, F0, n_nodes, n_tris
                return best_p, best_t, best_u, best_v, n_nodes, n_tris
            sp -= 1
            t0 = st_t0[sp]
            if best_p >= 0 and best_t < t0:
                continue
            node = st_node[sp]
            t1 = st_t1[sp]
            break


@nb.njit(inline="always", error_model="numpy", cache=True)
def _trace_into(r, o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi, st_node, st_t0, st_t1,
                out_t, out_prim, out_u, out_v, out_nodes, out_tris, robust):
    """Closest hit of ray ``r`` with ``_trace``, written to the outputs (counters where they are
    arrays, not None): the one-ray step of every intersect kernel."""
    store_hit(r, _trace(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r], nodes,
                        splits, ltri, lprim, lo, hi, st_node, st_t0, st_t1, False, out_nodes is not None,
                        robust),
              out_t, out_prim, out_u, out_v, out_nodes, out_tris)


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


# Each traversal is one kernel source, built by a factory per mode and hit kind with ``robust``
# and ``any_hit`` as closure constants (see renderers/naive.py for why not ``numba.literally`` or
# a function argument): numba drops an ``if any_hit:`` branch before typing, so each kernel holds
# only its own hit kind's code (the closest-hit kernel never types the any-hit output, which it
# receives as None, nor the reverse), the fast kernels no robust code, and all four stay in
# numba's on-disk cache.
#
# Compile time: numba inlines an ``inline="always"`` function by re-running its front end and
# deep-copying its IR at every call site, which costs more the bigger the callee, so each kernel
# calls the one-ray step (``_trace_into`` / ``_occluded_one``) at one site only, through the lane
# array in both the packet and the one-ray paths. A packet's fallback and the per-ray loop as
# two sites, with any-hit's chunk loop an inline function of its own, compiled much longer; the
# lane array's one extra load per ray does not show in the traversal times.
def _kernel(robust: bool, any_hit: bool):
    @nb.njit(nogil=True, error_model="numpy", cache=True)
    def trace(o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi, stack_size,
              out_t, out_prim, out_u, out_v, out_nodes, out_tris, out_occluded, packets, width, next_chunk):
        """One worker of ``renderers._sched.run_workers``. Closest hit: every ray's hit to
        ``out_t`` .. ``out_v`` (``out_nodes``/``out_tris``: (N,) int32 or None). Any hit:
        ``out_occluded[r]``, ray r hits something in [tmin, tmax] (the closest-hit outputs are
        None). ``packets`` (fast mode only): packets of PACKET rays traced with
        ``trace_packet`` first, and where a packet's lanes disagree (closest hit) or a lane's
        origin lies on a split plane, its rays one by one; ``width`` (closest hit): the rays'
        image width (``RayBatch.width``; 0 = unknown), packets are then TILE×TILE tiles; any-hit
        packets are consecutive rays (shadow rays of neighbouring pixels are neighbours)."""
        if any_hit:
            width = 0
        n = o.shape[0]
        packets = packets and not robust
        height, tiles_x, n_items = packet_items(n, width, packets)
        size, n_chunks = chunking(next_chunk, n_items, PACKET if packets else 1)
        st_node, st_t0, st_t1 = _stacks(stack_size)
        L, RA, SF, lane = packet_scratch(stack_size, packets)
        lanes = PACKET if packets else 1
        # The chunk's work stays in the kernel: moved into an inline function, the packet path
        # ran measurably slower.
        while True:
            first, end = take_chunk(next_chunk, size, n_chunks, n_items)
            if first >= end:
                break
            for q in range(first, end):
                if packets:
                    if width:  # the rays of a tile traced a few packets later (renderers._prefetch)
                        prefetch_tile(q + AHEAD, n, width, tiles_x, o, d, tmin, tmax)
                    packet_lanes(q, n, width, tiles_x, height, lane)
                    if trace_packet(lane, o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi,
                                    L, RA, st_node, SF, any_hit):
                        if any_hit:
                            store_occluded(lane, L, out_occluded)
                        else:
                            store_hits(lane, L, out_t, out_prim, out_u, out_v)
                        continue
                else:
                    lane[0] = q
                for k in range(lanes):
                    r = lane[k]
                    if r >= 0:
                        if any_hit:
                            out_occluded[r] = _occluded_one(r, o, d, tmin, tmax, nodes, splits, ltri, lprim,
                                                            lo, hi, st_node, st_t0, st_t1, robust)
                        else:
                            _trace_into(r, o, d, tmin, tmax, nodes, splits, ltri, lprim, lo, hi,
                                        st_node, st_t0, st_t1, out_t, out_prim, out_u, out_v, out_nodes,
                                        out_tris, robust)

    return trace


_KERNELS = {robust: (_kernel(robust, False), _kernel(robust, True)) for robust in (False, True)}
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
        # a rebuild releases the old tree first: the peak is one tree's, not two
        self._tree = self._ltri = self._lprim = self._splits = None
        t_start = time.perf_counter()
        tree = build_kdtree(scene.vertices, scene.faces, split=p["split"], max_depth=p["max_depth"],
                            leaf_size=p["leaf_size"], traversal_cost=p["traversal_cost"],
                            intersection_cost=p["intersection_cost"], empty_bonus=p["empty_bonus"])
        pack = pack_vertices if p["robust"] else pack_triangles
        self._ltri = pack(scene.vertices, scene.faces, tree.tri_index) if tree.tri_refs else np.zeros((1, 9), np.float32)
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
                        prim, u, v, cn, ct, None, packets, int(rays.width))
        return Hits(t, prim, u, v, cn, ct)

    def occluded(self, rays: RayBatch) -> np.ndarray:
        n = len(rays)
        out = worker_output(n, np.bool_)
        if n:
            run_workers(_KERNELS[self.params["robust"]][1], *rays.kernel_arrays(), *self._args(), *NO_HITS,
                        out, self.params["packets"], 0)
        return out