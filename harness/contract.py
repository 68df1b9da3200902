"""The renderer contract: the one small interface every raybench renderer implements.

    build(scene) -> BuildInfo        make the acceleration structure (timed by the caller)
    intersect(rays) -> Hits          closest hit in [tmin, tmax]   (pbrt-v4 ``Intersect``)
    occluded(rays) -> (N,) bool      any hit in [tmin, tmax]       (pbrt-v4 ``IntersectP``)

plus the class attributes ``name``, ``capabilities``, ``PARAMS`` and ``EXPECTED_FAILURES`` (and,
optionally, ``capabilities_for(params)`` and ``CONFORMANCE_VARIANTS`` for parameter-dependent modes).

Rules every renderer keeps (each is checked by the conformance kit, ``harness.testing``):
- ``build`` twice gives the same hits; ``rays`` are never mutated.
- A miss is ``t = inf``, ``prim = -1``, ``u = v = 0``.
- Results do not depend on batch size or ray order (rays are independent).
- ``occluded(r)`` is True exactly when ``intersect(r)`` finds a hit with tmin <= t <= tmax.
- No NaN in any output, whatever the input rays (zero direction components included).

Renderers never shade, never time themselves and never write files: the harness does that once
for all of them. This module imports numpy, ``scenes`` and ``harness.errors``.

Phases (optional, for renderers that keep rays and results in memory of their own — Dr.Jit
arrays, OpenCL buffers, device memory). The harness times each phase apart, so a figure says
what it measures:

    prepare(rays, slot) -> P          transfer in: numpy -> the renderer's memory   (transfer_s)
    intersect_prepared(P) -> R        closest hit of prepared rays, results left in
                                      the renderer's memory; returns once they are
                                      complete (devices synchronised)               (traverse_s)
    occluded_prepared(P) -> R         any hit, likewise                             (traverse_s)
    fetch_hits(R) -> Hits             transfer out: results -> numpy               (transfer_s)
    fetch_occluded(R) -> (N,) bool    likewise                                      (transfer_s)
    device_seconds(R) -> float|None   optional: the device's own clock for the call
                                      that returned R (OpenCL profiling events)
    kernel_seconds(R) -> float|None   optional: the renderer's kernels alone for that
                                      call, by their own clock, also where that clock is
                                      not the traversal's (Dr.Jit's kernel history on
                                      the CPU); defaults to device_seconds

Clocks: ``traverse_s`` is the device's clock where the renderer has one (``device_seconds``
returns a number for both traversal calls of a repeat), else the host's wall time of the
``*_prepared`` calls; the cell says which in ``traverse_clock`` and keeps the host figure in
``traverse_wall_s`` either way. Why: on a GPU a launch and its synchronisation add a fixed
latency per call, comparable to the traversal of a whole image's rays, so the host clock
measures the driver as much as the structure; the host figure stays beside it for end-to-end
reasoning. Renderers whose device work is not visible to a clock of their own (Dr.Jit) keep the
host clock, with every input made resident and synchronised in ``prepare``.

``intersect(rays)`` must equal ``fetch_hits(intersect_prepared(prepare(rays)))`` bit for bit,
and ``occluded`` likewise (a conformance check). A renderer that works on numpy arrays directly
(numba, Embree) implements none of them: the defaults pass the batch through, and the harness
then records ``transfer_s = 0`` and ``traverse_s = trace_s``. ``slot`` names the batch (the
harness prepares ``"primary"`` and ``"shadow"`` rays): a renderer may reuse the memory of an
earlier batch of the same slot, never of another slot, so two prepared batches coexist.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from harness.errors import UserError
from scenes.model import Scene

# --------------------------------------------------------------------------- rays and hits


def numba_cache_dir(environ=None) -> str:
    """The folder numba caches raybench's compiled kernels in: ``$NUMBA_CACHE_DIR`` when set,
    else ``<cache>/numba`` where ``<cache>`` is ``$RAYBENCH_CACHE``, ``$XDG_CACHE_HOME/raybench``
    or ``~/.cache/raybench`` (numba's own default writes beside the source: site-packages in an
    installed raybench). Here, in the base module, so the shared pipeline's kernels and the
    renderers' take the same rule (``use_numba_cache_dir``)."""
    import os

    environ = os.environ if environ is None else environ
    if environ.get("NUMBA_CACHE_DIR"):
        return environ["NUMBA_CACHE_DIR"]
    base = environ.get("RAYBENCH_CACHE") or os.path.join(
        environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "raybench")
    return os.path.join(base, "numba")


def use_numba_cache_dir() -> None:
    """Point numba at ``numba_cache_dir()`` before a module's ``@njit(cache=True)`` decorators
    run (numba picks a function's cache folder there); numba imported earlier (a notebook)
    re-reads its environment."""
    import os
    import sys

    os.environ["NUMBA_CACHE_DIR"] = numba_cache_dir()
    if "numba" in sys.modules:
        sys.modules["numba"].core.config.reload_config()


def _check(owner: str, name: str, arr: np.ndarray, shape: tuple, dtypes: tuple) -> None:
    ok_shape = arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape))
    if not ok_shape or arr.dtype not in dtypes or not arr.flags.c_contiguous:
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(
            f"{owner}.{name}: expected {want} {'/'.join(str(np.dtype(d)) for d in dtypes)} "
            f"C-contiguous, got {arr.shape} {arr.dtype}"
            f"{'' if arr.flags.c_contiguous else ' non-contiguous'}"
        )


@dataclass(frozen=True)
class RayBatch:
    """Structure-of-arrays ray batch.

    origins : (N, 3) float32, world units
    directions : (N, 3) float32, need not be normalised; t is measured in units of |direction|
    tmin, tmax : (N,) float32, the valid parametric interval [tmin, tmax]
    width : int, a layout hint, 0 (none) by default. ``width > 0`` says that the rays are the
        pixels of a row-major image ``width`` pixels wide (ray r is pixel (r // width,
        r % width); N is a multiple of width), as camera rays are. A renderer may use it to
        group rays that are neighbours on screen (kd-cpu's 4×4 packets); answers must not
        depend on it. ``subset`` drops it (the picked rays form no image).
    """

    origins: np.ndarray
    directions: np.ndarray
    tmin: np.ndarray
    tmax: np.ndarray
    width: int = 0

    def __post_init__(self):
        n = self.origins.shape[0] if self.origins.ndim == 2 else None
        _check("RayBatch", "origins", self.origins, (None, 3), (np.float32,))
        _check("RayBatch", "directions", self.directions, (n, 3), (np.float32,))
        _check("RayBatch", "tmin", self.tmin, (n,), (np.float32,))
        _check("RayBatch", "tmax", self.tmax, (n,), (np.float32,))
        w = self.width
        if not isinstance(w, (int, np.integer)) or isinstance(w, bool) or w < 0 or (w and len(self) % w):
            raise ValueError(f"RayBatch.width: expected 0 or a positive divisor of the ray count "
                             f"{len(self)}, got {w!r}")

    @classmethod
    def make(cls, origins, directions, tmin=0.0, tmax=np.inf) -> "RayBatch":
        """Convenience constructor: converts to float32 C-contiguous and broadcasts tmin/tmax."""
        o = np.ascontiguousarray(np.asarray(origins, dtype=np.float32).reshape(-1, 3))
        d = np.ascontiguousarray(np.asarray(directions, dtype=np.float32).reshape(-1, 3))
        if len(o) == 1 and len(d) > 1:
            o = np.ascontiguousarray(np.broadcast_to(o, d.shape))
        n = len(o)
        lo = np.ascontiguousarray(np.broadcast_to(np.asarray(tmin, np.float32), (n,)))
        hi = np.ascontiguousarray(np.broadcast_to(np.asarray(tmax, np.float32), (n,)))
        return cls(o, d, lo, hi)

    def __len__(self) -> int:
        return int(self.origins.shape[0])

    def subset(self, index) -> "RayBatch":
        """Rays at ``index`` (slice, int array or bool mask), copied C-contiguous."""
        pick = lambda a: np.ascontiguousarray(a[index])  # noqa: E731
        return RayBatch(pick(self.origins), pick(self.directions), pick(self.tmin), pick(self.tmax))

    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(origins, directions, tmin, tmax) as read-only views, for a compiled kernel.

        numba compiles one specialisation per combination of the arrays' writeable flags, and
        callers hand over both kinds (``make`` gives a read-only tmin for one ray, tests freeze
        their rays to prove they are not written): views of one kind keep it to one compile
        per kernel. The views share memory with the batch; nothing is copied."""
        def view(a):
            a = a.view()
            a.flags.writeable = False
            return a
        return view(self.origins), view(self.directions), view(self.tmin), view(self.tmax)

    def copy(self) -> "RayBatch":
        return RayBatch(self.origins.copy(), self.directions.copy(), self.tmin.copy(), self.tmax.copy(),
                        self.width)


@dataclass(frozen=True)
class Hits:
    """Closest-hit results, one entry per ray.

    t : (N,) float32 (float64 for float64 renderers), inf on miss
    prim : (N,) int32 triangle index, -1 on miss
    u, v : (N,) float32 barycentrics of the hit (point = (1-u-v) p0 + u p1 + v p2), 0 on miss
    nodes, tris : (N,) int32 or None, optional per-ray counters (nodes visited, triangles tested)
    boxes : (N,) int32 or None, optional per-ray counter of bounding-box (slab) tests, for
        structures that test boxes (a BVH2 one per node visited, a wide BVH one per child slot
        of each node visited); None where there are none to count (a KD-tree's steps are split
        planes, counted as nodes)
    """

    t: np.ndarray
    prim: np.ndarray
    u: np.ndarray
    v: np.ndarray
    nodes: np.ndarray | None = None
    tris: np.ndarray | None = None
    boxes: np.ndarray | None = None

    def __post_init__(self):
        n = self.t.shape[0] if self.t.ndim == 1 else None
        _check("Hits", "t", self.t, (None,), (np.float32, np.float64))
        _check("Hits", "prim", self.prim, (n,), (np.int32,))
        _check("Hits", "u", self.u, (n,), (np.float32, np.float64))
        _check("Hits", "v", self.v, (n,), (np.float32, np.float64))
        for name in ("nodes", "tris", "boxes"):
            arr = getattr(self, name)
            if arr is not None:
                _check("Hits", name, arr, (n,), (np.int32,))

    @classmethod
    def misses(cls, n: int, dtype=np.float32) -> "Hits":
        return cls(np.full(n, np.inf, dtype), np.full(n, -1, np.int32), np.zeros(n, dtype), np.zeros(n, dtype))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def hit(self) -> np.ndarray:
        """(N,) bool: the ray hit something."""
        return self.prim >= 0

    @staticmethod
    def concat(parts: list["Hits"]) -> "Hits":
        cat = lambda name: (  # noqa: E731
            None if any(getattr(p, name) is None for p in parts)
            else np.ascontiguousarray(np.concatenate([getattr(p, name) for p in parts]))
        )
        return Hits(cat("t"), cat("prim"), cat("u"), cat("v"), cat("nodes"), cat("tris"), cat("boxes"))


# --------------------------------------------------------------------------- build info


@dataclass(frozen=True)
class BuildInfo:
    """What ``build`` made. Fields that do not apply stay None.

    build_s : wall seconds of the build as measured by the renderer (the harness also times it)
    accel_bytes : bytes of the acceleration structure (nodes + index arrays), 0 for brute force,
        None when the backend does not expose it (Embree, Mitsuba): unknown is not zero
    compile_s : one-off JIT/kernel compilation seconds spent inside build, if known
    extra : renderer-specific facts (device name, driver, robust mode ...), JSON-serialisable
    """

    build_s: float = 0.0
    accel_bytes: int | None = 0
    nodes: int | None = None
    leaves: int | None = None
    empty_leaves: int | None = None
    max_depth: int | None = None
    mean_leaf_tris: float | None = None
    tri_refs: int | None = None
    compile_s: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Capabilities:
    """What a renderer declares about itself; decides which conformance checks run.

    robust_watertight : no leaks through shared edges/vertices of closed meshes
    counters : ``intersect(rays, counters=True)`` fills Hits.nodes / Hits.tris
    device : "cpu" or "gpu" (or "opencl" when the device is chosen at run time)
    float64 : intersection computed in float64
    exact_tmin : honours tmin exactly (False where it is emulated by offsetting origins)
    """

    robust_watertight: bool = False
    counters: bool = False
    device: str = "cpu"
    float64: bool = False
    exact_tmin: bool = True


@dataclass(frozen=True)
class Availability:
    """Whether a renderer can run here. ``reason`` and ``fix`` are one short phrase each."""

    available: bool
    reason: str = ""
    fix: str = ""
    detail: str = ""  # e.g. the device that would be used

    def describe(self) -> str:
        if self.available:
            return "available" + (f" ({self.detail})" if self.detail else "")
        return f"unavailable: {self.reason} — {self.fix}" if self.fix else f"unavailable: {self.reason}"


# --------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class Param:
    """One renderer parameter: type, default, documentation, and its valid range or choices."""

    type: type
    default: Any
    doc: str
    choices: tuple | None = None
    minimum: float | None = None
    maximum: float | None = None
    nullable: bool = False

    def describe_expected(self) -> str:
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        name = {int: "int", float: "number", bool: "bool", str: "string"}.get(self.type, self.type.__name__)
        rng = ""
        if self.minimum is not None and self.maximum is not None:
            rng = f" in [{self.minimum:g}, {self.maximum:g}]"
        elif self.minimum is not None:
            rng = f" ≥ {self.minimum:g}"
        elif self.maximum is not None:
            rng = f" ≤ {self.maximum:g}"
        return f"{name}{rng}" + (" or null" if self.nullable else "")

    def validate(self, value: Any) -> Any:
        """Return the value converted to the parameter's type, or raise ValueError(expected...)."""
        bad = ValueError(f"expected {self.describe_expected()}, got {value!r}")
        if value is None:
            if self.nullable:
                return None
            raise bad
        if self.type is bool:
            if not isinstance(value, bool):
                raise bad
            return value
        if self.type is int:
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise bad
            value = int(value)
        elif self.type is float:
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise bad
            value = float(value)
        elif self.type is str:
            if not isinstance(value, str):
                raise bad
        if self.choices is not None and value not in self.choices:
            raise bad
        if self.minimum is not None and value < self.minimum:
            raise bad
        if self.maximum is not None and value > self.maximum:
            raise bad
        return value


def validate_params(renderer: str, spec: dict[str, Param], params: dict[str, Any]) -> dict[str, Any]:
    """Fill defaults and validate ``params`` against ``spec``; UserError names the bad key."""
    unknown = sorted(set(params) - set(spec))
    if unknown:
        known = ", ".join(sorted(spec)) or "none"
        raise UserError(f"{renderer}: unknown parameter {unknown[0]!r} (known: {known}).")
    out = {}
    for key, p in spec.items():
        try:
            out[key] = p.validate(params[key]) if key in params else p.default
        except ValueError as exc:
            raise UserError(f"{renderer}: parameter {key}: {exc}") from None
    return out


# --------------------------------------------------------------------------- the renderer


class Renderer:
    """Base class of every renderer plugin.

    Subclasses set ``name``, ``capabilities`` and ``PARAMS`` and implement ``build``,
    ``intersect`` and ``occluded``. ``self.params`` holds the validated parameters.
    ``probe`` may import heavy backends: the registry calls it in a subprocess, because some
    backends (LLVM, OpenCL drivers) abort the whole process when they fail.
    """

    name: ClassVar[str] = ""
    capabilities: ClassVar[Capabilities] = Capabilities()
    PARAMS: ClassVar[dict[str, Param]] = {}
    # {"check_<name>": "reason"}: known gaps, run as strict xfails by the conformance suite.
    EXPECTED_FAILURES: ClassVar[dict[str, str]] = {}
    # Parameter sets the conformance suite runs, each under its own test id (``naive`` adds
    # ``{"robust": True}``, id ``naive(robust=True)-check_...``); ``{}`` is the default instance.
    CONFORMANCE_VARIANTS: ClassVar[list[dict[str, Any]]] = [{}]

    def __init__(self, **params: Any):
        self.params = validate_params(self.name or type(self).__name__, self.PARAMS, params)

    @classmethod
    def capabilities_for(cls, params: dict[str, Any]) -> Capabilities:
        """Capabilities of an instance with these validated params (e.g. a robust mode).

        ``params`` is ``self.params`` (defaults filled in). Default: the class's ``capabilities``;
        a renderer whose parameters change what it guarantees overrides this, and whoever gates
        on capabilities (the conformance suite) asks ``type(r).capabilities_for(r.params)``.
        """
        return cls.capabilities

    @classmethod
    def probe(cls) -> Availability:
        """Can this renderer run here? Default: yes."""
        return Availability(True)

    def build(self, scene: Scene) -> BuildInfo:
        raise NotImplementedError

    def intersect(self, rays: RayBatch, counters: bool = False) -> Hits:
        raise NotImplementedError

    def occluded(self, rays: RayBatch) -> np.ndarray:
        raise NotImplementedError

    # ---- phases (see the module docstring); the defaults suit renderers that trace numpy arrays

    def prepare(self, rays: RayBatch, slot: str = "rays") -> Any:
        """Transfer ``rays`` into the renderer's own memory; the result goes to ``*_prepared``."""
        return rays

    def intersect_prepared(self, prepared: Any, counters: bool = False) -> Any:
        """Closest hits of prepared rays, left in the renderer's memory, complete on return."""
        return self.intersect(prepared, counters)

    def occluded_prepared(self, prepared: Any) -> Any:
        """Any-hit answers of prepared rays, left in the renderer's memory, complete on return."""
        return self.occluded(prepared)

    def fetch_hits(self, result: Any) -> Hits:
        """``intersect_prepared``'s result as Hits in host memory."""
        return result

    def fetch_occluded(self, result: Any) -> np.ndarray:
        """``occluded_prepared``'s result as an (N,) bool array in host memory."""
        return np.asarray(result, bool)

    def device_seconds(self, result: Any) -> float | None:
        """Seconds the device's own clock measured for the ``*_prepared`` call that returned
        ``result`` (e.g. OpenCL profiling events), or None: the harness then uses the host's
        wall time of the call (see "Clocks" in the module docstring)."""
        return None

    def kernel_seconds(self, result: Any) -> float | None:
        """Seconds the renderer's kernels alone took in the ``*_prepared`` call that returned
        ``result``, by their own clock, or None. Stored as ``traverse_kernel_s`` beside
        ``traverse_s`` without changing its clock: a backend whose kernels run on the host's
        threads (Dr.Jit LLVM) keeps the host clock for the traversal, like the numba renderers
        it is compared with, and reports its kernel sum here. Defaults to ``device_seconds``."""
        return self.device_seconds(result)

    def device_kind(self) -> str:
        """"gpu" or "cpu": where the built structure is traversed, which decides whose energy
        counter a cell reads (NVML for a GPU, RAPL for the CPU packages; harness.run.energy).
        Defaults to ``capabilities.device``, and "cpu" where that is chosen at run time
        ("opencl"): a renderer that can run on either says which after ``build``."""
        return "gpu" if self.capabilities.device == "gpu" else "cpu"

    @classmethod
    def has_phases(cls) -> bool:
        """True when the renderer keeps rays in memory of its own (it overrides ``prepare``)."""
        return cls.prepare is not Renderer.prepare

    def close(self) -> None:
        """Release backend resources (devices, contexts). Optional."""

    def __repr__(self) -> str:
        ps = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
        return f"{self.name}({ps})"
