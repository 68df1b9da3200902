"""``opencl-bvh``: OpenCL traversal of the flattened BVH2 that ``bvh-cpu`` traverses.

The tree is built on the host by ``renderers._bvh.build_bvh`` (binned SAH, same parameters and
defaults as bvh-cpu) and its pbrt-v4-layout nodes are uploaded as they are; there is no second
builder. Kernels: ``renderers/opencl_bvh.cl`` (``intersect_bvh``, ``occluded_bvh``) on top of
the triangle test in ``renderers/opencl.cl``.

Choices and reasons:
- One work-item per ray, an iterative stack-based traversal (pbrt-v4 ``BVHAggregate::Intersect``):
  a node's box is tested when it is visited, near child first by the direction sign on the
  split axis. The private stack holds one pending child per level, ``STACK_SIZE = max_depth +
  2`` (a compile-time define; one program per size, cached); a tree deeper than
  ``MAX_STACK - 2`` is a UserError in ``build``, and the kernel checks every push and reports
  an overflow that the host raises, so a wrong depth never overflows silently.
- The same arithmetic as bvh-cpu's single-ray path (slab test, widening, tie rule), so hits
  equal bvh-cpu's at width 2 bit for bit on a device with IEEE float32 (no fast-math, no FMA
  contraction; tests/renderers/test_opencl_bvh.py checks it on PoCL). bvh-cpu's 16-ray packets
  give the same answers as its single rays, so the comparison holds with its defaults too.
- Triangles are uploaded in leaf order (three float4 [p0, e1, e2] each, raw [p0, p1, p2] with
  ``robust``), so a leaf's tests read one contiguous run; ``tri_index`` gives the prim id for the
  tie rule and the result. Device memory: ``BuildInfo.extra["device_bytes"]``.
- Camera rays (``RayBatch.width`` set, image sides multiples of 8 and 4) are traced in 8×4
  pixel tiles per 32 consecutive work-items (``ray_of``, as in opencl-kd): a warp's rays are
  screen neighbours that walk nearly the same nodes. A bijection, so answers do not change.
- No packet kernel for CPU devices: on PoCL this renderer is the correctness reference for the
  GPU kernel, and bvh-cpu is the CPU renderer.
- Counters (nodes visited, triangle tests) only in a program built with ``-D COUNTERS``; box
  tests (``Hits.boxes``) equal the nodes visited, one box per node, as in bvh-cpu's BVH2.

Parameters:
    device : str, default "auto" — "auto" (first GPU, else the CPU through PoCL), "gpu", "cpu",
        or a case-insensitive substring of the device or platform name.
    work_group_size : int, default 0 — 0 = 64 on GPUs and the driver's choice on CPUs.
    bins, max_leaf, traversal_cost : the build parameters of bvh-cpu (same defaults).
    tiles : bool, default True — camera rays in 8×4 pixel tiles per 32 work-items.
    robust : bool, default False — ``-D ROBUST``: watertight triangle test on raw vertices and
        slab distances widened outward at both ends by 2γ₃ (bvh-cpu's robust mode);
        ``capabilities_for`` then declares ``robust_watertight``.
"""
from __future__ import annotations

import time

import numpy as np

from harness.contract import BuildInfo, Hits, Param, RayBatch
from harness.errors import UserError
from renderers._bvh import DEFAULT_BINS, DEFAULT_MAX_LEAF, DEFAULT_TRAVERSAL_COST, box_tests, build_bvh
from renderers._opencl import OpenCLRenderer, get_kernel, kernel_facts, pack_leaf_triangles
from renderers._robust import RobustMode

KERNEL_FILE = "opencl_bvh.cl"
TILE_W, TILE_H = 8, 4
# Cap on the private traversal stack (one int per entry): 96 entries, 384 bytes per work-item.
MAX_STACK = 96


def stack_size_for(max_depth: int, renderer: str = "opencl-bvh") -> int:
    """STACK_SIZE define for a BVH whose deepest leaf is at ``max_depth`` (root = 0); UserError
    before any launch when the kernel cannot hold it."""
    size = int(max_depth) + 2
    if size > MAX_STACK:
        raise UserError(
            f"{renderer}: the BVH is {max_depth} levels deep but the kernel's traversal stack holds "
            f"at most {MAX_STACK} entries (depth <= {MAX_STACK - 2}). Raise max_leaf, or use bvh-cpu.")
    return size


class OpenCLBvh(RobustMode, OpenCLRenderer):
    __doc__ = __doc__
    name = "opencl-bvh"
    STRUCTURE = "BVH"
    PARAMS = dict(
        OpenCLRenderer.COMMON_PARAMS,
        bins=Param(int, DEFAULT_BINS, "SAH bins per node", minimum=12, maximum=32),
        max_leaf=Param(int, DEFAULT_MAX_LEAF, "largest leaf the SAH may choose", minimum=1, maximum=255),
        traversal_cost=Param(float, DEFAULT_TRAVERSAL_COST,
                             "SAH cost of a node step relative to a triangle test", minimum=0.0),
        tiles=Param(bool, True, f"intersect: each {TILE_W * TILE_H} work-items trace a {TILE_W}x{TILE_H} "
                                "pixel tile of camera rays (less warp divergence; same hits)"),
        robust=Param(bool, False, "watertight triangle test and conservative slab test (-D ROBUST): "
                                  "no leaks through shared edges, slower"),
    )

    def build(self, scene) -> BuildInfo:
        t0 = time.perf_counter()
        p = self.params
        info = self._open_device()  # a bad device is reported before the build
        bvh = build_bvh(scene.vertices, scene.faces, bins=p["bins"], max_leaf=p["max_leaf"],
                        traversal_cost=p["traversal_cost"])
        tree_s = time.perf_counter() - t0
        self._stack = stack_size_for(bvh.max_depth, self.name)
        prog, compile_s, cached = self._program_for(counters=False)
        t_up = time.perf_counter()
        leaf_tris = pack_leaf_triangles(scene.vertices, scene.faces, bvh.tri_index, p["robust"])
        self._nodes = self._upload(bvh.nodes)
        self._index = self._upload(bvh.tri_index)
        self._tris = self._upload(leaf_tris)
        self._queue.finish()
        upload_s = time.perf_counter() - t_up
        self._empty = len(bvh.tri_index) == 0
        self._built = True
        info.update(upload_s=upload_s, tree_build_s=tree_s, program_cached=cached, stack_size=self._stack,
                    robust=p["robust"], sah_cost=bvh.sah_cost, width=2,
                    device_bytes=int(bvh.nodes.nbytes + bvh.tri_index.nbytes + leaf_tris.nbytes),
                    kernel=kernel_facts(prog, "intersect_bvh", self._dev))
        m = scene.n_triangles
        info["bytes_per_triangle"] = bvh.nbytes / m if m else 0.0
        return BuildInfo(
            build_s=time.perf_counter() - t0, accel_bytes=bvh.nbytes, nodes=bvh.n_nodes,
            leaves=bvh.n_leaves, empty_leaves=0, max_depth=bvh.max_depth,
            mean_leaf_tris=bvh.mean_leaf_tris, tri_refs=len(bvh.tri_index), compile_s=compile_s,
            extra=info)

    def _program_for(self, counters: bool):
        return self._tree_program(KERNEL_FILE, counters, TILE_W=TILE_W, TILE_H=TILE_H)

    def _scene_args(self) -> list:
        return [self._nodes, self._tris, self._index]

    def _tile_width(self, rays: RayBatch) -> int:
        w = rays.width
        if not self.params["tiles"] or not w or w % TILE_W or (len(rays) // w) % TILE_H:
            return 0
        return int(w)

    # The phases (prepare / *_prepared / fetch_*) come from OpenCLRenderer; these say what to
    # launch and how to read the downloaded arrays.
    def _intersect_launch(self, rays: RayBatch, counters: bool):
        if len(rays) == 0 or self._empty:
            return None
        outs = [("t", np.float32), ("prim", np.int32), ("u", np.float32), ("v", np.float32)]
        if counters:
            outs += [("nodes", np.int32), ("tris", np.int32)]
        prog, _, _ = self._program_for(counters)
        return (get_kernel(prog, "intersect_bvh"), self._scene_args() + [np.uint32(self._tile_width(rays))],
                outs, None)

    def _intersect_result(self, rays: RayBatch, counters: bool, res) -> Hits:
        hits = self._stack_hits(rays, counters, res)
        if counters and hits.nodes is not None:  # the kernel walks the BVH2 as bvh-cpu's does
            hits = Hits(hits.t, hits.prim, hits.u, hits.v, hits.nodes, hits.tris, box_tests(hits.nodes, 2))
        return hits

    def _occluded_launch(self, rays: RayBatch):
        if len(rays) == 0 or self._empty:
            return None
        prog, _, _ = self._program_for(False)
        return get_kernel(prog, "occluded_bvh"), self._scene_args(), [("occ", np.uint8)], None

    def _occluded_result(self, rays: RayBatch, res) -> np.ndarray:
        return self._stack_occluded(rays, res)
