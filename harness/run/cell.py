"""A cell's process: one renderer on one scene, driven by the runner in three steps.

``python -m harness.run.cell --serve`` is a worker: it reads one JSON request a line on stdin
(``setup`` with the cell's spec, ``repeat`` any number of times, ``build`` for one more timed
build, ``finish``) and answers each
with one JSON line on the stdout it was started with (everything else the process prints goes
to stderr). The runner keeps several such workers alive, built and warm, and takes their timed
repeats in interleaved rounds (``measure: rounds``), or drives one worker at a time
(``measure: cells``). ``python -m harness.run.cell SPEC.json RESULT.json`` runs all three steps
at once and writes the result atomically (kept for scripts).

One process per cell, so a renderer that aborts (LLVM, an OpenCL driver), segfaults or hangs
takes only its own cell down; the runner turns a worker that dies without an answer into
``crashed`` and one that overruns its budget into ``timeout``.

What the steps do, and why:
1. ``setup``. The scene: built through ``scenes.library`` (or read from the per-scene cache a
   previous cell wrote, ``harness.run.scene_cache``: .npy arrays and JSON, keyed by the mesh's
   content, never a pickle), resized to the suite's resolution; its float32 precision count
   and offset-to-extent ratio become columns, and a warning in the notes when they are large. A scene larger than the renderer's ``max_triangles`` ends the cell as
   ``skipped``. ``build`` is timed by the harness ``build_repeats`` times: the first build pays
   any JIT or kernel compilation, so ``build_s`` is the median of the later ones and
   ``build_compile_s`` the first one's extra cost (warming a builder on a tiny scene was
   rejected: a compiled specialisation for one scene's sizes need not be the one the next
   scene takes). Rays: the primary rays of ``harness.pipeline.primary_rays`` (for a hard-case
   scene, the case's own ray set); the shadow rays are the reference's (from the per-scene
   cache), so every renderer traces the very same rays. The reference cell computes them from
   its own hits. Then ``warmup`` calls (the first one timed: ``compile_s`` = first - median warm
   trace, plus any BuildInfo.compile_s). A ray-set cell (``CellSpec.ray_set``) traces the set's
   rays of ``harness.run.raysets`` instead, made from the same scene and seed in every cell
   (deterministic, so each worker makes them rather than reading them from a cache), and no
   shadow rays.
2. ``repeat``. One timed trace through the phases of the contract: ``prepare`` (transfer in),
   ``intersect_prepared`` / ``occluded_prepared`` (traversal, results left in the renderer's
   memory), ``fetch_*`` (transfer out). ``trace`` = the whole of it (end to end, numpy in and
   out), ``traverse`` = the two traversal calls, ``transfer`` = the rest. A renderer without
   phases (numpy in, numpy out) has ``transfer = 0`` and ``traverse = trace``. ``traverse`` is
   the device's clock where the renderer has one (``Renderer.device_seconds``), else the host's;
   ``traverse_wall`` is always the host's, and ``transfer`` = trace - traverse_wall.
3. ``finish``. Medians, minima and IQRs of the samples (the raw samples are stored too); one
   timed pass of the full shared pipeline (``render_s``, and ``pipeline_s`` = its shading part:
   shadow-ray generation and shading) gives the image; counters (nodes/triangles per primary
   ray) come from a separate untimed ``intersect(counters=True)``; agreement against the
   reference through ``harness.analyze.metrics``; peak RSS and the structure's bytes. A level
   of detail (``lod_ref_cache`` set) also compares its image with the full mesh's reference
   image: ``lod_psnr`` and ``lod_flip_mean``, the error the coarser mesh costs. The level's own
   reference still gives the usual agreement columns, which check the renderer, not the mesh.
   A ray-set cell has no render pass and no image: its counters and agreement are on its rays.
"""
from __future__ import annotations

import dataclasses
import json
import os
import resource
import sys
import time
import traceback
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.contract import Hits, RayBatch
from harness.run import scene_cache
from harness.run.machine import OthersMeter, StealMeter
from harness.store import safe_io


@dataclass(frozen=True)
class CellSpec:
    """Everything a cell's worker needs, sent by the runner as JSON (``as_dict``/``from_dict``).

    A typed boundary: a key the worker does not know is an error, not a silently ignored typo.
    """

    cell_id: str
    role: str  # "reference" (its hits and shadow rays define the scene's reference) | "cell"
    renderer: str
    params: dict  # the full validated renderer parameters
    scene: dict  # scenes.library.build_scene keyword arguments, "name" included
    scene_cache: str  # per-scene cache folder shared by the cells (harness.run.scene_cache)
    store: str = ""  # the results store folder (images are written under it)
    ref_cache: str = ""  # the reference data of the scene (.npz)
    width: int = 512
    height: int = 512
    shadow: bool = True
    offset: str = "scale-aware"
    repeats: int = 1
    warmup: int = 0
    build_repeats: int = 1
    max_triangles: int | None = None
    probe_detail: str = ""
    reference_note: str | None = None
    parent_pid: int | None = None
    lod_ref_cache: str = ""  # a level of detail: the full mesh's reference data (.npz), else ""
    ray_set: dict | None = None  # {"kind", "count", "seed"} of a rays.sets entry; None: primary rays
    run_id: str = ""  # the run: images are written to images/<run_id>/ so each row keeps its own
    energy: bool = True  # read the device's energy counter over back-to-back traces (harness.run.energy)
    energy_min_s: float = 1.0

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "CellSpec":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"cell spec: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})")
        return cls(**data)


def _write_json_atomic(path: Path, data: dict) -> None:
    safe_io.write_json(path, data, default=_json_default, indent=None)


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _save_npz_atomic(path: Path, **arrays) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with safe_io.atomic_path(path) as tmp:
        np.savez(tmp, **arrays)


def _load_npz(path: Path):
    """A reference file, read without pickle (a planted object array is refused, not run)."""
    return np.load(path, allow_pickle=False)


def _peak_rss_bytes() -> int:
    # Linux reports ru_maxrss in KiB.
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


# --------------------------------------------------------------------------- scene


def _build_scene(spec: CellSpec):
    from scenes import library

    b = spec.scene
    scene = library.build_scene(name=b["name"], generator=b.get("generator"), file=b.get("file"),
                                triangles=b.get("triangles"), seed=b.get("seed", 0),
                                base_dir=b.get("base_dir"), decimate=b.get("decimate"),
                                width=spec.width, height=spec.height, lod=b.get("lod"),
                                max_decompressed_bytes=b.get("max_decompressed_bytes"),
                                **(b.get("params") or {}))
    return scene.replace(name=b["name"], camera=scene.camera.with_resolution(spec.width, spec.height))


def get_scene(spec: CellSpec, made: list | None = None):
    """The cell's scene, from the per-scene cache when a previous cell built it (``made`` gets
    True appended when this call built it)."""
    folder = Path(spec.scene_cache)
    store = Path(spec.store) if spec.store else None
    if store is not None and folder.parent.is_relative_to(store):
        safe_io.ensure_dir(store, *folder.parent.relative_to(store).parts)  # no planted links inside
    else:
        folder.parent.mkdir(parents=True, exist_ok=True)
    def build():
        if made is not None:
            made.append(True)
        return _build_scene(spec)

    return scene_cache.get_scene(folder, build)


def image_dir(spec: CellSpec) -> Path:
    """``<store>/images/<run_id>``: a row's image is the one its run wrote, never a later run's."""
    return safe_io.ensure_dir(spec.store, "images", *([spec.run_id] if spec.run_id else []))


def _hardcase_name(spec: CellSpec) -> str | None:
    """The hard-case name of a ``generator: "hardcase:NAME"`` scene (configs/hardcases.yaml), else None."""
    from scenes import library

    return library.hardcase_name(spec.scene.get("generator"))


def _hardcase(spec: CellSpec):
    from scenes import hardcases, library

    library.check_generator(spec.scene.get("generator"))
    return hardcases.get_case(_hardcase_name(spec))


def cell_rays(spec: CellSpec, scene) -> RayBatch:
    """The cell's rays: its ray set's, a hard case's own rays, else one camera ray per pixel."""
    if spec.ray_set is not None:
        from harness.run import raysets

        return raysets.rays_for(scene, spec.ray_set["kind"], spec.ray_set["count"], spec.ray_set.get("seed", 0))
    if _hardcase_name(spec) is not None:
        # Copied: the case's arrays are cached and shared, and a renderer must not see them mutated.
        return RayBatch(*(np.array(a, copy=True) for a in _hardcase(spec).rays))
    from harness import pipeline

    return pipeline.primary_rays(scene.camera)


# --------------------------------------------------------------------------- reference cache


def _save_reference(path: Path, hits: Hits, shadows, occ: np.ndarray, image: np.ndarray) -> None:
    b = shadows.batch
    _save_npz_atomic(path, t=hits.t, prim=hits.prim, u=hits.u, v=hits.v,
                     s_origins=b.origins, s_directions=b.directions, s_tmin=b.tmin, s_tmax=b.tmax,
                     s_ray_index=shadows.ray_index, s_light_index=shadows.light_index,
                     s_cos_theta=shadows.cos_theta, s_dist2=shadows.dist2, s_tiles=np.int64(shadows.tiles),
                     occluded=np.asarray(occ, bool), image=np.asarray(image, np.float32))


def _load_reference(path: Path):
    from harness.pipeline import ShadowRays

    with _load_npz(path) as z:
        hits = Hits(z["t"], z["prim"], z["u"], z["v"])
        shadows = ShadowRays(RayBatch(z["s_origins"], z["s_directions"], z["s_tmin"], z["s_tmax"]),
                             z["s_ray_index"], z["s_light_index"], z["s_cos_theta"], z["s_dist2"],
                             int(z["s_tiles"]) if "s_tiles" in z.files else 0)
        return hits, shadows, z["occluded"].copy(), z["image"].copy()


def _save_set_reference(path: Path, hits: Hits) -> None:
    _save_npz_atomic(path, t=hits.t, prim=hits.prim, u=hits.u, v=hits.v)


def _load_set_reference(path: Path):
    """A ray set's reference: its hits only (no shadow rays, occlusion or image)."""
    with _load_npz(path) as z:
        return Hits(z["t"], z["prim"], z["u"], z["v"]), None, None, None


def _no_shadows():
    """An empty shadow-ray set (suites with ``rays.shadow: false``)."""
    from harness.pipeline import ShadowRays

    e3, e1 = np.zeros((0, 3), np.float32), np.zeros(0, np.float32)
    return ShadowRays(RayBatch(e3, e3.copy(), e1, e1.copy()), np.zeros(0, np.int64), np.zeros(0, np.int64),
                      np.zeros(0), np.zeros(0))


# --------------------------------------------------------------------------- agreement


def agreement(scene, rays, ref_hits, hits, ref_occ, occ, ref_img, img):
    """Agreement columns against the reference, and the FLIP map (or None)."""
    from harness.analyze import metrics

    out = dict(metrics.ray_agreement(scene, rays, ref_hits, hits))
    out.update(metrics.occlusion_agreement(ref_occ, occ))
    img_cols, flip_map = metrics.image_agreement(ref_img, img)
    out.update(img_cols)
    return out, flip_map


# --------------------------------------------------------------------------- timing


def _stats(samples: list[float]) -> tuple[float, float, float]:
    a = np.asarray(samples, np.float64)
    q1, q3 = np.percentile(a, [25, 75])
    return float(np.median(a)), float(a.min()), float(q3 - q1)


# A timed call longer than this is not measurably disturbed by another process's spinning
# thread pool or by the caches it left behind, so a round's untimed warm call is skipped for it
# (it would only double the time of slow cells such as brute force on large scenes).
WARM_SKIP_S = 0.25
PIPELINE_ROUND_MAX_S = 0.5  # past this, pipeline_s is the render pass's one timing (see _pipeline_round)

SAMPLE_KEYS = ("trace", "traverse", "traverse_wall", "transfer", "intersect", "occluded",
               "traverse_intersect", "traverse_occluded", "traverse_kernel")


class CellRun:
    """One cell's state across ``setup``, ``repeat`` (any number of times), ``finish`` (see the module docstring)."""

    def __init__(self, spec: CellSpec):
        self.spec = spec
        self.out: dict = {"status": "ok", "error": "", "notes": ""}
        self.notes: list[str] = []
        self.samples: dict[str, list[float]] = {k: [] for k in SAMPLE_KEYS}
        self.steal = StealMeter()  # CPU time the hypervisor took during the timed repeats
        self.others = OthersMeter()  # CPU time other processes took during them
        self.renderer = None
        self.hits = None
        self.occ = None
        self.first = None
        self.pipeline_samples: list[float] = []
        self.pipeline_slow = False

    # ---- 1. setup

    def setup(self) -> dict:
        """Scene, timed builds, rays, warmup. Returns ``{"status": ...}`` (``skipped`` ends it)."""
        from harness import registry

        spec, out = self.spec, self.out
        made: list = []
        scene = self.scene = get_scene(spec, made)
        # the process's high-water mark after each phase (ru_maxrss only grows): what making or
        # loading the scene, then building, then tracing took at most
        out["scene_made"] = bool(made)
        out["triangles"] = scene.n_triangles
        out["degenerate_f32"] = int(scene.degenerate_f32)
        out["offset_extent"] = float(scene.offset_to_extent())
        out["peak_rss_scene_bytes"] = _peak_rss_bytes()  # the scene's checks above included
        warning = scene.precision_warning(out["offset_extent"])
        if warning:
            self.notes.append(warning)
        limit = spec.max_triangles
        if limit is not None and scene.n_triangles > limit:
            out.update(status="skipped",
                       error=f"{scene.n_triangles} triangles > max_triangles {limit} for this renderer")
            return {"status": "skipped"}

        renderer = self.renderer = registry.create(spec.renderer, spec.params)
        self.caps = type(renderer).capabilities_for(renderer.params)  # a robust mode may add guarantees
        self.phases = type(renderer).has_phases()
        self.clock = "host"  # "device" once a repeat's traversal was timed by the device's clock
        builds = []
        for _ in range(max(1, int(spec.build_repeats))):
            t0 = time.perf_counter()
            info = renderer.build(scene)
            builds.append(time.perf_counter() - t0)
        self.info = info
        out["peak_rss_build_bytes"] = _peak_rss_bytes()
        out["build_samples_s"] = builds
        if len(builds) > 1:
            out["build_s"] = float(np.median(builds[1:]))
            out["build_compile_s"] = max(0.0, builds[0] - out["build_s"])
        else:
            out["build_s"] = builds[0]
        for key in ("accel_bytes", "nodes", "leaves", "empty_leaves", "max_depth", "mean_leaf_tris", "tri_refs"):
            out[key] = getattr(info, key)
        out["build_extra"] = json.dumps(info.extra, default=_json_default, sort_keys=True)
        # The renderer's own word on its device wins; else its declared kind plus the probe's detail
        # (e.g. "opencl (pthread-Intel(R) Xeon(R) ...)").
        detail = spec.probe_detail
        out["device"] = str(info.extra.get("device") or (f"{self.caps.device} ({detail})" if detail
                                                          else self.caps.device))

        self.primary = cell_rays(spec, scene)
        self.ref_path = Path(spec.ref_cache)
        self.is_ref = spec.role == "reference"
        self.is_set = spec.ray_set is not None
        load = _load_set_reference if self.is_set else _load_reference
        self.ref, unreadable = None, ""
        if not self.is_ref and self.ref_path.exists():
            try:
                self.ref = load(self.ref_path)
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:  # a planted object array: ValueError
                unreadable = f"{self.ref_path.name} does not read as reference data: {type(exc).__name__}"
        if not self.is_ref and self.ref is None:
            why = unreadable or spec.reference_note or "reference cell did not finish ok"
            self.notes.append(f"no reference data ({why}): "
                              + ("agreement columns are null" if self.is_set else
                                 "agreement columns are null and shadow rays come from this renderer's own hits"))
        self.shadows = _no_shadows() if self.is_set else (self.ref[1] if self.ref is not None else None)
        for i in range(spec.warmup):
            sample = self._trace()
            if i == 0:
                self.first = sample["trace"]
        if self.shadows is None:  # no warmup: derive the shadow rays before the timed calls
            self._trace()
        return {"status": "ok"}

    def _trace(self) -> dict[str, float]:
        """One end-to-end trace of the primary and shadow rays, timed phase by phase."""
        from harness import pipeline

        r = self.renderer
        t0 = time.perf_counter()
        prepared = r.prepare(self.primary, "primary")
        t1 = time.perf_counter()
        resident = r.intersect_prepared(prepared)
        t2 = time.perf_counter()
        dev_i = r.device_seconds(resident)
        ker_i = r.kernel_seconds(resident)
        hits = r.fetch_hits(resident)
        t3 = time.perf_counter()
        if self.shadows is None:  # the reference (or a cell without one) derives them from its first hits
            self.shadows = (pipeline.shadow_rays(self.scene, self.primary, hits, self.spec.offset)
                            if self.spec.shadow else _no_shadows())
        t4 = time.perf_counter()
        if len(self.shadows):
            prepared = r.prepare(self.shadows.batch, "shadow")
            t5 = time.perf_counter()
            resident = r.occluded_prepared(prepared)
            t6 = time.perf_counter()
            dev_o = r.device_seconds(resident)
            ker_o = r.kernel_seconds(resident)
            occ = np.asarray(r.fetch_occluded(resident), bool)
        else:
            t5 = t6 = t4
            dev_o = ker_o = 0.0
            occ = np.zeros(0, bool)
        t7 = time.perf_counter()
        self.hits, self.occ = hits, occ
        intersect_s, occluded_s = t3 - t0, t7 - t4
        trace = intersect_s + occluded_s
        if self.phases:
            wall_i, wall_o = t2 - t1, t6 - t5
        else:  # numpy renderers: the calls are the traversal and nothing is transferred
            wall_i, wall_o = intersect_s, occluded_s
        wall = wall_i + wall_o
        # traverse: the device's clock where the renderer has one for both phases (contract
        # "Clocks"), per phase on that clock so primary and shadow rays can be compared apart;
        # transfer stays trace minus the host-timed traversal, so the three host figures add up.
        on_device = self.phases and dev_i is not None and dev_o is not None
        self.clock = "device" if on_device else "host"
        trav_i, trav_o = (dev_i, dev_o) if on_device else (wall_i, wall_o)
        # the kernels alone by the renderer's own clock, also where traverse keeps the host's
        kernel = ker_i + ker_o if self.phases and ker_i is not None and ker_o is not None else None
        return {"trace": trace, "traverse": trav_i + trav_o, "traverse_wall": wall,
                "transfer": trace - wall, "intersect": intersect_s, "occluded": occluded_s,
                "traverse_intersect": trav_i, "traverse_occluded": trav_o, "traverse_kernel": kernel}

    def rebuild(self) -> float:
        """One more timed build of the same scene (the paired gate interleaves builds of two
        sides this way); updates ``build_samples_s`` and ``build_s``. Returns its seconds."""
        t0 = time.perf_counter()
        self.info = self.renderer.build(self.scene)
        took = time.perf_counter() - t0
        builds = self.out["build_samples_s"] = list(self.out["build_samples_s"]) + [took]
        self.out["build_s"] = float(np.median(builds[1:]))
        self.out["build_compile_s"] = max(0.0, builds[0] - self.out["build_s"])
        return took

    # ---- 2. repeat

    def repeat(self, n: int = 1, warm: int = 0) -> list[float]:
        """``warm`` untimed calls (skipped for slow cells, see WARM_SKIP_S), then ``n`` timed ones.
        Returns the trace seconds of the timed calls."""
        self._pipeline_round(n)
        last = self.samples["trace"][-1] if self.samples["trace"] else 0.0
        for _ in range(warm if last < WARM_SKIP_S else 0):
            self._trace()
        got = []
        for _ in range(n):
            with self.steal, self.others:
                sample = self._trace()
            for k in SAMPLE_KEYS:
                self.samples[k].append(sample[k])
            got.append(sample["trace"])
        return got

    def _pipeline_round(self, n: int) -> None:
        """``n`` samples of the shared pipeline's shading on this cell's hits, at the start of
        each of its turns, before its traces.

        ``pipeline_s`` is the same work in every cell of a scene, so it must read the same
        beside every renderer. Timed once in the render pass it does not: that timing follows
        the renderer's own calls, and a renderer whose pool spins after a launch (Dr.Jit's LLVM
        workers) takes cores from it; timed after a cell's own traces here it read the same
        way. Timings taken back to back in ``finish`` (cell after cell, seconds apart) were
        tried too and rejected: they differ with whatever the machine does at that moment. At
        the start of a turn the cell's renderer has been idle through the settle pause and the
        other cells' turns, and every cell's samples fall in the same stretch of time, as the
        interleaved traversal rounds do. The first call is untimed: the pipeline's numba pool
        runs its first call after a pause slower, whatever the renderer. Not taken for ray sets
        (no shading), before the cell has hits, or once a call passes PIPELINE_ROUND_MAX_S.
        """
        from harness import pipeline

        if self.is_set or self.hits is None or self.pipeline_slow or _hardcase_name(self.spec) is not None:
            return  # a hard case's rays are not the image the render pass shades
        scene, primary, hits = self.scene, self.primary, self.hits
        for timed in [False] + [True] * n:
            t0 = time.perf_counter()
            shadows = pipeline.shadow_rays(scene, primary, hits, self.spec.offset)
            occ = self.occ if len(self.occ) == len(shadows) else np.zeros(len(shadows), bool)
            pipeline.shade(scene, hits, shadows, occ)
            dt = time.perf_counter() - t0
            if timed:  # slow or not is decided on timed calls: the untimed first one may load kernels
                self.pipeline_samples.append(dt)
                if dt > PIPELINE_ROUND_MAX_S:
                    self.pipeline_slow = True
                    return

    def noise(self) -> dict:
        """The noise columns of the timed repeats so far (``harness.analyze.quality``)."""
        from harness.analyze import quality

        samples = self.samples["traverse"]
        reasons = quality.noise_reasons(samples, self.steal.fraction, self.others.fraction,
                                        self.others.load_per_core)
        return {"noisy": bool(reasons), "noise_reason": "; ".join(reasons) or None,
                "traverse_spread": quality.spread(samples), "others_cpu_frac": self.others.fraction,
                "load_per_core": self.others.load_per_core}

    # ---- 3. finish

    def finish(self) -> dict:
        from harness import pipeline

        spec, out, s = self.spec, self.out, self.samples
        if not s["trace"]:
            self.repeat(max(1, spec.repeats))
        out["trace_s"], out["trace_min_s"], out["trace_iqr_s"] = _stats(s["trace"])
        out["intersect_s"] = float(np.median(s["intersect"]))
        out["occluded_s"] = float(np.median(s["occluded"]))
        out["traverse_s"] = float(np.median(s["traverse"]))
        out["traverse_wall_s"] = float(np.median(s["traverse_wall"]))
        out["traverse_intersect_s"] = float(np.median(s["traverse_intersect"]))
        out["traverse_occluded_s"] = float(np.median(s["traverse_occluded"]))
        out["traverse_clock"] = self.clock
        kernel = s["traverse_kernel"]
        if kernel and all(k is not None for k in kernel):
            out["traverse_kernel_s"] = float(np.median(kernel))
        out["transfer_s"] = float(np.median(s["transfer"]))
        out["steal_frac"] = self.steal.fraction
        out.update(self.noise())
        out["repeats"] = len(s["trace"])
        out["trace_samples_s"] = list(s["trace"])
        out["traverse_samples_s"] = list(s["traverse"])
        out["traverse_intersect_samples_s"] = list(s["traverse_intersect"])
        out["traverse_occluded_samples_s"] = list(s["traverse_occluded"])
        primary, shadows, hits, occ = self.primary, self.shadows, self.hits, self.occ
        n_rays = len(primary) + len(shadows)
        out["mrays_per_s"] = n_rays / out["trace_s"] / 1e6 if out["trace_s"] > 0 else None
        out["traverse_mrays_per_s"] = n_rays / out["traverse_s"] / 1e6 if out["traverse_s"] > 0 else None
        # each phase's rays over its own traversal time: camera and shadow rays differ in cost
        # (coherence, length, early exit), so their mix above is not a figure for either
        for phase, k in (("intersect", len(primary)), ("occluded", len(shadows))):
            secs = out[f"traverse_{phase}_s"]
            out[f"traverse_{phase}_mrays_per_s"] = k / secs / 1e6 if k and secs > 0 else None
        compile_parts = []
        if self.first is not None:
            compile_parts.append(max(0.0, self.first - out["trace_s"]))
        if self.info.compile_s is not None:
            compile_parts.append(float(self.info.compile_s))
        out["compile_s"] = sum(compile_parts) if compile_parts else None
        out["rays"] = len(primary)
        out["hits"] = int(np.count_nonzero(hits.prim >= 0))
        out["shadow_rays"] = len(shadows)
        out["occluded"] = int(np.count_nonzero(occ))
        out.update(self._energy(n_rays))

        renderer, scene = self.renderer, self.scene
        if self.is_set:
            return self._finish_set()
        # The shared pipeline's own kernels run once untimed first, on the hits already traced:
        # their first call in a process loads them from numba's cache and starts its thread
        # pool, and a worker whose prepare made no shadow rays (shadows off) or whose renderer
        # left the pool cold (one that never ran a numba kernel) paid that inside pipeline_s,
        # so the same shading work read differently beside different renderers. Warming
        # through a whole untimed render was rejected: it costs one more trace of every cell.
        warm_shadows = pipeline.shadow_rays(scene, primary, hits, spec.offset)
        pipeline.shade(scene, hits, warm_shadows, np.zeros(len(warm_shadows), bool))
        t0 = time.perf_counter()
        rendered = pipeline.render(scene, renderer, offset=spec.offset)
        out["render_s"] = time.perf_counter() - t0
        timings = getattr(rendered, "timings", None) or {}
        if "shadow_rays_s" in timings and "shade_s" in timings:
            in_render = float(timings["shadow_rays_s"] + timings["shade_s"])
            out["pipeline_s"] = float(np.median(self.pipeline_samples)) if self.pipeline_samples else in_render
            out["pipeline_samples_s"] = list(self.pipeline_samples) or None
        image = rendered.image
        images = image_dir(spec)
        png = _save_image(images / f"{spec.cell_id}.png", image)
        out["image"] = str(png.relative_to(spec.store))

        self._counters()
        if _hardcase_name(spec) is not None:
            out.update(self._hardcase_checks())

        ref = self.ref
        if self.is_ref:
            _save_reference(self.ref_path, hits, shadows, occ, image)
            ref = (hits, shadows, occ, image)
        if ref is not None:
            cols, flip_map = agreement(scene, primary, ref[0], hits, ref[2], occ, ref[3], image)
            out.update(cols)
            if flip_map is not None:
                from harness.analyze import metrics

                flip_png = images / f"{spec.cell_id}_flip.png"
                with safe_io.atomic_path(flip_png) as tmp:
                    metrics.save_flip_map(tmp, flip_map)
                safe_io.save_npy(flip_png.with_suffix(".npy"), np.asarray(flip_map, np.float32))
                out["flip_map"] = str(flip_png.relative_to(spec.store))
        if spec.lod_ref_cache:
            out.update(self._lod_agreement(image))
        renderer.close()
        out["notes"] = "; ".join(self.notes)
        return out

    def _energy(self, rays: int) -> dict:
        """The energy columns: after the timed repeats, so they are not disturbed by its calls,
        and before the render pass, whose shading is not the renderer's."""
        from harness.run import energy

        if not self.spec.energy:
            return energy.null("energy: false in the suite")
        batch = self.shadows.batch if len(self.shadows) else None
        try:  # a counter or device that fails here must not cost the timings already taken
            return energy.traversal_energy(self.renderer, self.primary, batch, self.out["traverse_wall_s"],
                                           rays, self.spec.energy_min_s)
        except Exception as exc:  # noqa: BLE001 - stored as the reason, the cell stays ok
            return energy.null(f"energy read failed ({type(exc).__name__}: {exc}) — rerun, or energy: false")

    def _counters(self) -> None:
        if self.caps.counters:
            counted = self.renderer.intersect(self.primary, counters=True)
            n = len(counted)
            if counted.nodes is not None:
                self.out["nodes_per_ray"] = float(np.mean(counted.nodes)) if n else 0.0
            if counted.tris is not None:
                self.out["tris_per_ray"] = float(np.mean(counted.tris)) if n else 0.0
            if counted.boxes is not None:
                self.out["boxes_per_ray"] = float(np.mean(counted.boxes)) if n else 0.0

    def _hardcase_checks(self) -> dict:
        """A hard case's own answers beside the reference's: its closed-form checks on the hits
        (``harness.run.hardcases.closed_form``: misses among rays that must hit, t against the
        exact t) and, for a shadow case, each offset method's acne and leak rates against the
        case's known occlusion (``shadow_rates``). They judge the reference too, which agreement
        with the reference cannot."""
        from harness.run import hardcases

        case = _hardcase(self.spec)
        out = hardcases.closed_form(case, self.hits)
        if case.kind == "shadow":
            out.update(hardcases.shadow_rates(case, self.renderer, self.primary, self.hits))
        return out

    def _finish_set(self) -> dict:
        """The rest of ``finish`` for a ray-set cell: counters and ray agreement on its rays."""
        from harness.analyze import metrics

        out = self.out
        self._counters()
        ref = self.ref
        if self.is_ref:
            _save_set_reference(self.ref_path, self.hits)
            ref = (self.hits, None, None, None)
        if ref is not None:
            out.update(metrics.ray_agreement(self.scene, self.primary, ref[0], self.hits))
        self.renderer.close()
        out["notes"] = "; ".join(self.notes)
        return out


    def _lod_agreement(self, image: np.ndarray) -> dict:
        """PSNR and mean FLIP of ``image`` against the full mesh's reference image (empty, with a
        note, when that reference did not finish: nothing else stands in for it)."""
        from harness.analyze import metrics

        path = Path(self.spec.lod_ref_cache)
        if not path.exists():
            self.notes.append("no reference image of the full mesh (its reference cell did not finish ok): "
                              "lod_psnr and lod_flip_mean are null")
            return {}
        with _load_npz(path) as z:
            full = z["image"].copy()
        cols, _ = metrics.image_agreement(full, image)
        return {"lod_psnr": cols["psnr"], "lod_flip_mean": cols["flip_mean"]}


def _save_image(path: Path, image: np.ndarray) -> Path:
    """``harness.pipeline.save_image`` through ``safe_io``: the PNG and its linear ``.npy``
    replace what is at their paths (a planted symlink included) instead of writing through it."""
    from PIL import Image

    from harness import pipeline

    with safe_io.atomic_path(path) as tmp:
        Image.fromarray(pipeline.to_srgb8(image)).save(tmp, format="PNG")
    safe_io.save_npy(path.with_suffix(".npy"), np.asarray(image, np.float32))
    return path


def run_cell(spec: CellSpec) -> dict:
    """All three steps at once: setup, ``repeats`` timed calls, finish."""
    run = CellRun(spec)
    if run.setup()["status"] != "ok":
        return run.out
    run.repeat(spec.repeats)
    return run.finish()


def _die_with_parent(parent_pid: int | None) -> None:
    """Ask Linux to SIGKILL this cell when the runner dies (even by SIGKILL), so a hanging cell
    never outlives its run. Elsewhere this is a no-op; the runner's own timeout still applies."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if parent_pid is not None and os.getppid() != parent_pid:  # the runner died before prctl
        os._exit(1)


def _failure(exc: BaseException) -> dict:
    from harness.errors import UserError

    msg = str(exc) if isinstance(exc, UserError) else f"{type(exc).__name__}: {exc}"
    return {"status": "failed", "error": " ".join(msg.split())[:2000]}


def serve(requests, answer) -> int:
    """The worker loop: one request dict in, one answer dict out, until ``finish`` or a failure.

    Answers: ``{"ok": true, ...}``; a cell that is over (skipped, finished or failed) answers
    with its ``result`` and the loop ends.
    """
    run = None
    for line in requests:
        if not line.strip():
            continue
        req = json.loads(line)
        cmd = req.get("cmd")
        try:
            if cmd == "setup":
                spec = CellSpec.from_dict(req["spec"])
                _die_with_parent(spec.parent_pid)
                run = CellRun(spec)
                status = run.setup()["status"]
                if status != "ok":
                    run.out["peak_rss_bytes"] = _peak_rss_bytes()
                    answer({"ok": True, "done": True, "result": run.out})
                    return 0
                answer({"ok": True, "done": False, "status": status})
            elif cmd == "build":
                answer({"ok": True, "done": False, "build_s": run.rebuild()})
            elif cmd == "repeat":
                got = run.repeat(int(req.get("n", 1)), int(req.get("warm", 0)))
                answer({"ok": True, "done": False, "samples": got, "noisy": run.noise()["noisy"]})
            elif cmd == "finish":
                out = run.finish()
                out["peak_rss_bytes"] = _peak_rss_bytes()
                answer({"ok": True, "done": True, "result": out})
                return 0
            else:
                raise ValueError(f"unknown worker request {cmd!r}")
        except Exception as exc:
            traceback.print_exc()
            out = _failure(exc)
            if run is not None:
                out = {**{k: v for k, v in run.out.items() if k not in ("status", "error")}, **out}
            out["peak_rss_bytes"] = _peak_rss_bytes()
            answer({"ok": False, "done": True, "result": out})
            return 1
    return 0


def _serve_stdio() -> int:
    # The protocol keeps the stdout the process was started with; anything a renderer or a
    # library prints goes to stderr instead, so it can never corrupt an answer.
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr

    def answer(msg: dict) -> None:
        proto.write(json.dumps(msg, default=_json_default) + "\n")
        proto.flush()

    return serve(sys.stdin, answer)


def main(argv: list[str]) -> int:
    if argv and argv[0] == "--serve":
        return _serve_stdio()
    spec_path, result_path = Path(argv[0]), Path(argv[1])
    spec = CellSpec.from_dict(json.loads(spec_path.read_text()))
    _die_with_parent(spec.parent_pid)
    try:
        out = run_cell(spec)
        code = 0
    except Exception as exc:
        traceback.print_exc()
        out = _failure(exc)
        code = 1
    out["peak_rss_bytes"] = _peak_rss_bytes()
    _write_json_atomic(result_path, out)
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
