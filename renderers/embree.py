"""``embree``: Intel Embree 4 through ``embreex``, the production CPU reference.

The scene goes into one Embree BVH in ``build``; ``intersect`` and ``occluded`` hand ray chunks to
a thread pool whose workers call embreex's one-ray queries (``rtcIntersect1`` / ``rtcOccluded1``),
and the answers are mapped onto the contract (tmin, miss values, barycentrics).

Choices and reasons
- **A thread pool over ray chunks**: embreex loops over rays serially but releases the GIL while
  it does, so threads give a fair all-core Embree figure; ``threads=1`` traces in the calling
  thread for the single-thread one. Chunks are sized to the thread count (``chunk_spans``), so
  a batch of a few tens of thousands of rays still keeps every core busy, and the batch is
  prepared for Embree once, before the chunks (``_prepared``), so the workers hold the GIL only
  around the embreex call and the mapping of its answers.
- **One ray per query**: embreex exposes only ``rtcIntersect1`` / ``rtcOccluded1``, so this
  reference is Embree's single-ray path, not its packet queries (``rtcOccluded4/8/16``), which
  Mitsuba's LLVM variants use through their own copy of Embree. On coherent rays (camera tiles,
  shadow rays to one light) the packets are the faster Embree, so a structure matched against
  this reference is not yet matched against Embree at its best; ``benchmarks/bench_bvh.py``'s
  shadow-ray section times both ("embree" and "mitsuba ray_test").
- **Robust by default** (``RTC_SCENE_FLAG_ROBUST``, embreex 4's own default): it avoids
  optimisations that lose accuracy, and ``benchmarks/bench_references.py`` finds it lets no ray
  escape on the edge and vertex hard cases where ``robust=False`` leaks. Embree's maintainers say
  rays through exact shared vertices can still miss, so ``Capabilities.robust_watertight`` stays
  False and the suite measures the miss rate instead of assuming zero.
- **tmin is emulated**: embreex fixes ``tnear = 0``. A ray with tmin > 0 is traced from
  ``o + tmin * d`` (computed in float64, rounded to float32) with ``tfar = tmax - tmin``, and
  ``tmin`` is added back to the returned t, clamped into [tmin, tmax] so the rounded origin cannot
  report a t outside the ray's interval. Hits within about one float32 ULP of tmin may be kept or
  lost, hence ``exact_tmin=False``. Rays with tmin == 0 are traced unchanged.
- Embree's (u, v) are the barycentric weights of vertices 1 and 2, the contract's convention
  (point = (1-u-v) p0 + u p1 + v p2): no remapping.
- embreex overwrites the ``dists`` array it is given with the hit distances, so every call gets a
  fresh tfar array: the caller's rays are never mutated.
- Rays that cannot hit anything (NaN/inf components, empty interval tmin > tmax) never reach
  Embree; they are misses. Outputs are sanitised so a miss is exactly t=inf, prim=-1, u=v=0.
- embreex does not report the BVH's size, so ``accel_bytes`` is None (unknown) and
  ``extra["accel_bytes_known"]`` is False; no counters (``counters=False``).

Parameters
----------
threads : int, default 0
    Worker threads tracing ray chunks; 0 = ``os.cpu_count()``, 1 = the calling thread only.
robust : bool, default True
    Build the scene with ``RTC_SCENE_FLAG_ROBUST``; ``BuildInfo.extra["robust"]`` records the mode.
"""
from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from harness.contract import BuildInfo, Capabilities, Hits, Param, RayBatch, Renderer
from renderers._tmin import prepare_rays
from scenes.model import Scene

# Rays per task: at most CHUNK_RAYS, so the per-call Python overhead of embreex (array
# allocation, buffer checks) is negligible; fewer where that leaves a thread fewer than
# CHUNKS_PER_THREAD tasks, down to MIN_CHUNK_RAYS (``chunk_spans``).
CHUNK_RAYS = 16384
MIN_CHUNK_RAYS = 2048
CHUNKS_PER_THREAD = 2


def chunk_spans(n: int, threads: int) -> list[tuple[int, int]]:
    """[start, end) spans covering rays 0..n in order, for ``threads`` workers: CHUNK_RAYS rays
    each where that gives every thread CHUNKS_PER_THREAD spans, else as many rays as do (not
    below MIN_CHUNK_RAYS). A fixed 16384 rays left cores idle on machines of many: a 512²
    image's shadow rays on the dragon, about 67,000 rays, made five spans, work for five of
    sixteen threads. Two spans per thread rather than more keep two-core runs as they were (four
    spans per thread traced no faster there: each span costs a pool task and a few numpy
    calls)."""
    size = CHUNK_RAYS
    if threads > 1:
        size = min(CHUNK_RAYS, max(MIN_CHUNK_RAYS, -(-n // (threads * CHUNKS_PER_THREAD))))
    return [(i, min(i + size, n)) for i in range(0, n, size)]


def _prepared(rays: RayBatch):
    """The whole batch made ready for Embree once, in the calling thread (``prepare_rays``:
    tmin emulated by moving origins; rays that cannot hit left out): (origins, directions, tfar,
    idx, shifted), ``idx`` the batch indices of the rays kept, or None when all are. Chunks then
    index these arrays, so a worker's Python work is the embreex call and its answers. Each
    chunk preparing its own slice, as first, held the GIL for a dozen numpy calls per chunk, and
    on a machine of many cores the workers queued for it (``reports/bvh``); the whole batch
    takes one vectorised pass here. The answers' mapping (``intersect``) stays in the chunks:
    done once for the batch, it would run on one core where two now share it."""
    org, tfar, valid, shifted = prepare_rays(rays.origins, rays.directions, rays.tmin, rays.tmax)
    d = rays.directions
    if valid.all():
        return org, d, tfar, None, shifted
    idx = np.flatnonzero(valid)
    return (np.ascontiguousarray(org[idx]), np.ascontiguousarray(d[idx]), tfar[idx], idx, shifted)


def _embreex():
    from embreex import mesh_construction, rtcore_scene

    return rtcore_scene, mesh_construction


class Embree(Renderer):
    __doc__ = __doc__  # the module docstring lists the parameters; `raybench renderers -v` prints it
    name = "embree"
    capabilities = Capabilities(robust_watertight=False, counters=False, device="cpu",
                                float64=False, exact_tmin=False)
    PARAMS = {
        "threads": Param(int, 0, "worker threads over ray chunks; 0 = os.cpu_count()", minimum=0),
        "robust": Param(bool, True, "RTC_SCENE_FLAG_ROBUST (embreex 4 default)"),
    }

    def __init__(self, **params):
        super().__init__(**params)
        self._scene = None
        self._empty = True
        self._pool: ThreadPoolExecutor | None = None
        self._threads = self.params["threads"] or (os.cpu_count() or 1)

    @classmethod
    def probe(cls):
        from harness.contract import Availability

        try:
            import embreex  # noqa: F401

            _embreex()
        except Exception as exc:  # noqa: BLE001 - report any import failure as unavailability
            return Availability(False, f"embreex does not import ({type(exc).__name__}: {exc})",
                                "pip install embreex")
        from importlib.metadata import version

        return Availability(True, detail=f"embreex {version('embreex')}")

    # ------------------------------------------------------------------ build

    def build(self, scene: Scene) -> BuildInfo:
        rtcore_scene, mesh_construction = _embreex()
        t0 = time.perf_counter()
        self._empty = scene.n_triangles == 0
        self._scene = None
        if not self._empty:
            emb = rtcore_scene.EmbreeScene(robust=self.params["robust"])
            mesh_construction.TriangleMesh(emb, np.ascontiguousarray(scene.vertices, np.float32),
                                           np.ascontiguousarray(scene.faces, np.int32))
            # embreex commits the scene lazily on the first run(); do it here, once, so the
            # commit (the BVH build) is timed as build and threads never race to commit.
            one = np.zeros((1, 3), np.float32)
            emb.run(one, np.array([[0.0, 0.0, 1.0]], np.float32), dists=np.zeros(1, np.float32))
            self._scene = emb
        build_s = time.perf_counter() - t0
        if self._threads > 1 and self._pool is None:
            self._pool = ThreadPoolExecutor(self._threads, thread_name_prefix="raybench-embree")
        from importlib.metadata import version

        return BuildInfo(build_s=build_s, accel_bytes=None, compile_s=0.0, extra={
            "robust": bool(self.params["robust"]), "threads": self._threads,
            "embreex": version("embreex"), "accel_bytes_known": False,
            "tmin": "emulated (origin offset)"})

    # ------------------------------------------------------------------ tracing

    def _map(self, fn, n: int) -> None:
        spans = chunk_spans(n, self._threads if self._pool is not None else 1)
        if self._pool is None or len(spans) == 1:
            for a, b in spans:
                fn(a, b)
        else:
            # Every chunk prepares, traces and scatters its own slice (disjoint writes), so the
            # numpy pre/post-processing runs in parallel too, not only Embree.
            for f in [self._pool.submit(fn, a, b) for a, b in spans]:
                f.result()

    def intersect(self, rays: RayBatch, counters: bool = False) -> Hits:
        n = len(rays)
        out = Hits.misses(n)
        if self._empty or n == 0:
            return out
        scene = self._scene
        org, d, tfar, idx, shifted = _prepared(rays)
        tmin, tmax = rays.tmin, rays.tmax

        def work(a, b):
            # run() writes the hit distances into its dists argument: tfar is a fresh array.
            r = scene.run(org[a:b], d[a:b], dists=tfar[a:b], query="INTERSECT", output=True)
            prim = r["primID"]
            hit = prim >= 0
            pos = a + np.flatnonzero(hit)
            if idx is not None:
                pos = idx[pos]
            t = r["tfar"][hit]
            if shifted:
                t = np.clip(t.astype(np.float64) + tmin[pos], tmin[pos], tmax[pos]).astype(np.float32)
            u, v = r["u"][hit], r["v"][hit]
            # A NaN here would be an Embree bug on a degenerate ray: keep the contract (no NaN).
            ok = np.isfinite(t) & np.isfinite(u) & np.isfinite(v)
            if not ok.all():
                pos, t, u, v, prim_h = pos[ok], t[ok], u[ok], v[ok], prim[hit][ok]
            else:
                prim_h = prim[hit]
            out.t[pos] = t
            out.prim[pos] = prim_h
            out.u[pos] = u
            out.v[pos] = v

        self._map(work, len(tfar))
        return out

    def occluded(self, rays: RayBatch) -> np.ndarray:
        n = len(rays)
        out = np.zeros(n, bool)
        if self._empty or n == 0:
            return out
        scene = self._scene
        org, d, tfar, idx, _ = _prepared(rays)
        got = out if idx is None else np.zeros(len(tfar), bool)

        def work(a, b):
            # OCCLUDED returns the geometry id of a blocker, or -1 (RTC_INVALID_GEOMETRY_ID).
            got[a:b] = scene.run(org[a:b], d[a:b], dists=tfar[a:b], query="OCCLUDED") != -1

        self._map(work, len(tfar))
        if idx is not None:
            out[idx] = got
        return out

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        self._scene = None
