"""The comparison with the oracle: where a renderer's hits and occlusion answers may differ from
the float64 watertight reference, and the failure they raise where they differ beyond that.

Tolerances against the oracle, and why
--------------------------------------
The oracle (``renderers/oracle.py``, reached through the registry) is float64 and watertight,
so it decides disputes. A float32 renderer legitimately differs from it only where float32
rounding decides, i.e. within a few ULPs of a triangle edge or at exactly tied distances. Hence:

- **Hit/miss** (``HIT_MISS_RATE = 1e-4``): at most ``floor(1e-4 · N)`` rays may disagree on hit
  versus miss (≥ 99.99 % of primary rays) — which is 0 for batches under 10,000 rays. On top of
  that, disagreements are *excused* where the hit point in question (the oracle's for a false
  miss, the renderer's for a false hit) lies within ``edge_tol`` of an edge of its triangle:
  ``edge_tol = EDGE_TOL_REL · (scene scale + |origin|) / max(|cos θ|, 1e-4)``, with
  ``EDGE_TOL_REL = 1e-5`` (≈ 84 float32 ULPs of the coordinates involved; a float32 edge test
  errs by a few ULPs, and that error measured along the surface grows as 1/cos θ of the
  incidence angle). Random primary rays land that close to an edge with negligible probability,
  so a systematic leak still fails. Degenerate (zero-area) triangles are all edge.
- **Distance** (``T_RTOL = 1e-5``): where both hit the same triangle, ``|t - t_ref| <= 1e-5 ·
  t_ref + ABS_T`` (``ABS_T = 1e-6 · scene scale / |d|`` keeps hits at t ≈ 0 from demanding the
  impossible).
- **Barycentrics**: where both hit the same triangle, the point ``(1-u-v) p0 + u p1 + v p2`` of
  the renderer's (u, v) lies within ``edge_tol`` of the point of the oracle's (u, v). Comparing
  points rather than raw u, v makes the tolerance independent of the triangle's size, and a
  swapped (u, v) moves the point by a sizeable fraction of the triangle.
- **Triangle ids** (``TIE_RTOL = 1e-5``): a different triangle is judged by geometry, like
  ``harness.analyze.metrics`` judges ties: the renderer's hit point ``o + t·d`` must lie on the
  triangle it reports (within ``edge_tol`` of it in its plane, and within the distance
  tolerance of its plane), and then either at the oracle's distance (``|t - t_ref| <= TIE_RTOL
  · t_ref + ABS_T``: shared edges, overlapping triangles) or with the oracle's hit within
  ``edge_tol`` of an edge (the neighbour across the edge won). A triangle id at the right
  distance whose triangle does not contain the point is a wrong answer, not a tie.
- **Shadow rays**: the oracle's shadow rays through ``harness.pipeline.shadow_rays`` and, since
  lights that face a surface of a convex-ish object are never blocked, *probe* rays: from every
  primary hit (offset off the surface the way the pipeline offsets shadow-ray origins) to a
  seeded point on a sphere around the scene, so that many pass through the object itself.
  ``occluded`` disagreements follow the hit/miss rule: ``floor(1e-4 · K)`` plus those whose
  blocking hit (the oracle's or the renderer's) lies within ``edge_tol`` of an edge.
- **Near the origin** (``check_near_origin_hits``): rays from 1e-4 to 2e-2 of the scene's scale off
  a surface, aimed back at it, on a closed cube and the open stairs, with tmin 0 and a small
  positive tmin; and rays starting on a surface with tmin = 1e-3 of the scale. The same
  comparison with the oracle applies: a renderer with a large fixed self-hit epsilon fails it.
- **NaN**: none, anywhere, ever (``t`` is finite or +inf, ``u``/``v`` finite).

A failing agreement check writes its evidence (the disagreeing rays, both answers) to
``$RAYBENCH_EVIDENCE_DIR`` (default: ``<tmp>/raybench-conformance``) and names the file.
"""
from __future__ import annotations

import functools
import os
import tempfile
from pathlib import Path

import numpy as np

from harness import pipeline, registry
from harness.contract import Hits, RayBatch, Renderer
from harness.testing.geometry import edge_tolerance, near_edge, on_triangle, probe_rays, scene_scale, uv_point
from harness.testing.rules import fail, first_ray, raise_problems, renderer_name
from scenes.model import Scene

HIT_MISS_RATE = 1e-4
T_RTOL = 1e-5
TIE_RTOL = 1e-5
ABS_T_REL = 1e-6


def oracle(**params) -> Renderer:
    # Through the registry: the harness never imports renderers.* (tests/test_layering.py).
    return registry.create("oracle", params)


@functools.lru_cache(maxsize=None)
def _reference(scene_fn, width: int, height: int):
    """(scene, primary rays, oracle hits, [(label, shadow-like rays, oracle occluded, oracle
    hits)]) for a scene: the pipeline's shadow rays and the probe rays."""
    scene = scene_fn()
    rays = pipeline.primary_rays(scene.camera.with_resolution(width, height))
    reference = oracle()
    reference.build(scene)
    ref = reference.intersect(rays)
    shadows = []
    for what, batch in (("shadow", pipeline.shadow_rays(scene, rays, ref).batch),
                        ("probe", probe_rays(scene, rays, ref))):
        if len(batch):
            shadows.append((what, batch, np.asarray(reference.occluded(batch)), reference.intersect(batch)))
    reference.close()
    return scene, rays, ref, shadows


def write_evidence(renderer: Renderer, label: str, **arrays) -> str:
    folder = Path(os.environ.get("RAYBENCH_EVIDENCE_DIR", Path(tempfile.gettempdir()) / "raybench-conformance"))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{renderer_name(renderer)}-{label}.npz".replace(" ", "_")
    np.savez(path, **arrays)
    return str(path)


def _nan_problems(hits: Hits) -> np.ndarray:
    t = np.asarray(hits.t, np.float64)
    bad = np.isnan(t) | (t == -np.inf) | ~np.isfinite(hits.u) | ~np.isfinite(hits.v)
    bad |= (hits.prim >= 0) & ~np.isfinite(t)
    return bad


def assert_no_nan(renderer: Renderer, hits: Hits, what: str, rule: str):
    bad = _nan_problems(hits)
    if bad.any():
        i = first_ray(bad)
        fail(renderer, rule, f"intersect() returns NaN or non-finite t/u/v for {int(bad.sum())} of {len(hits)} "
                              f"{what} (first: ray {i}: t={hits.t[i]}, u={hits.u[i]}, v={hits.v[i]}, "
                              f"prim={hits.prim[i]}).")


def compare_with_oracle(renderer: Renderer, scene: Scene, rays: RayBatch, ref: Hits, hits: Hits,
                        label: str) -> None:
    """Raise CheckFailure (``agreement.*`` rules) where ``hits`` disagree with the oracle's ``ref``
    beyond the tolerances of the module docstring."""
    n = len(rays)
    if len(hits) != n:
        fail(renderer, "agreement.count", f"intersect() returned {len(hits)} hits for {n} {label} rays.")
    assert_no_nan(renderer, hits, f"{label} rays", "agreement.nan")
    allowed = int(np.floor(HIT_MISS_RATE * n))
    t_ref = np.asarray(ref.t, np.float64)
    t = np.asarray(hits.t, np.float64)
    dlen = np.linalg.norm(rays.directions.astype(np.float64), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        abs_t = ABS_T_REL * scene_scale(scene) / dlen
    problems: list[tuple[str, str]] = []

    fm = np.flatnonzero(ref.hit & ~hits.hit)
    fh = np.flatnonzero(~ref.hit & hits.hit)
    fm_bad = fm[~near_edge(scene, rays, fm, ref.t, ref.prim)]
    fh_bad = fh[~near_edge(scene, rays, fh, hits.t, hits.prim)]
    if len(fm_bad) + len(fh_bad) > allowed:
        if len(fm_bad):
            i = int(fm_bad[0])
            problems.append(("agreement.false-miss",
                             f"misses {len(fm_bad)} of {n} {label} rays that the oracle hits away from "
                             f"any edge (first: ray {i}, oracle t={t_ref[i]:.9g} prim {ref.prim[i]})"))
        if len(fh_bad):
            i = int(fh_bad[0])
            problems.append(("agreement.false-hit",
                             f"hits {len(fh_bad)} of {n} {label} rays that the oracle misses (first: ray "
                             f"{i}, t={t[i]:.9g} prim {hits.prim[i]})"))

    both = ref.hit & hits.hit
    same = both & (ref.prim == hits.prim)
    t_tol = TIE_RTOL * t_ref + abs_t
    with np.errstate(invalid="ignore"):
        t_bad = same & ~(np.abs(t - t_ref) <= T_RTOL * t_ref + abs_t)
    if t_bad.any():
        i = first_ray(t_bad)
        problems.append(("agreement.t",
                         f"t differs from the oracle's by more than {T_RTOL:g} relative on {int(t_bad.sum())} "
                         f"of {n} {label} rays (first: ray {i}, t={t[i]:.9g} vs oracle {t_ref[i]:.9g})"))
    # Barycentrics: the points they name, compared within edge_tol (module docstring).
    cand = np.flatnonzero(same & ~t_bad)
    uv_bad = np.zeros(0, np.int64)
    if len(cand):
        pr = ref.prim[cand]
        d_uv = np.linalg.norm(uv_point(scene, pr, hits.u[cand], hits.v[cand])
                              - uv_point(scene, pr, ref.u[cand], ref.v[cand]), axis=1)
        tol = edge_tolerance(scene, rays.subset(cand), pr)
        uv_bad = cand[~(d_uv <= tol)]
    if len(uv_bad):
        i = int(uv_bad[0])
        problems.append(("agreement.uv",
                         f"(u, v) name a point other than the oracle's on the same triangle on {len(uv_bad)} of "
                         f"{n} {label} rays (first: ray {i}, prim {hits.prim[i]}: u={hits.u[i]:.7g} v={hits.v[i]:.7g} "
                         f"vs oracle u={ref.u[i]:.7g} v={ref.v[i]:.7g}); u weights p1, v weights p2"))
    # A different triangle: judged by geometry (module docstring, "Triangle ids").
    dp = np.flatnonzero(both & (ref.prim != hits.prim))
    on = on_triangle(scene, rays, dp, hits.t, hits.prim, t_tol * dlen)
    off = dp[~on]
    if len(off):
        i = int(off[0])
        problems.append(("agreement.off-triangle",
                         f"reports a triangle that does not contain the hit point o + t·d on {len(off)} of {n} "
                         f"{label} rays (first: ray {i}, prim {hits.prim[i]} at t={t[i]:.9g}; oracle prim "
                         f"{ref.prim[i]} at t={t_ref[i]:.9g})"))
    rest = dp[on]
    with np.errstate(invalid="ignore"):
        tie = np.abs(t[rest] - t_ref[rest]) <= t_tol[rest]
    far = rest[~tie]
    far_bad = far[~near_edge(scene, rays, far, ref.t, ref.prim)]
    if len(far_bad):
        i = int(far_bad[0])
        problems.append(("agreement.wrong-triangle",
                         f"hits a different triangle than the oracle at a different distance on {len(far_bad)} "
                         f"of {n} {label} rays (first: ray {i}, prim {hits.prim[i]} at t={t[i]:.9g} vs "
                         f"oracle prim {ref.prim[i]} at t={t_ref[i]:.9g})"))
    if problems:
        bad = np.unique(np.concatenate([fm_bad, fh_bad, np.flatnonzero(t_bad), uv_bad, off, far_bad]).astype(np.int64))
        path = write_evidence(renderer, label, ray=bad, origins=rays.origins[bad], directions=rays.directions[bad],
                         tmin=rays.tmin[bad], tmax=rays.tmax[bad], t=hits.t[bad], prim=hits.prim[bad],
                         u=hits.u[bad], v=hits.v[bad], oracle_t=ref.t[bad], oracle_prim=ref.prim[bad],
                         oracle_u=ref.u[bad], oracle_v=ref.v[bad])
        raise_problems(renderer, problems, f" Evidence: {path}")


def compare_occlusion(renderer: Renderer, scene: Scene, rays: RayBatch, ref_occ, ref_hits: Hits, occ,
                      label: str) -> None:
    """Raise CheckFailure (``agreement.shadow*``) where ``occ`` disagrees with the oracle's
    ``ref_occ`` on ``rays`` away from any edge (module docstring)."""
    k = len(rays)
    occ = np.asarray(occ)
    if occ.shape != (k,) or occ.dtype != np.bool_:
        fail(renderer, "agreement.shadow-dtype", f"occluded() returned {occ.dtype} {occ.shape} for {k} {label} "
                                                  f"rays; expected ({k},) bool.")
    mism = np.flatnonzero(occ != ref_occ)
    if len(mism) == 0:
        return
    excused = near_edge(scene, rays, mism, ref_hits.t, ref_hits.prim)
    blocked = mism[~excused & occ[mism]]
    if len(blocked):
        own = renderer.intersect(rays.subset(blocked))
        keep = ~near_edge(scene, rays.subset(blocked), np.arange(len(blocked)), own.t, own.prim)
        excused[np.isin(mism, blocked[~keep])] = True
    bad = mism[~excused]
    if len(bad) > int(np.floor(HIT_MISS_RATE * k)):
        i = int(bad[0])
        path = write_evidence(renderer, f"{label}-occlusion", ray=bad, origins=rays.origins[bad],
                         directions=rays.directions[bad], tmin=rays.tmin[bad], tmax=rays.tmax[bad],
                         occluded=occ[bad], oracle_occluded=ref_occ[bad])
        n_block = int(occ[bad].sum())
        fail(renderer, "agreement.shadow",
              f"occluded() disagrees with the oracle on {len(bad)} of {k} {label} rays away from any edge "
              f"({n_block} blocked that the oracle passes, {len(bad) - n_block} passed that it blocks; first: "
              f"ray {i}: {bool(occ[i])} vs oracle {bool(ref_occ[i])}). Evidence: {path}")


def check_against_oracle(renderer: Renderer, scene_fn, width: int, height: int, label: str):
    scene, rays, ref, shadows = _reference(scene_fn, width, height)
    renderer.build(scene)
    hits = renderer.intersect(rays)
    compare_with_oracle(renderer, scene, rays, ref, hits, label)
    for what, batch, ref_occ, ref_occ_hits in shadows:
        compare_occlusion(renderer, scene, batch, ref_occ, ref_occ_hits, renderer.occluded(batch), f"{label} {what}")


def reference_occlusion_counts(scene_fn, width: int, height: int) -> dict[str, tuple[int, int]]:
    """{"shadow"/"probe": (occluded, total)} of the oracle on a scene check's rays: the suite's
    own tests use it to prove that the shadow comparison has real occluders."""
    return {what: (int(np.count_nonzero(occ)), len(occ)) for what, _, occ, _ in _reference(scene_fn, width, height)[3]}
