"""``python -m harness.run.cell SPEC.json RESULT.json``: run one timed cell in its own process.

The runner starts one such process per cell, so a renderer that aborts (LLVM, an OpenCL
driver), segfaults or hangs takes only its own cell down. The parent writes the cell's
definition to SPEC.json; this process writes its measurements to RESULT.json (atomically, so a
crash leaves no half result) and the parent turns the absence of a result into ``crashed``.

What one cell does, in order, and why:
1. The scene: built through ``scenes.library`` (or read from the per-scene cache a previous
   cell of this run wrote, so a decimated mesh is built once), resized to the suite's resolution.
   A scene larger than the renderer's ``max_triangles`` ends the cell as ``skipped``.
2. ``build`` is timed by the harness (wall clock), whatever BuildInfo.build_s says.
3. Rays: the primary rays of ``harness.pipeline.primary_rays`` (for a hard-case scene,
   ``generator: "hardcase:NAME"``, the case's own ray set from ``scenes.hardcases``; the image
   is still rendered from the camera); the shadow rays are the
   reference's (from the per-scene cache), so every renderer traces the very same rays and the
   occlusion counts are comparable. The reference cell computes them from its own hits and
   stores them. Without a reference (unavailable, failed) a renderer uses shadow rays from its
   own hits and the agreement columns stay null, with the reason in ``notes``.
4. Warmup calls (the first one timed: ``compile_s`` = first - median warm trace, plus any
   BuildInfo.compile_s, is the JIT/kernel compile cost), then ``repeats`` timed repetitions of
   intersect(primary) + occluded(shadow): median, min and IQR.
5. One timed pass of the full shared pipeline (``render_s``) gives the image, saved as PNG +
   linear .npy; counters (nodes/triangles per primary ray) come from a separate untimed
   ``intersect(counters=True)`` call so they never slow the timed ones.
6. Agreement against the reference through ``harness.analyze.metrics``.
7. Peak RSS of this process (``ru_maxrss``) and the structure's bytes from BuildInfo.
"""
from __future__ import annotations

import json
import os
import pickle
import resource
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

from harness.contract import Hits, RayBatch


def _write_json_atomic(path: Path, data: dict) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    with os.fdopen(fd, "w") as fh:
        json.dump(data, fh, default=_json_default)
    os.replace(tmp, path)


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _save_npz_atomic(path: Path, **arrays) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp.npz", dir=path.parent)
    os.close(fd)
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def _peak_rss_bytes() -> int:
    # Linux reports ru_maxrss in KiB.
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


# --------------------------------------------------------------------------- scene


def get_scene(spec: dict):
    """The cell's scene, from the per-scene cache when a previous cell built it."""
    cache = Path(spec["scene_cache"])
    if cache.exists():
        try:
            with open(cache, "rb") as fh:
                return pickle.load(fh)
        except Exception:  # written by an older raybench (changed Scene class): rebuild it
            cache.unlink(missing_ok=True)
    from scenes import library

    b = spec["scene"]
    if _hardcase_name(spec) is not None:
        scene = _hardcase(spec).scene
    else:
        scene = library.build_scene(name=b["name"], generator=b.get("generator"), file=b.get("file"),
                                    triangles=b.get("triangles"), seed=b.get("seed", 0),
                                    base_dir=b.get("base_dir"), decimate=b.get("decimate"),
                                    width=spec["width"], height=spec["height"], **(b.get("params") or {}))
    scene = scene.replace(name=b["name"], camera=scene.camera.with_resolution(spec["width"], spec["height"]))
    cache.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{cache.name}.", suffix=".tmp", dir=cache.parent)
    with os.fdopen(fd, "wb") as fh:
        pickle.dump(scene, fh, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, cache)
    return scene


def _hardcase_name(spec: dict) -> str | None:
    """The hard-case name of a ``generator: "hardcase:NAME"`` scene (configs/hardcases.yaml), else None."""
    gen = spec["scene"].get("generator") or ""
    return gen.split(":", 1)[1] if gen.startswith("hardcase:") else None


def _hardcase(spec: dict):
    from harness.errors import UserError
    from scenes import hardcases

    name = _hardcase_name(spec)
    if name not in hardcases.HARD_CASES:
        raise UserError(f"scene {spec['scene'].get('name')}: generator 'hardcase:{name}' names no hard case "
                        f"(known: {', '.join(hardcases.HARD_CASES)}). Check the name in the suite file.")
    return hardcases.get_case(name)


def cell_rays(spec: dict, scene) -> RayBatch:
    """The cell's primary rays: a hard case's own ray set, else one camera ray per pixel."""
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
                     s_cos_theta=shadows.cos_theta, s_dist2=shadows.dist2,
                     occluded=np.asarray(occ, bool), image=np.asarray(image, np.float32))


def _load_reference(path: Path):
    from harness.pipeline import ShadowRays

    with np.load(path) as z:
        hits = Hits(z["t"], z["prim"], z["u"], z["v"])
        shadows = ShadowRays(RayBatch(z["s_origins"], z["s_directions"], z["s_tmin"], z["s_tmax"]),
                             z["s_ray_index"], z["s_light_index"], z["s_cos_theta"], z["s_dist2"])
        return hits, shadows, z["occluded"].copy(), z["image"].copy()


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


def run_cell(spec: dict) -> dict:
    from harness import pipeline, registry

    images = Path(spec["store"]) / "images"
    out: dict = {"status": "ok", "error": "", "notes": ""}
    notes: list[str] = []
    scene = get_scene(spec)
    out["triangles"] = scene.n_triangles
    limit = spec.get("max_triangles")
    if limit is not None and scene.n_triangles > limit:
        out.update(status="skipped",
                   error=f"{scene.n_triangles} triangles > max_triangles {limit} for this renderer")
        return out

    renderer = registry.create(spec["renderer"], spec["params"])
    caps = type(renderer).capabilities_for(renderer.params)  # a robust mode may add guarantees
    t0 = time.perf_counter()
    info = renderer.build(scene)
    out["build_s"] = time.perf_counter() - t0
    for key in ("accel_bytes", "nodes", "leaves", "empty_leaves", "max_depth", "mean_leaf_tris", "tri_refs"):
        out[key] = getattr(info, key)
    out["build_extra"] = json.dumps(info.extra, default=_json_default, sort_keys=True)
    # The renderer's own word on its device wins; else its declared kind plus the probe's detail
    # (e.g. "opencl (pthread-Intel(R) Xeon(R) ...)").
    detail = spec.get("probe_detail")
    out["device"] = str(info.extra.get("device") or (f"{caps.device} ({detail})" if detail else caps.device))

    primary = cell_rays(spec, scene)
    ref_path = Path(spec["ref_cache"])
    is_ref = spec["role"] == "reference"
    ref = _load_reference(ref_path) if (not is_ref and ref_path.exists()) else None
    if not is_ref and ref is None:
        notes.append(f"no reference data ({spec.get('reference_note') or 'reference cell did not finish ok'}): "
                     "agreement columns are null and shadow rays come from this renderer's own hits")
    shadows = ref[1] if ref is not None else None

    def trace() -> tuple[float, float, Hits, np.ndarray]:
        nonlocal shadows
        t_a = time.perf_counter()
        hits = renderer.intersect(primary)
        t_b = time.perf_counter()
        if shadows is None:  # the reference (or a cell without one) derives them from its first hits
            shadows = (pipeline.shadow_rays(scene, primary, hits, spec["offset"]) if spec["shadow"]
                       else _no_shadows())
            t_b2 = time.perf_counter()
        else:
            t_b2 = t_b
        if len(shadows):
            occ = np.asarray(renderer.occluded(shadows.batch), bool)
        else:
            occ = np.zeros(0, bool)
        t_c = time.perf_counter()
        return t_b - t_a, t_c - t_b2, hits, occ

    first = None
    for i in range(spec["warmup"]):
        ti, to, _, _ = trace()
        if i == 0:
            first = ti + to
    samples_i, samples_o = [], []
    for _ in range(spec["repeats"]):
        ti, to, hits, occ = trace()
        samples_i.append(ti)
        samples_o.append(to)
    trace_samples = [a + b for a, b in zip(samples_i, samples_o)]
    out["trace_s"], out["trace_min_s"], out["trace_iqr_s"] = _stats(trace_samples)
    out["intersect_s"] = float(np.median(samples_i))
    out["occluded_s"] = float(np.median(samples_o))
    n_rays = len(primary) + len(shadows)
    out["mrays_per_s"] = n_rays / out["trace_s"] / 1e6 if out["trace_s"] > 0 else None
    compile_parts = []
    if first is not None:
        compile_parts.append(max(0.0, first - out["trace_s"]))
    if info.compile_s is not None:
        compile_parts.append(float(info.compile_s))
    out["compile_s"] = sum(compile_parts) if compile_parts else None
    out["rays"] = len(primary)
    out["hits"] = int(np.count_nonzero(hits.prim >= 0))
    out["shadow_rays"] = len(shadows)
    out["occluded"] = int(np.count_nonzero(occ))

    t0 = time.perf_counter()
    rendered = pipeline.render(scene, renderer, offset=spec["offset"])
    out["render_s"] = time.perf_counter() - t0
    image = rendered.image
    png, _ = pipeline.save_image(images / f"{spec['cell_id']}.png", image)
    out["image"] = str(png.relative_to(spec["store"]))

    if caps.counters:
        counted = renderer.intersect(primary, counters=True)
        if counted.nodes is not None:
            out["nodes_per_ray"] = float(np.mean(counted.nodes)) if len(counted) else 0.0
        if counted.tris is not None:
            out["tris_per_ray"] = float(np.mean(counted.tris)) if len(counted) else 0.0

    if is_ref:
        _save_reference(ref_path, hits, shadows, occ, image)
        ref = (hits, shadows, occ, image)
    if ref is not None:
        cols, flip_map = agreement(scene, primary, ref[0], hits, ref[2], occ, ref[3], image)
        out.update(cols)
        if flip_map is not None:
            from harness.analyze import metrics

            flip_png = metrics.save_flip_map(images / f"{spec['cell_id']}_flip.png", flip_map)
            np.save(flip_png.with_suffix(".npy"), np.asarray(flip_map, np.float32))
            out["flip_map"] = str(flip_png.relative_to(spec["store"]))
    renderer.close()
    out["notes"] = "; ".join(notes)
    return out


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


def main(argv: list[str]) -> int:
    spec_path, result_path = Path(argv[0]), Path(argv[1])
    spec = json.loads(spec_path.read_text())
    _die_with_parent(spec.get("parent_pid"))
    try:
        out = run_cell(spec)
        code = 0
    except Exception as exc:
        traceback.print_exc()
        from harness.errors import UserError

        msg = str(exc) if isinstance(exc, UserError) else f"{type(exc).__name__}: {exc}"
        out = {"status": "failed", "error": " ".join(msg.split())[:2000]}
        code = 1
    out["peak_rss_bytes"] = _peak_rss_bytes()
    _write_json_atomic(result_path, out)
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
