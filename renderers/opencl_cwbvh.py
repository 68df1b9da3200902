"""``opencl-cwbvh``: OpenCL traversal of a compressed 8-wide BVH (Ylitie, Karras & Laine, HPG 2017,
"Efficient incoherent ray traversal on GPUs through compressed wide BVHs") made from bvh-cpu's tree.

The tree is bvh-cpu's: ``renderers._bvh.build_bvh`` (binned SAH, bvh-cpu's parameters and
defaults) collapsed to 8 children per node by ``collapse_wide`` (bvh-cpu's ``width: 8``), then
compressed by ``renderers._cwbvh.compress_wide`` into 80-byte nodes whose child boxes are
quantised to 8 bits on the parent's grid; there is no second builder. Kernels:
``renderers/opencl_cwbvh.cl`` (``intersect_cwbvh``, ``occluded_cwbvh``) on top of the triangle
test in ``renderers/opencl.cl``.

Choices and reasons:
- The paper's node and traversal: one fetch of 80 bytes tests eight child boxes (one fma per
  plane), children ordered by the ray's octant so that the nearest comes first without a sort,
  and a stack of node groups (a node's remaining hit children in one 64-bit entry), which holds
  one entry per level: ``STACK_SIZE = max_depth + 2``, every push checked as in opencl-bvh.
  Where it departs from the paper, and why (leaf triangle counts instead of its 24-bit triangle
  mask, no triangle postponing): ``renderers/_cwbvh.py`` and the kernel's header.
- Conservative in both modes: the dequantised boxes contain the exact ones, and the box test's
  rounding is covered by a margin that also covers bvh-cpu's robust widening (the kernel's
  header), so every box bvh-cpu visits is visited here and the hits are bvh-cpu's (the same
  triangle test, the same tie rule). ``robust`` switches the triangle test to the watertight one.
- Triangles are uploaded in the compressed tree's order (three float4 [p0, e1, e2] each, raw
  [p0, p1, p2] with ``robust``), so a node's leaves read one contiguous run; ``tri_index`` gives
  the prim id. ``accel_bytes`` = nodes + ``tri_index``, as opencl-bvh counts its BVH2;
  the device's total is ``BuildInfo.extra["device_bytes"]``.
- Camera rays (``RayBatch.width`` set, image sides multiples of 8 and 4) go in 8×4 pixel tiles
  per 32 consecutive work-items, as in opencl-bvh (``tiles``); a bijection, same answers.
- Counters (nodes visited, triangle tests) only in a program built with ``-D COUNTERS``; box
  tests (``Hits.boxes``) are 8 per node visited (``box_tests(nodes, 8)``), as bvh-cpu counts its
  wide nodes.
- No CPU traversal of its own: on PoCL this kernel is its own reference, and the tests compare it
  with bvh-cpu and check the compressed boxes against the wide tree's in exact arithmetic.

Parameters:
    device : str, default "auto" — "auto" (first GPU, else the CPU through PoCL), "gpu", "cpu",
        or a case-insensitive substring of the device or platform name.
    work_group_size : int, default 0 — 0 = 64 on GPUs and the driver's choice on CPUs.
    bins, traversal_cost : the build parameters of bvh-cpu (same defaults).
    max_leaf : int, default 16 — bvh-cpu's, and its default; at most 16 here (a node's leaf
        offsets are byte sums in the kernel).
    tiles : bool, default True — camera rays in 8×4 pixel tiles per 32 work-items.
    robust : bool, default False — ``-D ROBUST``: watertight triangle test on raw vertices;
        ``capabilities_for`` then declares ``robust_watertight``.
"""
from __future__ import annotations

import time

import numpy as np

from harness.contract import BuildInfo, Hits, Param, RayBatch
from harness.errors import UserError
from renderers._bvh import DEFAULT_BINS, DEFAULT_MAX_LEAF, DEFAULT_TRAVERSAL_COST, box_tests, build_bvh, collapse_wide
from renderers._cwbvh import MAX_LEAF, WIDTH, compress_wide
from renderers._opencl import (TRI_KERNEL_FILE, OpenCLRenderer, get_kernel, get_program, kernel_facts,
                               kernel_source, pack_triangles_float4)
from renderers._robust import RobustMode

KERNEL_FILE = "opencl_cwbvh.cl"
TILE_W, TILE_H = 8, 4
# Cap on the private stack of node groups (8 bytes per entry): 64 entries, 512 bytes per work-item.
MAX_STACK = 64


def stack_size_for(max_depth: int, renderer: str = "opencl-cwbvh") -> int:
    """STACK_SIZE define for a compressed tree whose deepest node is at ``max_depth`` (root = 0);
    UserError before any launch when the kernel cannot hold it."""
    size = int(max_depth) + 2
    if size > MAX_STACK:
        raise UserError(
            f"{renderer}: the 8-wide BVH is {max_depth} levels deep but the kernel's stack holds at most "
            f"{MAX_STACK} node groups (depth <= {MAX_STACK - 2}). Raise max_leaf, or use bvh-cpu.")
    return size


class OpenCLCwbvh(RobustMode, OpenCLRenderer):
    __doc__ = __doc__
    name = "opencl-cwbvh"
    STRUCTURE = "compressed BVH"
    PARAMS = dict(
        OpenCLRenderer.COMMON_PARAMS,
        bins=Param(int, DEFAULT_BINS, "SAH bins per node", minimum=12, maximum=32),
        max_leaf=Param(int, min(DEFAULT_MAX_LEAF, MAX_LEAF), "largest leaf the SAH may choose",
                       minimum=1, maximum=MAX_LEAF),
        traversal_cost=Param(float, DEFAULT_TRAVERSAL_COST,
                             "SAH cost of a node step relative to a triangle test", minimum=0.0),
        tiles=Param(bool, True, f"intersect: each {TILE_W * TILE_H} work-items trace a {TILE_W}x{TILE_H} "
                                "pixel tile of camera rays (less warp divergence; same hits)"),
        robust=Param(bool, False, "watertight triangle test (-D ROBUST): no leaks through shared "
                                  "edges, slower"),
    )

    def build(self, scene) -> BuildInfo:
        t0 = time.perf_counter()
        p = self.params
        info = self._open_device()  # a bad device is reported before the build
        bvh = build_bvh(scene.vertices, scene.faces, bins=p["bins"], max_leaf=p["max_leaf"],
                        traversal_cost=p["traversal_cost"])
        tree_s = time.perf_counter() - t0
        t_cw = time.perf_counter()
        cw = compress_wide(collapse_wide(bvh, WIDTH), bvh.tri_index)
        compress_s = time.perf_counter() - t_cw
        self._stack = stack_size_for(cw.max_depth, self.name)
        prog, compile_s, cached = self._program_for(counters=False)
        t_up = time.perf_counter()
        v32 = np.asarray(scene.vertices, np.float32)
        f32 = np.asarray(scene.faces, np.int32)
        if p["robust"]:
            packed = np.zeros((len(f32), 12), np.float32)  # raw vertices [p0, p1, p2], w unused
            packed.reshape(-1, 3, 4)[:, :, :3] = v32[f32]
        else:
            packed = pack_triangles_float4(v32, f32)
        leaf_tris = np.ascontiguousarray(packed[cw.tri_index]) if len(cw.tri_index) else packed[:0]
        words = cw.words()
        self._nodes = self._upload(words)
        self._index = self._upload(cw.tri_index)
        self._tris = self._upload(leaf_tris)
        self._queue.finish()
        upload_s = time.perf_counter() - t_up
        self._empty = len(cw.tri_index) == 0
        self._built = True
        m = scene.n_triangles
        info.update(upload_s=upload_s, tree_build_s=tree_s, compress_s=compress_s, program_cached=cached,
                    stack_size=self._stack, robust=p["robust"], sah_cost=bvh.sah_cost, width=WIDTH,
                    bvh2_nodes=bvh.n_nodes, bvh2_bytes=bvh.nbytes, node_bytes=int(cw.nodes.nbytes),
                    mean_slots_used=cw.used_slots / cw.n_nodes if cw.n_nodes else 0.0,
                    device_bytes=int(words.nbytes + cw.tri_index.nbytes + leaf_tris.nbytes),
                    bytes_per_triangle=cw.nbytes / m if m else 0.0,
                    kernel=kernel_facts(prog, "intersect_cwbvh", self._dev))
        return BuildInfo(
            build_s=time.perf_counter() - t0, accel_bytes=cw.nbytes, nodes=cw.n_nodes,
            leaves=cw.n_leaves, empty_leaves=0, max_depth=cw.max_depth,
            mean_leaf_tris=bvh.mean_leaf_tris, tri_refs=len(cw.tri_index), compile_s=compile_s,
            extra=info)

    def _program_for(self, counters: bool):
        defines = {"RAYBENCH_TRIANGLE_ONLY": 1, "STACK_SIZE": self._stack, "TILE_W": TILE_W, "TILE_H": TILE_H}
        if counters:
            defines["COUNTERS"] = 1
        if self.params["robust"]:
            defines["ROBUST"] = 1
        source = kernel_source(TRI_KERNEL_FILE) + "\n" + kernel_source(KERNEL_FILE)
        return get_program(self._ctx, source, defines)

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
        return (get_kernel(prog, "intersect_cwbvh"), self._scene_args() + [np.uint32(self._tile_width(rays))],
                outs, None)

    def _intersect_result(self, rays: RayBatch, counters: bool, res) -> Hits:
        hits = self._stack_hits(rays, counters, res)
        if counters and hits.nodes is not None:
            hits = Hits(hits.t, hits.prim, hits.u, hits.v, hits.nodes, hits.tris, box_tests(hits.nodes, WIDTH))
        return hits

    def _occluded_launch(self, rays: RayBatch):
        if len(rays) == 0 or self._empty:
            return None
        prog, _, _ = self._program_for(False)
        return get_kernel(prog, "occluded_cwbvh"), self._scene_args(), [("occ", np.uint8)], None

    def _occluded_result(self, rays: RayBatch, res) -> np.ndarray:
        return self._stack_occluded(rays, res)
