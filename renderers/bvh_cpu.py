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
  (``renderers._lanes``, the layout kd-cpu's packets use too; the packet path itself is
  ``renderers._bvh_packets``, the wide nodes' traversal ``renderers._bvh_wide``); the prim id
  is kept there as float32, exact below 2²⁴ triangles, above which single rays run. A leaf's
  lane update reads every row into a local first and the any-hit rows go through
  ``renderers._lanes.unmasked``: a read inside the select, or a select of a constant against
  the old value, compiled to masked loads and stores, which AMD Zen cores microcode. Unlike
  kd-cpu's packets no lane disagreement forces a fallback: a BVH node is one box for every
  lane, whatever their directions. Camera tiles prefetch the rays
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
from renderers._bvh import (DEFAULT_BINS, DEFAULT_MAX_LEAF, DEFAULT_TRAVERSAL_COST, FlatBvh, WideBvh, box_tests,
                            build_bvh, collapse_wide, stack_size)
from renderers._bvh_packets import LEAF, MASK16, U16, descend, trace_packet
from renderers._bvh_wide import wide_kernel
from renderers._lanes import (F0, MAX_PACKET_PRIMS, NINF, PACKET, PINF, TILE, lane_scratch, packet_items,
                              packet_lanes, store_hit, store_hits, store_occluded, take_chunk, widen)
from renderers._numba_tri import leaf_hits, pack_triangles, ray_start
from renderers._prefetch import AHEAD, prefetch_tile
from renderers._robust import RobustMode
from renderers._sched import NO_HITS, chunking, hit_outputs, parallel_launchers, run_workers, worker_output
from renderers._watertight import pack_vertices
from scenes.model import Scene

__all__ = ["BvhCpu", "MAX_PACKET_PRIMS", "PACKET", "TILE"]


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
    near = max(max(max(NINF, t0x), t0y), t0z)
    far = min(min(min(PINF, t1x), t1y), t1z)
    return near, far



@nb.njit(inline="always", error_model="numpy", cache=True)
def _trace2(ox, oy, oz, dx, dy, dz, tmin, tmax, nodes, nodes_u, ltri, lprim, stack,
            any_hit, count, robust):
    """One ray through the BVH2. Returns (prim, t, u, v, nodes_visited, tris_tested)."""
    n_nodes = 0
    n_tris = 0
    ok, kx, ky, kz, sx, sy, sz, ix, iy, iz = ray_start(dx, dy, dz, robust)
    if not ok:  # zero direction: the watertight test hits nothing
        return -1, PINF, F0, F0, n_nodes, n_tris
    nx = ix < F0  # d = -0 gives 1/d = -inf: negative, as it must be
    ny = iy < F0
    nz = iz < F0
    best_t = tmax
    best_p = -1
    best_u = F0
    best_v = F0
    cur = 0
    sp = 0
    while True:
        if count:
            n_nodes += 1
        near, far = _span(nodes[cur, 0], nodes[cur, 1], nodes[cur, 2], nodes[cur, 3], nodes[cur, 4],
                          nodes[cur, 5], ox, oy, oz, ix, iy, iz, nx, ny, nz)
        near, far = widen(near, far, robust)
        if near < tmin:
            near = tmin
        if far > best_t:
            far = best_t
        if near <= far:
            w7 = nodes_u[cur, 7]
            if (w7 >> U16) == LEAF:
                n = np.int32(w7 & MASK16)
                first = np.int32(nodes_u[cur, 6])
                if count:
                    n_tris += n
                best_t, best_p, best_u, best_v, done = leaf_hits(
                    ox, oy, oz, dx, dy, dz, kx, ky, kz, sx, sy, sz, tmin, first, n, ltri, lprim,
                    best_t, best_p, best_u, best_v, any_hit, robust)
                if done:
                    return best_p, best_t, best_u, best_v, n_nodes, n_tris
            else:
                cur, sp = descend(stack, sp, cur, w7, nodes_u, nx, ny, nz)
                continue
        if sp == 0:
            break
        sp -= 1
        cur = stack[sp]
    if best_p < 0:
        return -1, PINF, F0, F0, n_nodes, n_tris
    return best_p, best_t, best_u, best_v, n_nodes, n_tris


# --------------------------------------------------------------------------- kernels

# The BVH2 traversal is one kernel source, built by a factory per mode and hit kind, as kd-cpu's
# are: ``robust`` and ``any_hit`` are closure constants (so ``_trace2`` keeps only its mode's
# code, each kernel only its hit kind's, and all four stay in numba's on-disk cache; a captured
# int or bool pickles the same in every process, a captured dispatcher would not), and so is
# ``fast = not robust``, the condition of the packet path: numba drops a branch on a closure
# constant before typing, so the robust kernels do not compile the packet code they never run (a
# runtime ``packets`` flag alone would have them compile it), and a kernel never types the
# outputs of the other hit kind, which it receives as None. ``_trace2`` is inlined at one site
# per kernel (numba re-runs and deep-copies an inline callee at every call site).
def _kernel(robust: bool, any_hit: bool):
    fast = not robust

    @nb.njit(nogil=True, error_model="numpy", cache=True)
    def trace(o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, ssize, out_t, out_prim, out_u, out_v,
              out_nodes, out_tris, out_occluded, packets, width, next_chunk):
        """One worker of ``renderers._sched.run_workers`` through the BVH2. Closest hit: every
        ray's hit to ``out_t`` .. ``out_v`` (counters where ``out_nodes`` / ``out_tris`` are
        arrays). Any hit: ``out_occluded[r]``, ray r hits something in [tmin, tmax] (the
        closest-hit outputs are None). ``packets`` (fast mode only): PACKET-ray packets, of
        TILE×TILE tiles of an image ``width`` wide when width > 0 (closest hit), else of
        consecutive rays (shadow rays of neighbouring pixels toward one light are coherent)."""
        if any_hit:
            width = 0
        n = o.shape[0]
        packets = packets and fast
        height, tiles_x, n_units = packet_items(n, width, packets)
        per_chunk, n_chunks = chunking(next_chunk, n_units, PACKET if packets else 1)
        stack = np.empty(ssize, np.int32)
        L, lane = lane_scratch(packets)
        while True:
            first, end = take_chunk(next_chunk, per_chunk, n_chunks, n_units)
            if first >= end:
                break
            if fast and packets:
                for q in range(first, end):
                    if width:  # the rays of a tile traced a few packets later (renderers._prefetch)
                        prefetch_tile(q + AHEAD, n, width, tiles_x, o, d, tmin, tmax)
                    packet_lanes(q, n, width, tiles_x, height, lane)
                    trace_packet(lane, o, d, tmin, tmax, nodes, nodes_u, ltri, lprim, L, stack, any_hit)
                    if any_hit:
                        store_occluded(lane, L, out_occluded)
                    else:
                        store_hits(lane, L, out_t, out_prim, out_u, out_v)
                continue
            for r in range(first, end):
                res = _trace2(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r],
                              nodes, nodes_u, ltri, lprim, stack, any_hit, out_nodes is not None, robust)
                if any_hit:
                    out_occluded[r] = res[0] >= 0
                else:
                    store_hit(r, res, out_t, out_prim, out_u, out_v, out_nodes, out_tris)

    return trace


_KERNELS = {robust: (_kernel(robust, False), _kernel(robust, True)) for robust in (False, True)}
_WIDE = {(w, robust): (wide_kernel(w, robust, False), wide_kernel(w, robust, True)) for w in (4, 8)
         for robust in (False, True)}
parallel_launchers(globals(), {
    **{f"_bvh2_{'wt' if robust else 'fast'}_{kind}": k
       for robust, pair in _KERNELS.items() for kind, k in zip(("intersect", "occluded"), pair)},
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
        # a rebuild releases the old structure first: the peak is one structure's, not two
        self._bvh = self._wide = self._ltri = self._lprim = None
        t_start = time.perf_counter()
        bvh = build_bvh(scene.vertices, scene.faces, bins=p["bins"], max_leaf=p["max_leaf"],
                        traversal_cost=p["traversal_cost"])
        wide = collapse_wide(bvh, p["width"]) if p["width"] > 2 else None
        pack = pack_vertices if p["robust"] else pack_triangles
        m = scene.n_triangles
        self._ltri = pack(scene.vertices, scene.faces, bvh.tri_index) if m else np.zeros((1, 9), np.float32)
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
                run_workers(_WIDE[self._wide.width, robust][0], *ray_args, *self._args(), t, prim, u, v, cn, ct,
                            None)
            else:
                # Packets for camera rays only (``RayBatch.width`` set): the consecutive rays
                # of other batches (ray sets, bounces) need not be coherent, and on incoherent
                # sets 16-ray packets ran slower than single rays. The robust kernel has none.
                packets = (self.params["packets"] and not counters and rays.width > 0
                           and self._n_triangles < MAX_PACKET_PRIMS)
                run_workers(_KERNELS[robust][0], *ray_args, *self._args(), t, prim, u, v, cn, ct, None, packets,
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
                run_workers(_WIDE[self._wide.width, robust][1], *ray_args, *self._args(), *NO_HITS, out)
            else:
                run_workers(_KERNELS[robust][1], *ray_args, *self._args(), *NO_HITS, out, self.params["packets"], 0)
        return out

