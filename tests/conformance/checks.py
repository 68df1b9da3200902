"""The conformance checks every raybench renderer must pass (scikit-learn ``estimator_checks``).

Each check is a function ``check_<subject>_<property>(renderer, **variant)`` taking a renderer
*instance* (it calls ``build`` itself) and raising ``AssertionError`` with a message that names
the renderer, what went wrong, how often and the first offending ray, e.g.
``kd-cpu: occluded() blocks 17 of 4096 rays where intersect() finds no hit within tmax (first:
ray 211).`` Variants are ``functools.partial`` objects; ``all_checks()`` lists them and
``check_id`` names them ``check_hits_invariant_to_batch_split(batch=1)``. A check that needs a
capability carries ``requires = ("counters",)``; the test module skips it when the renderer's
``Capabilities`` lack it (never by renderer name). A check that cannot run here (no real mesh)
raises ``unittest.SkipTest``.

Tolerances against the oracle, and why
--------------------------------------
The oracle (``renderers/oracle.py``) is float64 and watertight, so it decides disputes. A float32
renderer legitimately differs from it only where float32 rounding decides, i.e. within a few
ULPs of a triangle edge or at exactly tied distances. Hence:

- **Hit/miss** (``HIT_MISS_RATE = 1e-4``): at most ``floor(1e-4 · N)`` rays may disagree on hit
  versus miss, the issue's "≥ 99.99 % of primary rays" — which is 0 for batches under 10,000
  rays. On top of that, disagreements are *excused* where the hit point in question (the
  oracle's for a false miss, the renderer's for a false hit) lies within ``edge_tol`` of an edge
  of its triangle: ``edge_tol = EDGE_TOL_REL · (scene scale + |origin|) / max(|cos θ|, 1e-4)``,
  with ``EDGE_TOL_REL = 1e-5`` (≈ 84 float32 ULPs of the coordinates involved; a float32
  edge test errs by a few ULPs, and that error measured along the surface grows as 1/cos θ of
  the incidence angle). Random primary rays land that close to an edge with negligible
  probability, so a systematic leak still fails. Degenerate (zero-area) triangles are all edge.
- **Distance** (``T_RTOL = 1e-5``): where both hit the same triangle, ``|t - t_ref| <= 1e-5 ·
  t_ref + ABS_T`` (the issue's 1e-5 relative; ``ABS_T = 1e-6 · scene scale / |d|`` keeps hits
  at t ≈ 0 from demanding the impossible).
- **Triangle ids** (``TIE_RTOL = 1e-5``): a different triangle is accepted only as a genuine tie
  (``|t - t_ref| <= TIE_RTOL · t_ref + ABS_T``: shared edges, overlapping triangles) or when
  the oracle's hit is within ``edge_tol`` of an edge (the neighbour across the edge won).
- **Shadow rays** (the oracle's shadow rays through ``harness.pipeline.shadow_rays``):
  ``occluded`` disagreements follow the same rule: ``floor(1e-4 · K)`` plus those whose blocking
  hit (the oracle's or the renderer's) lies within ``edge_tol`` of an edge.
- **NaN**: none, anywhere, ever (``t`` is finite or +inf, ``u``/``v`` finite).

A failing agreement check writes its evidence (the disagreeing rays, both answers) to
``$RAYBENCH_EVIDENCE_DIR`` (default: ``<tmp>/raybench-conformance``) and names the file.
"""
from __future__ import annotations

import functools
import os
import tempfile
import unittest
from pathlib import Path

import numpy as np

from harness import pipeline
from harness.contract import Hits, RayBatch, Renderer
from scenes.model import Scene
from tests.conformance import scenes_for_checks as S

HIT_MISS_RATE = 1e-4
EDGE_TOL_REL = 1e-5
T_RTOL = 1e-5
TIE_RTOL = 1e-5
ABS_T_REL = 1e-6
BATCH_RAYS = 1500  # rays of the invariance checks: more than the largest batch (1000)

# --------------------------------------------------------------------------- helpers


def _name(renderer: Renderer) -> str:
    return renderer.name or type(renderer).__name__


def _fail(renderer: Renderer, message: str):
    raise AssertionError(f"{_name(renderer)}: {message}")


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _fresh(renderer: Renderer) -> Renderer:
    """A new instance with the same parameters (the check must not reuse built state)."""
    return type(renderer)(**renderer.params)


def check_id(check) -> str:
    """``check_x`` or ``check_x(key=value, ...)`` for a functools.partial variant."""
    if isinstance(check, functools.partial):
        kw = ", ".join(f"{k}={v}" for k, v in check.keywords.items())
        return f"{check.func.__name__}({kw})"
    return check.__name__


def check_base_name(check) -> str:
    return check.func.__name__ if isinstance(check, functools.partial) else check.__name__


def requirements(check) -> tuple[str, ...]:
    fn = check.func if isinstance(check, functools.partial) else check
    return tuple(getattr(fn, "requires", ()))


def _requires(*caps):
    def deco(fn):
        fn.requires = caps
        return fn
    return deco


def _scale(scene: Scene) -> float:
    lo, hi = scene.bounds()
    return float(np.max(np.abs(np.concatenate([lo, hi]))) + np.max(hi - lo))


def _oracle(**params) -> Renderer:
    from renderers.oracle import Oracle

    return Oracle(**params)


@functools.lru_cache(maxsize=None)
def _reference(scene_fn, width: int, height: int):
    """(scene, primary rays, oracle hits, oracle shadow rays, oracle occluded) for a scene."""
    scene = scene_fn()
    rays = pipeline.primary_rays(scene.camera.with_resolution(width, height))
    oracle = _oracle()
    oracle.build(scene)
    ref = oracle.intersect(rays)
    shadows = pipeline.shadow_rays(scene, rays, ref)
    ref_occ = oracle.occluded(shadows.batch) if len(shadows) else np.zeros(0, bool)
    ref_occ_hits = oracle.intersect(shadows.batch)
    return scene, rays, ref, shadows, ref_occ, ref_occ_hits


def _soup_rays(n: int = BATCH_RAYS, seed: int = 7) -> RayBatch:
    """Rays through the soup scene: 80 % aimed at it (mostly hits), 20 % random (many misses),
    a quarter of them with a finite tmax."""
    rng = np.random.default_rng(seed)
    o = rng.uniform(-2.5, 2.5, (n, 3))
    target = rng.uniform(-1, 1, (n, 3))
    d = target - o
    k = n // 5
    d[:k] = rng.normal(size=(k, 3))
    tmax = np.full(n, np.inf)
    q = rng.random(n) < 0.25
    tmax[q] = rng.uniform(0.2, 1.5, q.sum())
    return RayBatch.make(o, d, 0.0, tmax).copy()  # writable, so a mutation can happen and be seen


def edge_distance(scene: Scene, rays: RayBatch, t: np.ndarray, prim: np.ndarray) -> np.ndarray:
    """(K,) float64 distance along triangle ``prim`` from the point o + t·d to the nearest edge
    line, in world units; 0 for degenerate triangles (all edge)."""
    if len(prim) == 0:
        return np.zeros(0)
    tri = scene.vertices[scene.faces[prim]].astype(np.float64)
    p = rays.origins.astype(np.float64) + np.asarray(t, np.float64)[:, None] * rays.directions.astype(np.float64)
    dist = np.full(len(prim), np.inf)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    for i in range(3):
        a, b = tri[:, (i + 1) % 3], tri[:, (i + 2) % 3]
        e = b - a
        le = np.linalg.norm(e, axis=1)
        # In-plane distance to the edge line: |((p - a) x e) . n̂| / |e|.
        with np.errstate(divide="ignore", invalid="ignore"):
            di = np.abs(np.einsum("ij,ij->i", np.cross(p - a, e), n)) / (le * area2)
        dist = np.minimum(dist, np.where(np.isfinite(di), di, 0.0))
    return np.where(area2 > 0, dist, 0.0)


def edge_tolerance(scene: Scene, rays: RayBatch, prim: np.ndarray) -> np.ndarray:
    """(K,) the ``edge_tol`` of the module docstring for these rays and triangles."""
    tri = scene.vertices[scene.faces[prim]].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    d = rays.directions.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        cos = np.abs(np.einsum("ij,ij->i", n, d)) / (np.linalg.norm(n, axis=1) * np.linalg.norm(d, axis=1))
    cos = np.where(np.isfinite(cos), cos, 0.0)
    mag = np.max(np.abs(rays.origins.astype(np.float64)), axis=1)
    return EDGE_TOL_REL * (_scale(scene) + mag) / np.maximum(cos, 1e-4)


def near_edge(scene: Scene, rays: RayBatch, idx: np.ndarray, t: np.ndarray, prim: np.ndarray) -> np.ndarray:
    """(len(idx),) bool: the hit (t[idx], prim[idx]) of rays[idx] lies within edge_tol of an edge."""
    idx = np.asarray(idx, np.int64)
    if len(idx) == 0:
        return np.zeros(0, bool)
    sub = rays.subset(idx)
    p = np.asarray(prim)[idx]
    ok = (p >= 0) & (p < scene.n_triangles)
    out = np.zeros(len(idx), bool)
    if np.any(ok):
        s2 = sub.subset(np.flatnonzero(ok))
        out[ok] = edge_distance(scene, s2, np.asarray(t)[idx][ok], p[ok]) <= edge_tolerance(scene, s2, p[ok])
    return out


def _evidence(renderer: Renderer, label: str, **arrays) -> str:
    folder = Path(os.environ.get("RAYBENCH_EVIDENCE_DIR", Path(tempfile.gettempdir()) / "raybench-conformance"))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{_name(renderer)}-{label}.npz"
    np.savez(path, **arrays)
    return str(path)


def _nan_problems(hits: Hits) -> np.ndarray:
    t = np.asarray(hits.t, np.float64)
    bad = np.isnan(t) | (t == -np.inf) | ~np.isfinite(hits.u) | ~np.isfinite(hits.v)
    bad |= (hits.prim >= 0) & ~np.isfinite(t)
    return bad


def _assert_no_nan(renderer: Renderer, hits: Hits, what: str):
    bad = _nan_problems(hits)
    if bad.any():
        i = _first(bad)
        _fail(renderer, f"intersect() returns NaN or non-finite t/u/v for {int(bad.sum())} of {len(hits)} "
                        f"{what} (first: ray {i}: t={hits.t[i]}, u={hits.u[i]}, v={hits.v[i]}, "
                        f"prim={hits.prim[i]}).")


def _assert_same_hits(renderer: Renderer, a: Hits, b: Hits, what: str, fix: str):
    """Bitwise equality of t, prim, u, v (the contract's rules are exact, not approximate)."""
    diff = np.zeros(len(a), bool)
    for f in ("t", "prim", "u", "v"):
        x, y = getattr(a, f), getattr(b, f)
        diff |= ~((x == y) | (np.isnan(x) & np.isnan(y))) if x.dtype.kind == "f" else (x != y)
    if diff.any():
        i = _first(diff)
        _fail(renderer, f"{what} changes the hits of {int(diff.sum())} of {len(a)} rays (first: ray {i}: "
                        f"t={a.t[i]} prim={a.prim[i]} vs t={b.t[i]} prim={b.prim[i]}). {fix}")


def assert_hits_bitwise_equal(a: Hits, b: Hits, label: str = "") -> None:
    """t, prim, u, v equal bit for bit (float32 compared as uint32, so -0.0 and +0.0 differ):
    for two code paths of one renderer that must give identical answers (packets and single
    rays, the packet and one-ray OpenCL kernels), stricter than ``_assert_same_hits``."""
    for name in ("t", "prim", "u", "v"):
        x, y = getattr(a, name), getattr(b, name)
        diff = np.flatnonzero(x.view(np.uint32) != y.view(np.uint32)) if x.dtype == np.float32 \
            else np.flatnonzero(x != y)
        assert diff.size == 0, (f"{label}: {name} differs on {diff.size} of {len(x)} rays "
                                f"(first: ray {diff[0]}: {x[diff[0]]} vs {y[diff[0]]})")


def _compare_with_oracle(renderer: Renderer, scene: Scene, rays: RayBatch, ref: Hits, hits: Hits,
                         label: str) -> None:
    n = len(rays)
    _assert_no_nan(renderer, hits, f"{label} rays")
    if len(hits) != n:
        _fail(renderer, f"intersect() returned {len(hits)} hits for {n} {label} rays.")
    allowed = int(np.floor(HIT_MISS_RATE * n))
    t_ref = np.asarray(ref.t, np.float64)
    t = np.asarray(hits.t, np.float64)
    dlen = np.linalg.norm(rays.directions.astype(np.float64), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        abs_t = ABS_T_REL * _scale(scene) / dlen
    problems = []

    false_miss = ref.hit & ~hits.hit
    false_hit = ~ref.hit & hits.hit
    fm = np.flatnonzero(false_miss)
    fh = np.flatnonzero(false_hit)
    fm_bad = fm[~near_edge(scene, rays, fm, ref.t, ref.prim)]
    fh_bad = fh[~near_edge(scene, rays, fh, hits.t, hits.prim)]
    if len(fm_bad) + len(fh_bad) > allowed:
        if len(fm_bad):
            i = int(fm_bad[0])
            problems.append(f"misses {len(fm_bad)} of {n} {label} rays that the oracle hits away from "
                            f"any edge (first: ray {i}, oracle t={t_ref[i]:.9g} prim {ref.prim[i]})")
        if len(fh_bad):
            i = int(fh_bad[0])
            problems.append(f"hits {len(fh_bad)} of {n} {label} rays that the oracle misses (first: ray "
                            f"{i}, t={t[i]:.9g} prim {hits.prim[i]})")

    both = ref.hit & hits.hit
    same = both & (ref.prim == hits.prim)
    with np.errstate(invalid="ignore"):
        t_bad = same & ~(np.abs(t - t_ref) <= T_RTOL * t_ref + abs_t)
    if t_bad.any():
        i = _first(t_bad)
        problems.append(f"t differs from the oracle's by more than {T_RTOL:g} relative on {int(t_bad.sum())} "
                        f"of {n} {label} rays (first: ray {i}, t={t[i]:.9g} vs oracle {t_ref[i]:.9g})")
    diff = both & (ref.prim != hits.prim)
    with np.errstate(invalid="ignore"):
        tie = diff & (np.abs(t - t_ref) <= TIE_RTOL * t_ref + abs_t)
    dp = np.flatnonzero(diff & ~tie)
    dp_bad = dp[~near_edge(scene, rays, dp, ref.t, ref.prim)]
    if len(dp_bad):
        i = int(dp_bad[0])
        problems.append(f"hits a different triangle than the oracle at a different distance on {len(dp_bad)} "
                        f"of {n} {label} rays (first: ray {i}, prim {hits.prim[i]} at t={t[i]:.9g} vs "
                        f"oracle prim {ref.prim[i]} at t={t_ref[i]:.9g})")
    if problems:
        bad = np.union1d(np.union1d(fm_bad, fh_bad), np.union1d(dp_bad, np.flatnonzero(t_bad)))
        path = _evidence(renderer, label, ray=bad, origins=rays.origins[bad], directions=rays.directions[bad],
                         tmin=rays.tmin[bad], tmax=rays.tmax[bad], t=hits.t[bad], prim=hits.prim[bad],
                         oracle_t=ref.t[bad], oracle_prim=ref.prim[bad])
        _fail(renderer, "; ".join(problems) + f". Evidence: {path}")


def _compare_occlusion(renderer: Renderer, scene: Scene, shadows, ref_occ, ref_hits: Hits, occ, label):
    rays = shadows.batch
    k = len(rays)
    occ = np.asarray(occ)
    if occ.shape != (k,) or occ.dtype != np.bool_:
        _fail(renderer, f"occluded() returned {occ.dtype} {occ.shape} for {k} {label} shadow rays; "
                        f"expected ({k},) bool.")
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
        path = _evidence(renderer, f"{label}-shadow", ray=bad, origins=rays.origins[bad],
                         directions=rays.directions[bad], tmax=rays.tmax[bad], occluded=occ[bad],
                         oracle_occluded=ref_occ[bad])
        _fail(renderer, f"occluded() disagrees with the oracle on {len(bad)} of {k} {label} shadow rays away "
                        f"from any edge (first: ray {i}: {bool(occ[i])} vs oracle {bool(ref_occ[i])}). "
                        f"Evidence: {path}")


def _check_against_oracle(renderer: Renderer, scene_fn, width: int, height: int, label: str):
    scene, rays, ref, shadows, ref_occ, ref_occ_hits = _reference(scene_fn, width, height)
    renderer.build(scene)
    hits = renderer.intersect(rays)
    _compare_with_oracle(renderer, scene, rays, ref, hits, label)
    if len(shadows):
        occ = renderer.occluded(shadows.batch)
        _compare_occlusion(renderer, scene, shadows, ref_occ, ref_occ_hits, occ, label)


# --------------------------------------------------------------------------- contract rules


def check_rays_not_mutated(renderer: Renderer):
    """intersect(), occluded() (and counters) leave every field of the RayBatch bit-identical."""
    renderer.build(S.soup())
    rays = _soup_rays()
    before = rays.copy()
    calls = [("intersect()", lambda: renderer.intersect(rays)), ("occluded()", lambda: renderer.occluded(rays))]
    if renderer.capabilities.counters:
        calls.append(("intersect(counters=True)", lambda: renderer.intersect(rays, counters=True)))
    for what, call in calls:
        call()
        for field in ("origins", "directions", "tmin", "tmax"):
            a, b = getattr(before, field), getattr(rays, field)
            changed = ~((a == b) | (np.isnan(a) & np.isnan(b)))
            if changed.ndim == 2:
                changed = changed.any(axis=1)
            if changed.any():
                _fail(renderer, f"{what} modifies rays.{field} ({int(changed.sum())} of {len(rays)} rays "
                                f"changed, first: ray {_first(changed)}). Copy the arrays before writing.")


def check_build_is_idempotent(renderer: Renderer):
    """build() twice, or after building another scene, gives the same hits as a fresh build."""
    rays = _soup_rays()
    renderer.build(S.soup())
    first = renderer.intersect(rays)
    occ1 = renderer.occluded(rays)
    renderer.build(S.soup())
    _assert_same_hits(renderer, first, renderer.intersect(rays), "a second build() of the same scene",
                      "build() must replace, not add to, the previous structure.")
    renderer.build(S.stairs())
    stairs_rays = pipeline.primary_rays(S.stairs().camera.with_resolution(24, 24))
    fresh = _fresh(renderer)
    fresh.build(S.stairs())
    _assert_same_hits(renderer, fresh.intersect(stairs_rays), renderer.intersect(stairs_rays),
                      "building another scene after the first", "build() must not keep state from the previous scene.")
    fresh.close()
    renderer.build(S.soup())
    _assert_same_hits(renderer, first, renderer.intersect(rays), "building another scene in between",
                      "build() must not keep state from the previous scene.")
    occ2 = renderer.occluded(rays)
    if not np.array_equal(occ1, occ2):
        i = _first(occ1 != occ2)
        _fail(renderer, f"occluded() changes after a rebuild on {int((occ1 != occ2).sum())} of {len(rays)} rays "
                        f"(first: ray {i}).")


def check_hits_invariant_to_batch_split(renderer: Renderer, batch: int = 7):
    """Tracing in chunks of ``batch`` rays gives bit-identical hits and occlusion."""
    renderer.build(S.soup())
    rays = _soup_rays()
    # Batch 1 means one call per ray; 300 calls already show a dependence and stay cheap on
    # renderers with a per-call launch cost (GPU, Mitsuba).
    rays = rays.subset(slice(0, min(len(rays), 300 * batch)))
    whole = renderer.intersect(rays)
    whole_occ = renderer.occluded(rays)
    parts, occ = [], []
    for s in range(0, len(rays), batch):
        sub = rays.subset(slice(s, s + batch))
        parts.append(renderer.intersect(sub))
        occ.append(renderer.occluded(sub))
    _assert_same_hits(renderer, whole, Hits.concat(parts), f"splitting {len(rays)} rays into batches of {batch}",
                      "Rays must be independent of their batch.")
    occ = np.concatenate(occ)
    if not np.array_equal(whole_occ, occ):
        i = _first(whole_occ != occ)
        _fail(renderer, f"occluded() changes for {int((whole_occ != occ).sum())} of {len(rays)} rays when split "
                        f"into batches of {batch} (first: ray {i}).")


def check_hits_invariant_to_ray_order(renderer: Renderer):
    """A permuted batch gives the permuted hits, bit for bit."""
    renderer.build(S.soup())
    rays = _soup_rays()
    perm = np.random.default_rng(3).permutation(len(rays))
    whole = renderer.intersect(rays)
    shuffled = renderer.intersect(rays.subset(perm))
    back = Hits(*(np.ascontiguousarray(np.empty_like(getattr(shuffled, f))) for f in ("t", "prim", "u", "v")))
    for f in ("t", "prim", "u", "v"):
        getattr(back, f)[perm] = getattr(shuffled, f)
    _assert_same_hits(renderer, whole, back, "permuting the rays", "Rays must be independent of their order.")
    occ = renderer.occluded(rays)
    occ_back = np.empty_like(occ)
    occ_back[perm] = renderer.occluded(rays.subset(perm))
    if not np.array_equal(occ, occ_back):
        i = _first(occ != occ_back)
        _fail(renderer, f"occluded() changes for {int((occ != occ_back).sum())} of {len(rays)} rays when the "
                        f"batch is permuted (first: ray {i}).")


def check_miss_convention(renderer: Renderer):
    """A miss is t = +inf, prim = -1, u = v = 0; a hit has finite t in [tmin, tmax], a valid prim."""
    scene = S.soup()
    renderer.build(scene)
    rays = _soup_rays()
    # Rays pointing away from the soup's bounds: guaranteed misses.
    rng = np.random.default_rng(11)
    away_o = rng.uniform(3, 4, (200, 3)) * np.sign(rng.normal(size=(200, 3)))
    away = RayBatch.make(away_o, away_o * rng.uniform(0.5, 2, (200, 1)))
    for what, rb in (("random", rays), ("outward", away)):
        h = renderer.intersect(rb)
        if len(h) != len(rb):
            _fail(renderer, f"intersect() returned {len(h)} hits for {len(rb)} rays.")
        miss = h.prim < 0
        bad = miss & ~((h.t == np.inf) & (h.prim == -1) & (h.u == 0) & (h.v == 0))
        if bad.any():
            i = _first(bad)
            _fail(renderer, f"{int(bad.sum())} of {len(rb)} {what} rays miss without the miss convention "
                            f"t=inf, prim=-1, u=v=0 (first: ray {i}: t={h.t[i]}, prim={h.prim[i]}, "
                            f"u={h.u[i]}, v={h.v[i]}).")
        hit = ~miss
        with np.errstate(invalid="ignore"):
            bad = hit & ~((h.prim < scene.n_triangles) & np.isfinite(h.t)
                          & (h.t >= rb.tmin) & (h.t <= rb.tmax))
        if bad.any():
            i = _first(bad)
            _fail(renderer, f"{int(bad.sum())} of {len(rb)} {what} rays report a hit with an invalid prim or t "
                            f"outside [tmin, tmax] (first: ray {i}: t={h.t[i]}, prim={h.prim[i]}, "
                            f"tmax={rb.tmax[i]}).")
        if what == "outward" and hit.any():
            i = _first(hit)
            _fail(renderer, f"{int(hit.sum())} of {len(rb)} rays pointing away from the scene report a hit "
                            f"(first: ray {i}, prim {h.prim[i]}).")
    empty = rays.subset(slice(0, 0))
    h = renderer.intersect(empty)
    occ = np.asarray(renderer.occluded(empty))
    if len(h) != 0 or occ.shape != (0,):
        _fail(renderer, f"an empty batch returns {len(h)} hits and occluded of shape {occ.shape}; expected 0 and (0,).")


_TMAX_SCALE = {"below": 1 - 1e-5, "above": 1 + 1e-5, "half": 0.5}


def check_occluded_agrees_with_intersect(renderer: Renderer, tmax: str = "inf"):
    """occluded(r) is True exactly where intersect(r) finds a hit with tmin <= t <= tmax.

    ``tmax`` variant: "inf" (the rays' own tmax), "below"/"above" (1e-5 relative below/above
    each ray's closest hit t, so the window just excludes/includes it), "half" (half of it).
    """
    renderer.build(S.soup())
    rays = _soup_rays()
    base = renderer.intersect(rays)
    if tmax != "inf":
        t = np.where(base.hit, np.asarray(base.t, np.float64), 1.0)
        new_tmax = (t * _TMAX_SCALE[tmax]).astype(np.float32)
        rays = RayBatch(rays.origins, rays.directions, rays.tmin, np.ascontiguousarray(new_tmax))
    hits = renderer.intersect(rays)
    occ = np.asarray(renderer.occluded(rays))
    n = len(rays)
    if occ.shape != (n,) or occ.dtype != np.bool_:
        _fail(renderer, f"occluded() returned {occ.dtype} {occ.shape}; expected ({n},) bool.")
    with np.errstate(invalid="ignore"):
        beyond = hits.hit & ~(hits.t <= rays.tmax)
    if beyond.any():
        i = _first(beyond)
        _fail(renderer, f"intersect() returns {int(beyond.sum())} of {n} hits beyond tmax (first: ray {i}: "
                        f"t={hits.t[i]} > tmax={rays.tmax[i]}).")
    blocks = occ & ~hits.hit
    if blocks.any():
        _fail(renderer, f"occluded() blocks {int(blocks.sum())} of {n} rays where intersect() finds no hit "
                        f"within tmax (first: ray {_first(blocks)}).")
    passes = ~occ & hits.hit
    if passes.any():
        _fail(renderer, f"occluded() passes {int(passes.sum())} of {n} rays where intersect() finds a hit "
                        f"within tmax (first: ray {_first(passes)}).")
    if tmax == "above":
        lost = base.hit & ~hits.hit
        if lost.any():
            i = _first(lost)
            _fail(renderer, f"intersect() loses {int(lost.sum())} of {n} hits when tmax is raised to 1e-5 above "
                            f"their own t (first: ray {i}, t={base.t[i]}).")


def check_tmin_tmax_window(renderer: Renderer):
    """A [tmin, tmax] window that excludes the nearest hit finds the next one (parallel layers)."""
    scene = S.layers(4)
    renderer.build(scene)
    rng = np.random.default_rng(5)
    n = 64
    o = np.column_stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n), np.zeros(n)])
    d = np.column_stack([rng.uniform(-0.1, 0.1, n), rng.uniform(-0.1, 0.1, n), np.ones(n)])
    # (tmin, tmax) -> expected layer (its t), None for a miss; layer j is at z = j, so t = j.
    windows = [((0.0, np.inf), 1), ((1.5, np.inf), 2), ((0.0, 0.5), None), ((1.5, 2.5), 2),
               ((2.5, 3.5), 3), ((3.5, 10.0), 4), ((4.5, np.inf), None), ((1.2, 1.8), None),
               ((3.0, 2.0), None)]
    for (lo, hi), layer in windows:
        rays = RayBatch.make(o, d, lo, hi)
        h = renderer.intersect(rays)
        occ = np.asarray(renderer.occluded(rays))
        if layer is None:
            wrong = h.hit | occ
            if wrong.any():
                i = _first(wrong)
                _fail(renderer, f"with t in [{lo}, {hi}] (no layer inside) {int(wrong.sum())} of {n} rays report a "
                                f"hit or occlusion (first: ray {i}: t={h.t[i]}, occluded={bool(occ[i])}).")
            continue
        with np.errstate(invalid="ignore"):
            wrong = ~(np.abs(np.asarray(h.t, np.float64) - layer) <= 1e-5 * layer) | ~occ
        if wrong.any():
            i = _first(wrong)
            _fail(renderer, f"with t in [{lo}, {hi}] {int(wrong.sum())} of {n} rays do not hit layer z={layer} at "
                            f"t={layer} (first: ray {i}: t={h.t[i]}, occluded={bool(occ[i])}).")


def _hard_rays() -> RayBatch:
    """Rays that provoke 0·inf and 0/0: zero and -0.0 components, zero length, starting inside
    the bounds, on a vertex, in a face's plane, tiny and huge directions."""
    comps = (-1.0, -0.0, 0.0, 1.0)
    dirs = np.array([(a, b, c) for a in comps for b in comps for c in comps], np.float64)  # incl. zero-length
    origins = [(0.3, 0.2, 0.1), (0.0, 0.0, 0.0), (4.0, 4.0, 4.0), (4.0, 0.0, 0.0), (4.0, 1.5, 2.5),
               (-4.0, -4.0, 0.5), (9.0, 0.0, 0.0), (0.0, -0.0, 9.0), (1.0, 3.0, 2.0)]
    o = np.repeat(np.asarray(origins), len(dirs), axis=0)
    d = np.tile(dirs, (len(origins), 1))
    extra_o = np.array([(0.3, 0.2, 0.1)] * 4 + [(-9.0, 0.5, 0.5)] * 2)
    extra_d = np.array([(1e-20, 0, 0), (0, 1e15, 0), (1e-20, -1e-20, 1e-20), (-0.0, 0.0, 1e-30),
                        (1, 0, 0), (1, -0.0, 0.0)])
    return RayBatch.make(np.vstack([o, extra_o]), np.vstack([d, extra_d]))


def check_no_nan_outputs(renderer: Renderer):
    """No NaN anywhere for degenerate rays; zero-length directions miss and are not occluded."""
    rays = _hard_rays()
    zero = ~np.any(rays.directions != 0, axis=1)
    for scene in (S.grid_cube(4), S.stairs()):
        renderer.build(scene)
        h = renderer.intersect(rays)
        _assert_no_nan(renderer, h, f"degenerate rays on {scene.name}")
        occ = np.asarray(renderer.occluded(rays))
        if occ.dtype != np.bool_:
            _fail(renderer, f"occluded() returned dtype {occ.dtype}; expected bool.")
        wrong = zero & (h.hit | occ)
        if wrong.any():
            i = _first(wrong)
            _fail(renderer, f"{int(wrong.sum())} of {int(zero.sum())} zero-length directions report a hit or "
                            f"occlusion on {scene.name} (first: ray {i}, direction {rays.directions[i]}); a ray "
                            f"without direction must miss.")
        if renderer.capabilities.counters:
            hc = renderer.intersect(rays, counters=True)
            _assert_no_nan(renderer, hc, f"degenerate rays with counters on {scene.name}")


# --------------------------------------------------------------------------- agreement with the oracle


def check_matches_oracle_on_stairs(renderer: Renderer):
    """Camera rays over the stairs agree with the oracle, and vertical rays hit the analytic tread."""
    _check_against_oracle(renderer, S.stairs, 48, 48, "stairs")
    steps = 6
    rng = np.random.default_rng(9)
    k = np.repeat(np.arange(steps), 16)
    x = k + rng.uniform(0.05, 0.95, len(k))
    z = rng.uniform(0.2, 3.8, len(k))
    h0 = steps + 2.0
    rays = RayBatch.make(np.column_stack([x, np.full(len(k), h0), z]),
                         np.broadcast_to(np.array([0.0, -1.0, 0.0]), (len(k), 3)))
    h = renderer.intersect(rays)
    expect_t = h0 - (k + 1)
    with np.errstate(invalid="ignore"):
        wrong = ~(np.abs(np.asarray(h.t, np.float64) - expect_t) <= 1e-5 * expect_t) | ~np.isin(h.prim - 4 * k, (0, 1))
    if wrong.any():
        i = _first(wrong)
        _fail(renderer, f"{int(wrong.sum())} of {len(k)} vertical rays miss the analytic tread (first: ray {i} over "
                        f"step {k[i]}: t={h.t[i]} prim {h.prim[i]}, expected t={expect_t[i]} prim {4 * k[i]} or "
                        f"{4 * k[i] + 1}).")


def check_matches_oracle_on_cornell(renderer: Renderer):
    """The Cornell box at 64x64: primary and shadow rays agree with the oracle."""
    _check_against_oracle(renderer, S.cornell, 64, 64, "cornell")


def check_matches_oracle_on_procedural(renderer: Renderer):
    """A ~5k-triangle blob at 64x64: primary and shadow rays agree with the oracle."""
    _check_against_oracle(renderer, S.blob, 64, 64, "blob")


def check_matches_oracle_on_real_mesh(renderer: Renderer):
    """The Stanford bunny (69k triangles) at 40x40, when ../shared/meshes is present.

    40x40 keeps brute-force renderers (naive: 69k triangles per ray) to seconds; the runner's
    suites compare full-resolution images."""
    if S.real_mesh_path() is None:
        raise unittest.SkipTest(f"no real mesh: {S.MESHES / 'bunny.ply'} is absent")
    _check_against_oracle(renderer, S.bunny, 40, 40, "bunny")


@_requires("robust_watertight")
def check_edges_and_vertices_watertight(renderer: Renderer):
    """Rays aimed exactly (or to within an ULP, from inside) at shared edges, vertices and
    diagonals of a closed cube never miss."""
    half = 4
    scene = S.grid_cube(half)
    renderer.build(scene)
    o_list, d_list = [], []
    # From inside, to every vertex and every edge midpoint: d = target - o exactly (dyadic values).
    inside = np.array([(0.25, 0.125, 0.375), (-1.5, 0.5, 2.0)])
    verts = scene.vertices.astype(np.float64)
    f = scene.faces
    mids = np.unique(np.vstack([(verts[f[:, a]] + verts[f[:, b]]) / 2 for a, b in ((0, 1), (1, 2), (2, 0))]), axis=0)
    targets = np.vstack([verts, mids])
    for o in inside:
        o_list.append(np.broadcast_to(o, targets.shape))
        d_list.append(targets - o)
    # From inside points that are not dyadic: d = target - o rounds, so the ray passes within an
    # ULP of the vertex or edge, on an unpredictable side. From inside a closed mesh every ray must
    # hit whatever side it passes on; this is where a non-watertight test leaks.
    for o in np.array([(0.3, 0.1, 0.7), (-1.1, 2.3, -0.9), (3.3, -3.7, 0.1)]):
        o_list.append(np.broadcast_to(o, targets.shape))
        d_list.append(targets - o)
    # From outside, onto every face's interior grid points (vertices, edge midpoints, diagonal
    # midpoints): axis-aligned and oblique, hitting at t = 1.
    g = np.arange(-2 * half + 1, 2 * half) / 2.0
    uu, vv = np.meshgrid(g, g)
    for axis in range(3):
        for side in (-1, 1):
            pts = np.zeros((uu.size, 3))
            pts[:, axis] = side * half
            pts[:, (axis + 1) % 3] = uu.ravel()
            pts[:, (axis + 2) % 3] = vv.ravel()
            for off in ((0, 0, 5), (3, 2, 6), (-1, 2, 2)):
                step = np.zeros(3)
                step[axis] = side * off[2]
                step[(axis + 1) % 3] = off[0]
                step[(axis + 2) % 3] = off[1]
                o_list.append(pts + step)
                d_list.append(np.broadcast_to(-step, pts.shape))
    rays = RayBatch.make(np.vstack(o_list), np.vstack(d_list))
    h = renderer.intersect(rays)
    occ = np.asarray(renderer.occluded(rays))
    n = len(rays)
    miss = ~h.hit
    if miss.any():
        i = _first(miss)
        _fail(renderer, f"{int(miss.sum())} of {n} rays aimed at shared edges and vertices of a closed cube (exactly, "
                        f"or within an ULP from inside) miss (first: ray {i}, origin {rays.origins[i]}, direction {rays.directions[i]}); the "
                        f"renderer declares robust_watertight=True.")
    if (~occ).any():
        i = _first(~occ)
        _fail(renderer, f"occluded() passes {int((~occ).sum())} of {n} rays aimed at shared edges and vertices "
                        f"of a closed cube (first: ray {i}); the renderer declares robust_watertight=True.")
    with np.errstate(invalid="ignore"):
        off = ~(np.abs(np.asarray(h.t, np.float64) - 1.0) <= 1e-5)
    if off.any():
        i = _first(off)
        _fail(renderer, f"{int(off.sum())} of {n} rays aimed at edges and vertices hit at t != 1 ± 1e-5 (first: "
                        f"ray {i}: t={h.t[i]}).")


@_requires("counters")
def check_counters_shape(renderer: Renderer):
    """counters=True fills Hits.nodes and/or Hits.tris with (N,) int32 >= 0 and changes no hit."""
    renderer.build(S.soup())
    rays = _soup_rays()
    plain = renderer.intersect(rays)
    counted = renderer.intersect(rays, counters=True)
    if counted.nodes is None and counted.tris is None:
        _fail(renderer, "intersect(counters=True) returns neither Hits.nodes nor Hits.tris, but the renderer "
                        "declares counters=True.")
    for field in ("nodes", "tris"):
        c = getattr(counted, field)
        if c is None:
            continue
        if (c < 0).any():
            _fail(renderer, f"Hits.{field} is negative for {int((c < 0).sum())} of {len(rays)} rays "
                            f"(first: ray {_first(c < 0)}).")
        zero = plain.hit & (c == 0)
        if zero.any():
            _fail(renderer, f"Hits.{field} is 0 for {int(zero.sum())} rays that hit something (first: ray "
                            f"{_first(zero)}); a hit needs at least one {field[:-1]} visited.")
    _assert_same_hits(renderer, plain, counted, "counters=True", "Counting must not change the traversal.")


# --------------------------------------------------------------------------- the list


def all_checks() -> list:
    """Every check with its variants, in the order the suite runs them."""
    p = functools.partial
    return [
        check_rays_not_mutated,
        check_build_is_idempotent,
        p(check_hits_invariant_to_batch_split, batch=1),
        p(check_hits_invariant_to_batch_split, batch=7),
        p(check_hits_invariant_to_batch_split, batch=1000),
        check_hits_invariant_to_ray_order,
        check_miss_convention,
        p(check_occluded_agrees_with_intersect, tmax="inf"),
        p(check_occluded_agrees_with_intersect, tmax="below"),
        p(check_occluded_agrees_with_intersect, tmax="above"),
        p(check_occluded_agrees_with_intersect, tmax="half"),
        check_tmin_tmax_window,
        check_no_nan_outputs,
        check_matches_oracle_on_stairs,
        check_matches_oracle_on_cornell,
        check_matches_oracle_on_procedural,
        check_matches_oracle_on_real_mesh,
        check_edges_and_vertices_watertight,
        check_counters_shape,
    ]
