"""``opencl``: brute-force ray casting in OpenCL, one work-item per ray (the paper's "GPU" row).

Every ray tests every triangle (float32 Möller–Trumbore, the same NaN-safe rejections as
``renderers/_numba_tri.py``), so the cost is O(rays × triangles): the baseline that shows what
the KD-tree buys on the same device. Kernels: ``renderers/opencl.cl`` (``intersect_brute``,
``occluded_brute``), built once per device and cached for the process (``renderers/_opencl.py``).

Choices and reasons
- **Triangles uploaded once** in ``build`` as three float4 per triangle [p0, e1, e2]: aligned
  16-byte loads, no per-test subtraction.
- **Ties**: closest-hit ties in t keep the lowest triangle index; the any-hit kernel stops at the
  first hit.
- **Counters** (``Hits.tris`` = triangles tested; ``Hits.nodes`` is None: there are no nodes, as
  in ``naive``) come from a second program compiled with ``-D COUNTERS``, used only when
  ``intersect(rays, counters=True)`` asks, so the timed program counts nothing.
- **Robust mode** compiles the kernels with ``-D ROBUST``: the watertight test of Woop, Benthin
  & Wald (the same operations as ``renderers/_watertight.py``, its shear set up once per ray) on
  raw vertices [p0, p1, p2]; ``capabilities_for`` then declares ``robust_watertight``. The
  float64 fallback for an edge function that rounds to 0 needs ``cl_khr_fp64``; without it a
  0 counts as inside (a double hit on an edge, never a leak).
- **Timing**: ``BuildInfo.extra["upload_s"]`` is the triangle upload; ``BuildInfo.compile_s`` the
  kernel compile (0 when the program came from the cache); ``self.last_timing`` holds the last
  call's ray upload, kernel (profiling event) and download seconds.

Parameters
----------
robust : bool, default False
    Watertight triangle test (no leaks through shared edges), slower.
device : str, default "auto"
    "auto" (first GPU, else the CPU through PoCL), "gpu", "cpu", or a case-insensitive substring
    of the device or platform name.
work_group_size : int, default 0
    0 = 64 on GPUs and the driver's choice on CPUs.
"""
from __future__ import annotations

import time

import numpy as np

from harness.contract import BuildInfo, Hits, Param, RayBatch
from renderers._opencl import TRI_KERNEL_FILE, OpenCLRenderer, get_kernel, kernel_facts, pack_triangles_float4
from renderers._robust import RobustMode

KERNEL_FILE = TRI_KERNEL_FILE


class OpenCL(RobustMode, OpenCLRenderer):
    __doc__ = __doc__  # the module docstring: `raybench renderers -v` prints it
    name = "opencl"
    PARAMS = {**OpenCLRenderer.COMMON_PARAMS,
              "robust": Param(bool, False, "watertight triangle test (-D ROBUST): no leaks through shared "
                                           "edges, slower")}

    def _defines(self, counters: bool = False) -> dict:
        d = {"COUNTERS": 1} if counters else {}
        if self.params["robust"]:
            d["ROBUST"] = 1
        return d

    def build(self, scene) -> BuildInfo:
        t0 = time.perf_counter()
        info = self._open_device()
        prog, compile_s, cached = self._program(KERNEL_FILE, self._defines())
        self._m = int(scene.n_triangles)
        t_up = time.perf_counter()
        v32 = np.asarray(scene.vertices, np.float32)
        f32 = np.asarray(scene.faces, np.int32)
        if self.params["robust"]:
            packed = np.zeros((len(f32), 3, 4), np.float32)  # raw vertices [p0, p1, p2], w unused
            packed[:, :, :3] = v32[f32]
        else:
            packed = pack_triangles_float4(v32, f32)
        self._tris = self._upload(packed)
        self._queue.finish()
        upload_s = time.perf_counter() - t_up
        self._built = True
        info.update(upload_s=upload_s, program_cached=cached, robust=self.params["robust"],
                    kernel=kernel_facts(prog, "intersect_brute", self._dev))
        return BuildInfo(build_s=time.perf_counter() - t0, accel_bytes=0, compile_s=compile_s,
                         extra=info)

    def _kernel(self, name: str, counters: bool):
        prog, _, _ = self._program(KERNEL_FILE, self._defines(counters))
        return get_kernel(prog, name)

    def _intersect_launch(self, rays: RayBatch, counters: bool):
        if len(rays) == 0 or self._m == 0:
            return None
        outs = [("t", np.float32), ("prim", np.int32), ("u", np.float32), ("v", np.float32)]
        if counters:
            outs += [("tris", np.int32)]
        return self._kernel("intersect_brute", counters), [self._tris, np.uint32(self._m)], outs, None

    def _intersect_result(self, rays: RayBatch, counters: bool, res) -> Hits:
        n = len(rays)
        if res is None:
            hits = Hits.misses(n)
            if counters:
                hits = Hits(hits.t, hits.prim, hits.u, hits.v, None, np.full(n, self._m, np.int32))
            return hits
        return self._hits(*res[:4], None, res[4] if counters else None)

    def _occluded_launch(self, rays: RayBatch):
        if len(rays) == 0 or self._m == 0:
            return None
        return self._kernel("occluded_brute", False), [self._tris, np.uint32(self._m)], [("occ", np.uint8)], None

    def _occluded_result(self, rays: RayBatch, res) -> np.ndarray:
        if res is None:
            return np.zeros(len(rays), bool)
        return res[0].astype(bool)
