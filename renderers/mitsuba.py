"""``mitsuba``: Mitsuba 3 (Dr.Jit) scene ray queries, the second production reference.

The mesh is loaded into a Mitsuba scene in ``build``; ``intersect`` and ``occluded`` pass the
whole ray batch as Dr.Jit arrays to ``ray_intersect_preliminary`` / ``ray_test``, on the CPU
(Dr.Jit's LLVM backend over Mitsuba's bundled Embree 3) or on the GPU (OptiX), and map the
answers onto the contract.

Choices and reasons
- **No files**: the mesh is one ``mi.Mesh(name, vertex_count, face_count)`` filled through
  ``mi.traverse`` from the scene's arrays, inside ``mi.load_dict({"type": "scene", ...})``.
- **Whole arrays in and out**: one contiguous ``mi.Float`` per (N, 3) array, de-interleaved on the
  device with ``dr.unravel``; results come out with ``.numpy()`` and are masked with whole-array
  selects, so nothing is converted per element. On a GPU the host-side numpy preparation and
  the transfers, not the trace, dominate ``intersect``, so its rays/s is an end-to-end figure,
  like every renderer's in the harness.
- **tmin is emulated** as in ``embree``: Mitsuba 3 rays have ``maxt`` but no ``mint``, so a ray is
  traced from ``o + tmin * d`` rounded to float32 with ``maxt = tmax - tmin``, tmin is added back
  and the result clamped into [tmin, tmax]; hence ``exact_tmin=False``. An infinite tmax becomes
  the largest float32.
- **Evaluation is forced** (``dr.eval`` + ``dr.sync_thread``) before ``intersect`` / ``occluded``
  return, so the harness times the trace, not a lazy graph.
- **The kernels' own clock**: Dr.Jit's kernel history (``JitFlag.KernelHistory``) is on, and each
  ``*_prepared`` call clears it first and then sums ``execution_time`` over every kernel it
  launched (the OptiX trace and any evaluation kernel beside it). ``kernel_seconds`` returns
  that sum for both variants. On ``cuda_*`` it is also ``device_seconds``, so the harness times
  the traversal on the device's clock like the OpenCL renderers (CUDA events around each
  launch: no launch latency, no host synchronisation), with the host's wall time kept beside
  it. On ``llvm_*`` the kernels run on the host's own threads and the harness keeps the host's
  wall time, like the numba renderers beside it; the kernel sum is stored apart. Timing the
  cuda calls on the host was the earlier choice and was dropped: at a million rays a call is
  well under a millisecond, and a host figure then measured the driver's latency as much as the
  traversal, on a different clock from the OpenCL figures it was tabled beside.
- **JIT compilation in build**: ``build`` traces a warm-up batch (intersect and occlusion, three
  times) and reports that time as ``BuildInfo.compile_s``. Dr.Jit passes array sizes as launch
  parameters, so kernels do not depend on the batch size, but ``dr.kernel_history()`` shows the
  same query's IR in a few equivalent variants between calls; each compiles once, the warm-up
  rounds catch most of them, and a remaining first-call compile lands in the first timing
  repeat, which the harness's median over repeats discards.
- **Kernel cache** in ``$RAYBENCH_CACHE/drjit`` (default ``~/.cache/raybench/drjit``) through
  ``DRJIT_CACHE_DIR``, set before drjit is imported, so Dr.Jit never writes into an unexpected
  folder of the user's home; a warm disk cache makes ``compile_s`` small on later runs.
- **libLLVM** is found by ``renderers._llvm`` (>= 17 only) and passed in ``DRJIT_LIBLLVM_PATH``
  before drjit is imported; the system's LLVM 15 aborts the process ("Cannot select fminimum").
- Mitsuba's (u, v) = ``prim_uv`` are the barycentrics of vertices 1 and 2, the contract's
  convention. ``accel_bytes`` is not exposed by Mitsuba: None (unknown),
  ``extra["accel_bytes_known"]=False``.
- ``Capabilities.device`` is "cpu" (a class attribute, while the variant is chosen per instance),
  "gpu" for ``variant: cuda_ad_rgb`` (``capabilities_for``); the device actually used is in
  ``extra["device"]``.

Parameters
----------
variant : str, default "auto"
    ``llvm_ad_rgb`` (CPU: Dr.Jit's LLVM backend calling Mitsuba's bundled Embree 3),
    ``cuda_ad_rgb`` (GPU: OptiX) or ``auto`` (cuda when a CUDA device and OptiX load, else llvm).
    The resolution is the same function in ``probe`` and in ``__init__``; the variant used is
    ``BuildInfo.extra["variant"]``.
robust : bool, default False
    The scene's ``embree_use_robust_intersections`` (Mitsuba's own default is False). Only the
    llvm variant uses Embree; OptiX ignores it (recorded in ``extra``). On the edge and vertex
    hard cases (``benchmarks/bench_references.py``) llvm with robust=False lets rays escape,
    with robust=True none do.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import os
import sys
import time
from pathlib import Path

import numpy as np

from harness.contract import Availability, BuildInfo, Capabilities, Hits, Param, RayBatch, Renderer
from harness.errors import UserError
from renderers import _llvm
from renderers._tmin import prepare_rays
from scenes.model import Scene

VARIANTS = ("auto", "llvm_ad_rgb", "cuda_ad_rgb")
WARMUP_RAYS = 1024
F32_MAX = float(np.finfo(np.float32).max)


def cache_dir() -> Path:
    """Dr.Jit's kernel cache folder: ``$RAYBENCH_CACHE/drjit`` or ``~/.cache/raybench/drjit``."""
    base = os.environ.get("RAYBENCH_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "raybench")
    return Path(base) / "drjit"


EXTRA_FIX = "pip install 'raybench[mitsuba]'"


def missing_modules() -> list[str]:
    """Which of ``drjit``, ``mitsuba`` cannot be found (``find_spec``: nothing is imported)."""
    import importlib.util

    return [m for m in ("drjit", "mitsuba") if importlib.util.find_spec(m) is None]


def resolve_variant(requested: str) -> tuple[str | None, str, str]:
    """(variant, reason, fix): the Mitsuba variant to use, or None with why not and the fix."""
    if requested not in VARIANTS:
        raise ValueError(f"variant: expected one of {VARIANTS}, got {requested!r}")
    if requested in ("cuda_ad_rgb", "auto"):
        ok, reason, fix = _llvm.cuda_optix_status()
        if ok:
            return "cuda_ad_rgb", "", ""
        if requested == "cuda_ad_rgb":
            return None, f"cuda_ad_rgb: {reason}", fix
    look = _llvm.find_libllvm()
    if look.path is None:
        return None, look.reason, look.fix
    return "llvm_ad_rgb", "", ""


def import_mitsuba(variant: str):
    """Import drjit + mitsuba with the environment they read at import, and select ``variant``."""
    if "drjit" not in sys.modules:
        if variant.startswith("llvm"):
            look = _llvm.find_libllvm()
            if look.path is None:
                raise UserError(f"mitsuba: unavailable: {look.reason} — {look.fix}")
            os.environ[_llvm.ENV] = look.path
        cdir = cache_dir()
        cdir.mkdir(parents=True, exist_ok=True)
        os.environ.setdefault("DRJIT_CACHE_DIR", str(cdir))
    import drjit as dr
    import mitsuba as mi

    if mi.variant() != variant:
        mi.set_variant(variant)
    mi.set_log_level(mi.LogLevel.Warn)
    return dr, mi


@dataclass(frozen=True)
class _Prepared:
    """Rays in Dr.Jit arrays: ``ray`` (None when no ray can hit), the numpy batch they came from,
    the valid rays' indices (None = all) and whether tmin is emulated by shifted origins."""

    rays: RayBatch
    idx: np.ndarray | None
    ray: object
    shifted: bool


class Mitsuba(Renderer):
    __doc__ = __doc__  # the module docstring lists the parameters; `raybench renderers -v` prints it
    name = "mitsuba"
    capabilities = Capabilities(robust_watertight=False, counters=False, device="cpu",
                                float64=False, exact_tmin=False)
    PARAMS = {
        "variant": Param(str, "auto", "llvm_ad_rgb | cuda_ad_rgb | auto (cuda if usable, else llvm)",
                         choices=VARIANTS),
        "robust": Param(bool, False, "scene flag embree_use_robust_intersections (llvm only)"),
    }

    @classmethod
    def capabilities_for(cls, params) -> Capabilities:
        """``variant: cuda_ad_rgb`` is a GPU cell; 'auto' stays "cpu" here (it may pick either, and
        the variant used is in ``extra``)."""
        if str(params.get("variant", "auto")).startswith("cuda"):
            return dataclasses.replace(cls.capabilities, device="gpu")
        return cls.capabilities

    def __init__(self, **params):
        super().__init__(**params)
        missing = missing_modules()
        if missing:
            raise UserError(f"mitsuba: unavailable: the mitsuba extra is not installed "
                            f"(no module {missing[0]!r}) — {EXTRA_FIX}")
        variant, reason, fix = resolve_variant(self.params["variant"])
        if variant is None:
            raise UserError(f"mitsuba: unavailable: {reason} — {fix}")
        self.variant = variant
        self._scene = None
        self._empty = True

    @classmethod
    def probe(cls) -> Availability:
        # The optional extra first: without it the libLLVM checks below would blame the system.
        missing = missing_modules()
        if missing:
            return Availability(False, f"the mitsuba extra is not installed (no module {missing[0]!r})",
                                EXTRA_FIX)
        variant, reason, fix = resolve_variant(cls.PARAMS["variant"].default)
        if variant is None:
            return Availability(False, reason, fix)
        # Runs in the registry's subprocess: a backend abort kills only the probe.
        try:
            dr, mi = import_mitsuba(variant)
        except ImportError as exc:
            first = str(exc).splitlines()[0][:160]
            if variant.startswith("llvm"):
                lib = os.environ.get(_llvm.ENV, "")
                return Availability(False, f"Dr.Jit could not load libLLVM {lib} ({first})",
                                    f"point {_llvm.ENV} at a working libLLVM >= {_llvm.MIN_LLVM} "
                                    "(e.g. apt-get install libllvm19)")
            return Availability(False, f"{variant} does not initialise ({first})",
                                "check the NVIDIA driver, or use variant llvm_ad_rgb")
        m = Mitsuba(variant=variant)
        tri = Scene("probe", np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32),
                    np.array([[0, 1, 2]], np.int32), np.full(3, 0.5, np.float32),
                    _probe_camera())
        m.build(tri)
        hits = m.intersect(RayBatch.make([[0.25, 0.25, 1.0]], [[0.0, 0.0, -1.0]]))
        if hits.prim[0] != 0 or abs(float(hits.t[0]) - 1.0) > 1e-5:
            return Availability(False, f"{variant} traced a test ray wrongly (t={hits.t[0]})",
                                "reinstall mitsuba and drjit")
        return Availability(True, detail=f"{variant}, mitsuba {mi.__version__}, drjit {dr.__version__}")

    # ------------------------------------------------------------------ build

    def build(self, scene: Scene) -> BuildInfo:
        dr, mi = import_mitsuba(self.variant)
        t0 = time.perf_counter()
        self._empty = scene.n_triangles == 0
        self._scene = None
        if not self._empty:
            v = np.ascontiguousarray(scene.vertices, np.float32)
            f = np.ascontiguousarray(scene.faces, np.uint32)
            mesh = mi.Mesh("raybench", len(v), len(f))
            params = mi.traverse(mesh)
            params["vertex_positions"] = mi.Float(v.reshape(-1))
            params["faces"] = mi.UInt32(f.reshape(-1))
            params.update()
            self._scene = mi.load_dict({"type": "scene", "mesh": mesh,
                                        "embree_use_robust_intersections": self.params["robust"]})
        build_s = time.perf_counter() - t0
        compile_s = 0.0
        if not self._empty:
            # Warm-up: compiles (or loads from the disk cache) the trace kernels once, here,
            # so intersect()/occluded() timings are warm. See the module docstring.
            lo, hi = scene.bounds()
            centre = (lo + hi) / 2
            rng = np.random.default_rng(0)
            dirs = rng.normal(size=(WARMUP_RAYS, 3))
            warm = RayBatch.make(np.broadcast_to(centre, (WARMUP_RAYS, 3)), dirs,
                                 tmin=np.where(np.arange(WARMUP_RAYS) % 2 == 0, 0.0, 1e-3))
            t1 = time.perf_counter()
            for _ in range(3):
                self.intersect(warm)
                self.occluded(warm)
            compile_s = time.perf_counter() - t1
        return BuildInfo(build_s=build_s, accel_bytes=None, compile_s=compile_s, extra={
            "variant": self.variant, "device": "gpu" if self.variant.startswith("cuda") else "cpu",
            "robust": bool(self.params["robust"]) if self.variant.startswith("llvm") else None,
            "mitsuba": mi.__version__, "drjit": dr.__version__,
            "libllvm": os.environ.get(_llvm.ENV) if self.variant.startswith("llvm") else None,
            "kernel_cache": os.environ.get("DRJIT_CACHE_DIR"), "accel_bytes_known": False,
            "tmin": "emulated (origin offset)",
            "threads": int(dr.thread_count()) if hasattr(dr, "thread_count") else None})

    # ------------------------------------------------------------------ tracing

    def _rays(self, org, d, maxt):
        dr, mi = import_mitsuba(self.variant)
        # One contiguous copy per array; the (N, 3) -> SoA de-interleave runs on the device
        # (dr.unravel gathers), not as a strided numpy transpose on the host.
        o_flat = mi.Float(np.ascontiguousarray(org, np.float32).reshape(-1))
        d_flat = mi.Float(np.ascontiguousarray(d, np.float32).reshape(-1))
        ray = mi.Ray3f(dr.unravel(mi.Point3f, o_flat), dr.unravel(mi.Vector3f, d_flat))
        ray.maxt = mi.Float(np.minimum(maxt, np.float32(F32_MAX)))
        # Evaluate the inputs first, so the trace kernel reads evaluated buffers only.
        dr.make_opaque(ray)
        return dr, mi, ray

    def _select(self, rays: RayBatch):
        org, maxt, valid, shifted = prepare_rays(rays.origins, rays.directions, rays.tmin, rays.tmax)
        # Zero-length directions: Embree and OptiX disagree on them; the contract says miss.
        d = rays.directions
        valid &= (d[:, 0] != 0) | (d[:, 1] != 0) | (d[:, 2] != 0)
        if valid.all():
            return None, org, d, maxt, shifted
        idx = np.flatnonzero(valid)
        return idx, org[idx], d[idx], maxt[idx], shifted

    # Phases: ``prepare`` marshals numpy rays into evaluated Dr.Jit arrays (the tmin emulation
    # and zero-direction masking included), the ``*_prepared`` calls trace them and evaluate the
    # results on the device, ``fetch_*`` bring them back to numpy and apply the contract's miss
    # convention. ``intersect``/``occluded`` are exactly the three in a row.

    def prepare(self, rays: RayBatch, slot: str = "rays"):
        n = len(rays)
        if self._empty or n == 0:
            return _Prepared(rays, None, None, False)
        idx, org, d, maxt, shifted = self._select(rays)
        if len(org) == 0:
            return _Prepared(rays, idx, None, shifted)
        dr, _, ray = self._rays(org, d, maxt)
        # make_opaque queues the uploads and the de-interleave; wait for them here, so the
        # traversal's clock does not start with the transfer still running on the device
        dr.sync_thread()
        return _Prepared(rays, idx, ray, shifted)

    def _kernels_start(self):
        """Start a timed call: kernel history on and emptied, so the sum after it holds only the
        call's own launches (``prepare``'s uploads and the warm-up stay out)."""
        dr, _ = import_mitsuba(self.variant)
        if not dr.flag(dr.JitFlag.KernelHistory):
            dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history_clear()
        return dr

    @staticmethod
    def _kernels_seconds(dr) -> float:
        """Seconds of every kernel launched since ``_kernels_start`` (Dr.Jit reports
        ``execution_time`` in milliseconds; reading the history also empties it)."""
        return sum(float(k.get("execution_time", 0.0)) for k in dr.kernel_history()) * 1e-3

    def intersect_prepared(self, prepared, counters: bool = False):
        if prepared.ray is None:
            return (prepared, None, 0.0)
        dr = self._kernels_start()
        pi = self._scene.ray_intersect_preliminary(prepared.ray)
        ok = pi.is_valid()
        dr.eval(pi.t, pi.prim_index, pi.prim_uv, ok)
        dr.sync_thread()
        return (prepared, (pi, ok), self._kernels_seconds(dr))

    def device_kind(self) -> str:
        return "gpu" if self.variant.startswith("cuda") else "cpu"

    def kernel_seconds(self, result) -> float:
        """The summed kernel-history seconds of the ``*_prepared`` call that returned ``result``
        (0 when no kernel ran), for either variant."""
        return result[-1]

    def device_seconds(self, result) -> float | None:
        """``kernel_seconds`` on ``cuda_*`` (the GPU's own clock); None on ``llvm_*``, whose
        kernels run on the host's threads, so the harness keeps the host's wall time."""
        return self.kernel_seconds(result) if self.variant.startswith("cuda") else None

    def fetch_hits(self, result) -> Hits:
        prepared, res, _ = result
        rays, idx = prepared.rays, prepared.idx
        out = Hits.misses(len(rays))
        if res is None:
            return out
        pi, ok = res
        hit = ok.numpy().astype(bool)
        t = pi.t.numpy()
        uv = pi.prim_uv.numpy()  # (2, K)
        u, v = uv[0], uv[1]
        prim = pi.prim_index.numpy()
        if prepared.shifted:
            tmin = rays.tmin if idx is None else rays.tmin[idx]
            tmax = rays.tmax if idx is None else rays.tmax[idx]
            t = np.clip(t.astype(np.float64) + tmin, tmin, tmax)
        # Whole-array selects instead of gather/scatter: misses carry garbage t/uv from Dr.Jit.
        with np.errstate(invalid="ignore"):
            good = hit & np.isfinite(t) & np.isfinite(u) & np.isfinite(v)
        t = np.where(good, t, np.inf).astype(np.float32)
        prim = np.where(good, prim.astype(np.int32), np.int32(-1))
        u = np.where(good, u, 0).astype(np.float32)
        v = np.where(good, v, 0).astype(np.float32)
        if idx is None:
            return Hits(t, prim, u, v)
        out.t[idx], out.prim[idx], out.u[idx], out.v[idx] = t, prim, u, v
        return out

    def occluded_prepared(self, prepared):
        if prepared.ray is None:
            return (prepared, None, 0.0)
        dr = self._kernels_start()
        occ = self._scene.ray_test(prepared.ray)
        dr.eval(occ)
        dr.sync_thread()
        return (prepared, occ, self._kernels_seconds(dr))

    def fetch_occluded(self, result) -> np.ndarray:
        prepared, occ, _ = result
        out = np.zeros(len(prepared.rays), bool)
        if occ is None:
            return out
        got = occ.numpy().astype(bool)
        if prepared.idx is None:
            out[:] = got
        else:
            out[prepared.idx] = got
        return out

    def intersect(self, rays: RayBatch, counters: bool = False) -> Hits:
        return self.fetch_hits(self.intersect_prepared(self.prepare(rays)))

    def occluded(self, rays: RayBatch) -> np.ndarray:
        return self.fetch_occluded(self.occluded_prepared(self.prepare(rays)))

    def close(self) -> None:
        self._scene = None


def _probe_camera():
    from scenes.model import Camera

    return Camera(eye=[0.25, 0.25, 2.0], look_at=[0.25, 0.25, 0.0], width=4, height=4)
