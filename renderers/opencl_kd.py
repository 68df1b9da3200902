"""``opencl-kd``: OpenCL traversal of the flattened KD-tree (the paper's "GPU + KD-tree" row).

The tree is the one ``kd-cpu`` uses: ``renderers._kdtree.build_kdtree`` builds it on the host
(same parameters as ``kd-cpu``) and its flat arrays are uploaded as they are; there is no
second builder. Kernels: ``renderers/opencl_kd.cl`` (``intersect_kd``, ``occluded_kd``) on top
of the triangle test in ``renderers/opencl.cl``, one work-item per ray on GPUs and 16-ray packets
per work-item on CPUs.

Choices and reasons
- **Iterative traversal**, near child first, the interval clipped at each split plane, with a
  fixed-size stack in private memory whose size is a compile-time define, ``STACK_SIZE =
  tree.max_depth + 1`` (one pending far child per level, plus one spare). One program per stack
  size, cached. A tree deeper than ``MAX_STACK - 1`` is a UserError in ``build``, before any
  launch; the kernel also checks every push and the host raises if it ever reports an overflow,
  so a wrong depth can never overflow silently. The cap bounds the per-ray stack (12 bytes an
  entry: node, t_enter, t_exit) to 768 bytes of private memory, which on a GPU lives in
  L1-cached local memory and costs occupancy as it grows.
- **Closest hit**: after a leaf, stop only if the closest hit so far lies strictly before the
  leaf's far end (every pending node starts there or later), and skip popped nodes that start
  beyond it, so the result is the true closest hit; the paper's Algorithm 1 was rejected because
  it stops at the first leaf with a hit, which can be a farther triangle that straddles into a
  nearer leaf. Equal t keeps the lowest triangle id, like the oracle and kd-cpu. Any hit
  (``occluded``) stops at the first hit in [tmin, tmax].
- **Split-plane ties** follow pbrt: the near child is the one the ray enters first (for t >= 0 the
  same as pbrt's belowFirst rule); a plane hit exactly at an end of the interval visits both
  children; a ray lying in a split plane visits both with its whole interval, and the early
  exit waits until both are done (such stack entries carry a flag).
- **Empty leaves skipped by closest-hit rays** (``KD_EMPTY`` in the kernel): where a split
  plane is crossed and one child is a leaf of no triangles, the traversal goes to the other
  child alone instead of pushing the empty one (or visiting it and popping), and the packet
  kernel neither enters nor pushes a child that is one, as kd-cpu's packets do. An SAH tree's
  empty-space cuts make over half of its leaves empty. Any-hit rays (``occluded``) keep the
  plain traversal: measured on a GPU, the load of both children's words at such a split cost
  shadow rays more than the skipped steps saved, while camera rays gained
  (``benchmarks/bench_kernel_ab.py``; reports/gpu/GPU_RUN.md). The hits are unchanged, since an
  empty leaf tests nothing; the counting program keeps the plain traversal, so its node counts
  equal kd-cpu's one-ray counts.
- **Triangles in leaf order** (``tris[j]`` is triangle ``tri_index[j]``, three float4
  [p0, e1, e2] each), so a leaf's tests read one contiguous run without an indirection;
  ``tri_index`` is read for the final hit and on exact ties in t. Costs ``tri_refs × 48`` bytes of
  device memory (``BuildInfo.extra["device_bytes"]``).
- **CPU packets** (``packets``: auto = on for CPU devices): PoCL runs the one-ray kernel one
  work-item at a time per core (a divergent traversal loop does not vectorise across
  work-items), so on a CPU one work-item traces 16 rays in ``float16`` vectors instead
  (``intersect_kd_packet``, ``-D PACKETS``): kd-cpu's packet algorithm operation for operation,
  4×4 pixel tiles of camera rays, lane-by-lane ``kd_traverse`` where lanes disagree, so the hits
  equal the one-ray kernel's (and kd-cpu's) bit for bit. Auto leaves batches without an image
  width (ray sets: their consecutive rays need not be coherent) to the one-ray kernel, and
  never uses packets for counters or robust mode,
  nor by default on GPUs, where a work-item per ray is the right shape: forced on a GPU it gave
  the same hits far slower (reports/gpu/GPU_RUN.md).
- **Camera rays in 8×4 pixel tiles** (``RayBatch.width`` set, both image sides multiples of 8
  and 4), one tile per 32 consecutive work-items (``ray_of`` in the kernel; parameter
  ``tiles``): a warp's rays are then screen neighbours that walk nearly the same nodes, where a
  32-pixel row segment spreads wider. The work-item → ray map is a bijection, so answers do not
  change; shadow rays and other batches keep one ray per work-item in order.
- **Counters** (``Hits.nodes``: nodes visited, ``Hits.tris``: triangle tests) exist only in a
  program compiled with ``-D COUNTERS``, used only for ``intersect(rays, counters=True)``.
- **Timing**: ``BuildInfo.extra`` has ``tree_build_s`` (host build) and ``upload_s`` (nodes,
  index, triangles); ``BuildInfo.compile_s`` the kernel compile (0 if cached); ``self.last_timing``
  the last call's ray upload, kernel (profiling event) and download seconds.

Parameters
----------
device : str, default "auto"
    "auto" (first GPU, else the CPU through PoCL), "gpu", "cpu", or a case-insensitive substring
    of the device or platform name.
work_group_size : int, default 0
    0 = 64 on GPUs and the driver's choice on CPUs.
split : str, default "sah"
    "sah" or "median" (the paper's spatial median), as kd-cpu.
max_depth : int or null, default null
    Deepest leaf; null = the builder's default (round(8 + 1.3 log2 N) for SAH, 8 for median).
    Trees deeper than 63 are refused.
leaf_size : int, default 1
    A node with this many triangles or fewer becomes a leaf.
traversal_cost, intersection_cost, empty_bonus : float, defaults 1.0, 2.0, 0.5
    SAH cost model (ignored by "median"); see renderers/kd_cpu.py.
packets : str, default "auto"
    "on", "off", or "auto" (on for camera rays on CPU devices): the 16-ray packet kernel for
    ``intersect`` (see CPU packets above).
tiles : bool, default True
    Camera rays in 8×4 pixel tiles per 32 work-items (see above; one-ray kernel).
robust : bool, default False
    ``-D ROBUST``: the watertight triangle test of opencl.cl on raw vertices, root-slab and
    split-plane intervals widened outward by 2γ₃ (as kd-cpu's robust mode) and the leaf early
    exit shrunk to match; ``capabilities_for`` then declares ``robust_watertight``.
"""
from __future__ import annotations

import time

import numpy as np

from harness.contract import BuildInfo, Hits, Param, RayBatch
from harness.errors import UserError
from renderers._kdtree import build_kdtree
from renderers._opencl import OpenCLRenderer, cl, get_kernel, kernel_facts, pack_leaf_triangles
from renderers._robust import RobustMode

KERNEL_FILE = "opencl_kd.cl"
# Work-item -> pixel tiles for camera rays (ray_of in the kernel): one 32-wide warp per tile.
TILE_W, TILE_H = 8, 4
# The CPU packet kernel (-D PACKETS): PK_LANES rays per work-item, PK_TILE x PK_TILE pixel tiles.
PK_LANES, PK_TILE = 16, 4
# Hard cap on the private traversal stack (entries); see the module docstring.
MAX_STACK = 64


def stack_size_for(max_depth: int, renderer: str = "opencl-kd") -> int:
    """STACK_SIZE define for a tree whose deepest leaf is at ``max_depth`` (root = 0).

    Raises UserError before any launch when the tree is deeper than the kernel can hold.
    """
    size = int(max_depth) + 1
    if size > MAX_STACK:
        raise UserError(
            f"{renderer}: the KD-tree is {max_depth} levels deep but the kernel's traversal stack "
            f"holds at most {MAX_STACK} entries (depth <= {MAX_STACK - 1}). Lower max_depth to "
            f"{MAX_STACK - 1} or less.")
    return size


class OpenCLKd(RobustMode, OpenCLRenderer):
    __doc__ = __doc__  # the module docstring: `raybench renderers -v` prints it
    name = "opencl-kd"
    STRUCTURE = "tree"
    # The one-ray kernel (what a GPU runs) is checked on PoCL too, not only the CPU packet kernel.
    CONFORMANCE_VARIANTS = [{}, {"packets": "off"}, {"robust": True}]
    PARAMS = dict(
        OpenCLRenderer.COMMON_PARAMS,
        # The same parameters, ranges and defaults as kd-cpu: both use one builder.
        split=Param(str, "sah", "median (the paper's spatial median) or sah", choices=("median", "sah")),
        max_depth=Param(int, None, "deepest leaf; null: round(8+1.3 log2 N) for sah, 8 for median",
                        minimum=0, maximum=200, nullable=True),
        leaf_size=Param(int, 1, "a node with <= this many triangles becomes a leaf", minimum=0),
        traversal_cost=Param(float, 1.0, "SAH cost of a node step", minimum=0.0),
        intersection_cost=Param(float, 2.0, "SAH cost of a triangle test", minimum=1e-9),
        empty_bonus=Param(float, 0.5, "SAH discount for a split with an empty side",
                          minimum=0.0, maximum=1.0),
        robust=Param(bool, False, "watertight triangle test and widened slab / split intervals "
                                  "(-D ROBUST): no leaks through shared edges, slower"),
        packets=Param(str, "auto", "intersect: one work-item traces 16 rays in float16 vectors (-D PACKETS; "
                                   "same hits); auto = on for camera rays on CPU devices, off for GPUs",
                      choices=("auto", "on", "off")),
        tiles=Param(bool, True, f"intersect: each {TILE_W * TILE_H} work-items trace a {TILE_W}x{TILE_H} "
                                "pixel tile of camera rays (less warp divergence; same hits)"),
    )

    def build(self, scene) -> BuildInfo:
        t0 = time.perf_counter()
        p = self.params
        self._open_device()  # a bad device is reported before the (slower) tree build
        tree = build_kdtree(np.asarray(scene.vertices, np.float32), np.asarray(scene.faces, np.int32),
                            split=p["split"], max_depth=p["max_depth"], leaf_size=p["leaf_size"],
                            traversal_cost=p["traversal_cost"], intersection_cost=p["intersection_cost"],
                            empty_bonus=p["empty_bonus"])
        tree_s = time.perf_counter() - t0
        return self._build_from_tree(scene, tree, t0, tree_s)

    def _build_from_tree(self, scene, tree, t0: float | None = None, tree_s: float = 0.0) -> BuildInfo:
        """Upload ``tree`` (any object with the FlatKdTree fields) for ``scene``; tests call it
        with hand-built trees."""
        t0 = time.perf_counter() if t0 is None else t0
        stack = stack_size_for(tree.max_depth, self.name)
        info = self._open_device()
        self._stack = stack
        prog, compile_s, cached = self._program_for(counters=False)
        t_up = time.perf_counter()
        nodes = np.ascontiguousarray(tree.nodes, np.uint32).reshape(-1, 2)
        tri_index = np.ascontiguousarray(tree.tri_index, np.int32)
        leaf_tris = pack_leaf_triangles(scene.vertices, scene.faces, tri_index, self.params["robust"])
        self._nodes = self._upload(nodes)
        self._index = self._upload(tri_index)
        self._tris = self._upload(leaf_tris)
        self._lo = cl.cltypes.make_float4(*[float(x) for x in tree.lo], 0.0)
        self._hi = cl.cltypes.make_float4(*[float(x) for x in tree.hi], 0.0)
        self._queue.finish()
        upload_s = time.perf_counter() - t_up
        self._empty = len(tri_index) == 0
        self._built = True
        info.update(upload_s=upload_s, tree_build_s=tree_s, program_cached=cached, stack_size=stack,
                    robust=self.params["robust"],
                    device_bytes=int(nodes.nbytes + tri_index.nbytes + leaf_tris.nbytes),
                    kernel=kernel_facts(prog, "intersect_kd", self._dev))
        return BuildInfo(
            build_s=time.perf_counter() - t0, accel_bytes=int(nodes.nbytes + tri_index.nbytes),
            nodes=int(len(nodes)), leaves=int(tree.n_leaves), empty_leaves=int(tree.n_empty_leaves),
            max_depth=int(tree.max_depth), mean_leaf_tris=float(tree.mean_leaf_tris),
            tri_refs=int(tree.tri_refs), compile_s=compile_s, extra=info)

    def _program_for(self, counters: bool, packets: bool = False):
        return self._tree_program(KERNEL_FILE, counters, **({"PACKETS": 1} if packets else {}))

    def _scene_args(self) -> list:
        return [self._nodes, self._tris, self._index, self._lo, self._hi]

    def _use_packets(self, counters: bool, rays: RayBatch) -> bool:
        """The packet kernel: ``packets`` on, or auto on a CPU device for camera rays
        (``RayBatch.width`` set: other batches need not be coherent, and on incoherent ray sets
        packets of 16 consecutive rays ran slower than one ray per work-item); never for
        counters (they are per ray, from the one-ray kernel) or robust mode."""
        mode = self.params["packets"]
        if counters or self.params["robust"] or mode == "off":
            return False
        return mode == "on" or (not self._is_gpu and rays.width > 0)

    def _tile_width(self, rays: RayBatch) -> int:
        """The width ``ray_of`` tiles by: the image width when ``tiles`` is on and both image
        sides are multiples of the tile's, else 0 (one ray per work-item in order)."""
        w = rays.width
        if not self.params["tiles"] or not w or w % TILE_W or (len(rays) // w) % TILE_H:
            return 0
        return int(w)

    def _intersect_launch(self, rays: RayBatch, counters: bool):
        n = len(rays)
        if n == 0 or self._empty:
            return None
        outs = [("t", np.float32), ("prim", np.int32), ("u", np.float32), ("v", np.float32)]
        if counters:
            outs += [("nodes", np.int32), ("tris", np.int32)]
        if self._use_packets(counters, rays):
            w = int(rays.width)
            n_packets = (-(-w // PK_TILE) * -(-(n // w) // PK_TILE)) if w else -(-n // PK_LANES)
            prog, _, _ = self._program_for(False, packets=True)
            return (get_kernel(prog, "intersect_kd_packet"),
                    self._scene_args() + [np.uint32(w), np.uint32(n_packets)], outs, n_packets)
        prog, _, _ = self._program_for(counters)
        return get_kernel(prog, "intersect_kd"), self._scene_args() + [np.uint32(self._tile_width(rays))], outs, None

    def _intersect_result(self, rays: RayBatch, counters: bool, res) -> Hits:
        return self._stack_hits(rays, counters, res)

    def _occluded_launch(self, rays: RayBatch):
        if len(rays) == 0 or self._empty:
            return None
        prog, _, _ = self._program_for(False)
        return get_kernel(prog, "occluded_kd"), self._scene_args(), [("occ", np.uint8)], None

    def _occluded_result(self, rays: RayBatch, res) -> np.ndarray:
        return self._stack_occluded(rays, res)
