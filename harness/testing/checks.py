"""The conformance checks every raybench renderer must pass (scikit-learn ``estimator_checks``).

Each check is a function ``check_<subject>_<property>(renderer, **variant)`` taking a renderer
*instance* (it calls ``build`` itself) and raising ``CheckFailure`` (an ``AssertionError``) with
a message that names the renderer, what went wrong, how often and the first offending ray, and
ends with the rule it broke, e.g. ``kd-cpu: occluded() blocks 17 of 4096 rays where intersect()
finds no hit within tmax (first: ray 211). [occluded.blocks]``. Variants are
``functools.partial`` objects; ``all_checks()`` lists them and ``check_id`` names them
``check_hits_invariant_to_batch_split(batch=1)``. A check that needs a capability carries
``requires = ("counters",)``; callers skip it when ``type(r).capabilities_for(r.params)`` lacks
it (never by renderer name). A check that cannot run here (no real mesh) raises
``unittest.SkipTest``.

The rules (``harness.testing.rules``), the geometry the checks trace and judge with
(``harness.testing.geometry``) and the comparison with the oracle and its tolerances
(``harness.testing.agreement``) are modules of their own; their public names are importable
from here too.
"""
from __future__ import annotations

import functools
import unittest

import numpy as np

from harness import pipeline
from harness.contract import Capabilities, Hits, RayBatch, Renderer
from harness.testing import agreement as A
from harness.testing import geometry as G
from harness.testing import scenes as S
from harness.testing.agreement import (ABS_T_REL, HIT_MISS_RATE, T_RTOL, TIE_RTOL, compare_occlusion,  # noqa: F401
                                       compare_with_oracle, reference_occlusion_counts)
from harness.testing.geometry import (BATCH_RAYS, EDGE_TOL_REL, NEAR_FRACTIONS, edge_distance,  # noqa: F401
                                      edge_tolerance, hard_rays, near_edge, near_origin_rays, on_triangle,
                                      probe_rays)
from harness.testing.rules import RULES, CheckFailure, fail, first_ray  # noqa: F401

_hard_rays = hard_rays  # the name tests/renderers used before the kit moved into the package


# --------------------------------------------------------------------------- helpers


def _fresh(renderer: Renderer) -> Renderer:
    """A new instance with the same parameters (the check must not reuse built state)."""
    return type(renderer)(**renderer.params)


def capabilities_of(renderer: Renderer) -> Capabilities:
    """What this instance guarantees: ``type(r).capabilities_for(r.params)`` (a robust mode may add)."""
    return type(renderer).capabilities_for(renderer.params)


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


def _same_hits_diff(a: Hits, b: Hits) -> np.ndarray:
    diff = np.zeros(len(a), bool)
    for f in ("t", "prim", "u", "v"):
        x, y = getattr(a, f), getattr(b, f)
        diff |= ~((x == y) | (np.isnan(x) & np.isnan(y))) if x.dtype.kind == "f" else (x != y)
    return diff


def _assert_same_hits(renderer: Renderer, a: Hits, b: Hits, what: str, fix: str, rule: str):
    """Bitwise equality of t, prim, u, v (the contract's rules are exact, not approximate)."""
    if len(a) != len(b):
        fail(renderer, rule, f"{what} returns {len(b)} hits instead of {len(a)}. {fix}")
    diff = _same_hits_diff(a, b)
    if diff.any():
        i = first_ray(diff)
        fail(renderer, rule, f"{what} changes the hits of {int(diff.sum())} of {len(a)} rays (first: ray {i}: "
                              f"t={a.t[i]} prim={a.prim[i]} vs t={b.t[i]} prim={b.prim[i]}). {fix}")


def _assert_same_occ(renderer: Renderer, a: np.ndarray, b: np.ndarray, what: str, rule: str):
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or not np.array_equal(a, b):
        diff = (a != b) if a.shape == b.shape else np.ones(1, bool)
        fail(renderer, rule, f"occluded() changes for {int(diff.sum())} of {len(a)} rays {what} "
                              f"(first: ray {first_ray(diff)}).")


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


# --------------------------------------------------------------------------- contract rules


def check_rays_not_mutated(renderer: Renderer):
    """intersect(), occluded() (and counters) leave every field of the RayBatch bit-identical."""
    renderer.build(S.soup())
    calls = [("intersect()", "rays.mutated-by-intersect", lambda r: renderer.intersect(r)),
             ("occluded()", "rays.mutated-by-occluded", lambda r: renderer.occluded(r))]
    if capabilities_of(renderer).counters:
        calls.append(("intersect(counters=True)", "rays.mutated-by-counters",
                      lambda r: renderer.intersect(r, counters=True)))
    for what, rule, call in calls:
        rays = G.soup_rays()  # fresh for each call, so each call's own writes are seen
        before = rays.copy()
        call(rays)
        for field in ("origins", "directions", "tmin", "tmax"):
            a, b = getattr(before, field), getattr(rays, field)
            changed = ~((a == b) | (np.isnan(a) & np.isnan(b)))
            if changed.ndim == 2:
                changed = changed.any(axis=1)
            if changed.any():
                fail(renderer, rule, f"{what} modifies rays.{field} ({int(changed.sum())} of {len(rays)} rays "
                                      f"changed, first: ray {first_ray(changed)}). Copy the arrays before writing.")


def check_build_is_idempotent(renderer: Renderer):
    """build() twice, or after building another scene, gives the hits and occlusion of a fresh build.

    The sequence soup, soup, stairs, soup is compared step by step with a fresh instance built
    with that step's scene only."""
    soup_rays = G.soup_rays()
    stairs_rays = pipeline.primary_rays(S.stairs().camera.with_resolution(24, 24))
    steps = [(S.soup(), soup_rays, "the first build()"),
             (S.soup(), soup_rays, "a second build() of the same scene"),
             (S.stairs(), stairs_rays, "building another scene after the first"),
             (S.soup(), soup_rays, "building the first scene again after another")]
    expected = {}  # scene name -> (hits, occluded) of a fresh instance built with that scene only
    for scene, rays, _ in steps:
        if scene.name not in expected:
            fresh = _fresh(renderer)
            try:
                fresh.build(scene)
                expected[scene.name] = (fresh.intersect(rays), np.asarray(fresh.occluded(rays)))
            finally:
                fresh.close()
    for scene, rays, what in steps:
        renderer.build(scene)
        hits, occ = expected[scene.name]
        _assert_same_hits(renderer, hits, renderer.intersect(rays), what,
                          "build() must replace, not add to, the previous structure.",
                          "build.hits-depend-on-history")
        _assert_same_occ(renderer, occ, renderer.occluded(rays), f"after {what}",
                         "build.occluded-depends-on-history")


def check_hits_invariant_to_batch_split(renderer: Renderer, batch: int = 7):
    """Tracing in chunks of ``batch`` rays gives bit-identical hits and occlusion."""
    renderer.build(S.soup())
    rays = G.soup_rays()
    # Batch 1 means one call per ray; 300 calls already show a dependence and stay cheap on
    # renderers with a per-call launch cost (GPU, Mitsuba).
    rays = rays.subset(slice(0, min(len(rays), 300 * batch)))
    whole = renderer.intersect(rays)
    whole_occ = renderer.occluded(rays)
    parts, occ = [], []
    for s in range(0, len(rays), batch):
        sub = rays.subset(slice(s, s + batch))
        parts.append(renderer.intersect(sub))
        occ.append(np.asarray(renderer.occluded(sub)))
    _assert_same_hits(renderer, whole, Hits.concat(parts), f"splitting {len(rays)} rays into batches of {batch}",
                      "Rays must be independent of their batch.", "batch.hits")
    _assert_same_occ(renderer, whole_occ, np.concatenate(occ), f"when split into batches of {batch}", "batch.occluded")


def check_hits_invariant_to_ray_order(renderer: Renderer):
    """A permuted batch gives the permuted hits, bit for bit."""
    renderer.build(S.soup())
    rays = G.soup_rays()
    perm = np.random.default_rng(3).permutation(len(rays))
    whole = renderer.intersect(rays)
    shuffled = renderer.intersect(rays.subset(perm))
    back = Hits(*(np.ascontiguousarray(np.empty_like(getattr(shuffled, f))) for f in ("t", "prim", "u", "v")))
    for f in ("t", "prim", "u", "v"):
        getattr(back, f)[perm] = getattr(shuffled, f)
    _assert_same_hits(renderer, whole, back, "permuting the rays", "Rays must be independent of their order.",
                      "order.hits")
    occ = np.asarray(renderer.occluded(rays))
    occ_back = np.empty_like(occ)
    occ_back[perm] = renderer.occluded(rays.subset(perm))
    _assert_same_occ(renderer, occ, occ_back, "when the batch is permuted", "order.occluded")


def check_phases_match_intersect(renderer: Renderer):
    """The timed phases give the very answers of ``intersect``/``occluded`` (the harness times
    traversal on prepared rays, so a difference would time another computation), bit for bit;
    a batch prepared in one slot survives preparing another (primary and shadow rays coexist)."""
    renderer.build(S.soup())
    rays = G.soup_rays()
    rng = np.random.default_rng(17)
    other = RayBatch.make(rng.normal(size=(257, 3)) * 0.2, rng.normal(size=(257, 3)),
                          tmin=rng.uniform(0, 0.05, 257), tmax=rng.uniform(0.3, 4.0, 257))
    want_hits, want_occ = renderer.intersect(rays), np.asarray(renderer.occluded(other))
    resident = renderer.intersect_prepared(renderer.prepare(rays, "primary"))
    _check_device_clock(renderer, resident, "intersect_prepared")
    got = renderer.fetch_hits(resident)
    _assert_same_hits(renderer, want_hits, got, "through prepare / intersect_prepared / fetch_hits",
                      "The phases must compute exactly what intersect() does.", "phases.hits")
    resident = renderer.occluded_prepared(renderer.prepare(other, "shadow"))
    _check_device_clock(renderer, resident, "occluded_prepared")
    occ = np.asarray(renderer.fetch_occluded(resident))
    _assert_same_occ(renderer, want_occ, occ, "through prepare / occluded_prepared / fetch_occluded",
                     "phases.occluded")
    first = renderer.prepare(rays, "primary")
    renderer.prepare(other, "shadow")
    again = renderer.fetch_hits(renderer.intersect_prepared(first))
    if len(again) != len(want_hits) or not all(
            np.array_equal(getattr(again, f), getattr(want_hits, f)) for f in ("t", "prim", "u", "v")):
        fail(renderer, "phases.slots", "rays prepared in slot 'primary' give other hits after a batch was "
                                        "prepared in slot 'shadow'. Keep each slot's memory apart.")


def _check_device_clock(renderer: Renderer, result, call: str):
    """``device_seconds`` of a ``*_prepared`` result: None (no device clock) or seconds >= 0."""
    sec = renderer.device_seconds(result)
    if sec is not None and not (isinstance(sec, (int, float, np.floating)) and np.isfinite(sec) and sec >= 0):
        fail(renderer, "phases.clock", f"device_seconds of {call}'s result is {sec!r}: return the device's "
                                        "seconds for that call (>= 0), or None when there is no device clock.")


_TMAX_SCALE = {"below": 1 - 1e-5, "above": 1 + 1e-5, "half": 0.5}


def check_miss_convention(renderer: Renderer):
    """A miss is t = +inf, prim = -1, u = v = 0; a hit has finite t in [tmin, tmax], a valid prim."""
    scene = S.soup()
    renderer.build(scene)
    rays = G.soup_rays()
    # Rays pointing away from the soup's bounds: guaranteed misses.
    rng = np.random.default_rng(11)
    away_o = rng.uniform(3, 4, (200, 3)) * np.sign(rng.normal(size=(200, 3)))
    away = RayBatch.make(away_o, away_o * rng.uniform(0.5, 2, (200, 1)))
    for what, rb in (("random", rays), ("outward", away)):
        h = renderer.intersect(rb)
        if len(h) != len(rb):
            fail(renderer, "miss.count", f"intersect() returned {len(h)} hits for {len(rb)} {what} rays.")
        miss = h.prim < 0
        bad = miss & ~((h.t == np.inf) & (h.prim == -1) & (h.u == 0) & (h.v == 0))
        if bad.any():
            i = first_ray(bad)
            fail(renderer, "miss.sentinel",
                  f"{int(bad.sum())} of {len(rb)} {what} rays miss without the miss convention "
                  f"t=inf, prim=-1, u=v=0 (first: ray {i}: t={h.t[i]}, prim={h.prim[i]}, u={h.u[i]}, v={h.v[i]}).")
        hit = ~miss
        with np.errstate(invalid="ignore"):
            bad = hit & ~((h.prim < scene.n_triangles) & np.isfinite(h.t) & (h.t >= rb.tmin) & (h.t <= rb.tmax))
        if bad.any():
            i = first_ray(bad)
            fail(renderer, "miss.invalid-hit",
                  f"{int(bad.sum())} of {len(rb)} {what} rays report a hit with an invalid prim or t outside "
                  f"[tmin, tmax] (first: ray {i}: t={h.t[i]}, prim={h.prim[i]}, tmax={rb.tmax[i]}).")
        if what == "outward" and hit.any():
            i = first_ray(hit)
            fail(renderer, "miss.outward-hit", f"{int(hit.sum())} of {len(rb)} rays pointing away from the scene "
                                                f"report a hit (first: ray {i}, prim {h.prim[i]}).")
    empty = rays.subset(slice(0, 0))
    h = renderer.intersect(empty)
    occ = np.asarray(renderer.occluded(empty))
    if len(h) != 0 or occ.shape != (0,):
        fail(renderer, "miss.empty-batch", f"an empty batch returns {len(h)} hits and occluded of shape "
                                            f"{occ.shape}; expected 0 and (0,).")


def check_occluded_agrees_with_intersect(renderer: Renderer, tmax: str = "inf"):
    """occluded(r) is True exactly where intersect(r) finds a hit with tmin <= t <= tmax.

    ``tmax`` variant: "inf" (the rays' own tmax), "below"/"above" (1e-5 relative below/above
    each ray's closest hit t, so the window just excludes/includes it), "half" (half of it).
    """
    renderer.build(S.soup())
    rays = G.soup_rays()
    base = renderer.intersect(rays)
    if tmax != "inf":
        t = np.where(base.hit, np.asarray(base.t, np.float64), 1.0)
        new_tmax = (t * _TMAX_SCALE[tmax]).astype(np.float32)
        rays = RayBatch(rays.origins, rays.directions, rays.tmin, np.ascontiguousarray(new_tmax))
    hits = renderer.intersect(rays)
    occ = np.asarray(renderer.occluded(rays))
    n = len(rays)
    if occ.shape != (n,) or occ.dtype != np.bool_:
        fail(renderer, "occluded.dtype", f"occluded() returned {occ.dtype} {occ.shape}; expected ({n},) bool.")
    with np.errstate(invalid="ignore"):
        beyond = hits.hit & ~(hits.t <= rays.tmax)
    if beyond.any():
        i = first_ray(beyond)
        fail(renderer, "occluded.beyond-tmax", f"intersect() returns {int(beyond.sum())} of {n} hits beyond tmax "
                                                f"(first: ray {i}: t={hits.t[i]} > tmax={rays.tmax[i]}).")
    blocks = occ & ~hits.hit
    if blocks.any():
        fail(renderer, "occluded.blocks", f"occluded() blocks {int(blocks.sum())} of {n} rays where intersect() "
                                           f"finds no hit within tmax (first: ray {first_ray(blocks)}).")
    passes = ~occ & hits.hit
    if passes.any():
        fail(renderer, "occluded.passes", f"occluded() passes {int(passes.sum())} of {n} rays where intersect() "
                                           f"finds a hit within tmax (first: ray {first_ray(passes)}).")
    if tmax == "above":
        lost = base.hit & ~hits.hit
        if lost.any():
            i = first_ray(lost)
            fail(renderer, "occluded.lost-above", f"intersect() loses {int(lost.sum())} of {n} hits when tmax is "
                                                   f"raised to 1e-5 above their own t (first: ray {i}, t={base.t[i]}).")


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
                i = first_ray(wrong)
                fail(renderer, "window.false-hit",
                      f"with t in [{lo}, {hi}] (no layer inside) {int(wrong.sum())} of {n} rays report a "
                      f"hit or occlusion (first: ray {i}: t={h.t[i]}, occluded={bool(occ[i])}).")
            continue
        with np.errstate(invalid="ignore"):
            wrong = ~(np.abs(np.asarray(h.t, np.float64) - layer) <= 1e-5 * layer) | ~occ
        if wrong.any():
            i = first_ray(wrong)
            fail(renderer, "window.wrong-layer",
                  f"with t in [{lo}, {hi}] {int(wrong.sum())} of {n} rays do not hit layer z={layer} at "
                  f"t={layer} (first: ray {i}: t={h.t[i]}, occluded={bool(occ[i])}).")


def check_no_nan_outputs(renderer: Renderer):
    """No NaN anywhere for degenerate rays; zero-length directions miss and are not occluded."""
    rays = G.hard_rays()
    zero = ~np.any(rays.directions != 0, axis=1)
    for scene in (S.grid_cube(4), S.stairs()):
        renderer.build(scene)
        h = renderer.intersect(rays)
        A.assert_no_nan(renderer, h, f"degenerate rays on {scene.name}", "nan.values")
        occ = np.asarray(renderer.occluded(rays))
        if occ.dtype != np.bool_:
            fail(renderer, "nan.occluded-dtype", f"occluded() returned dtype {occ.dtype}; expected bool.")
        wrong = zero & (h.hit | occ)
        if wrong.any():
            i = first_ray(wrong)
            fail(renderer, "nan.zero-direction",
                  f"{int(wrong.sum())} of {int(zero.sum())} zero-length directions report a hit or "
                  f"occlusion on {scene.name} (first: ray {i}, direction {rays.directions[i]}); a ray "
                  f"without direction must miss.")
        if capabilities_of(renderer).counters:
            hc = renderer.intersect(rays, counters=True)
            A.assert_no_nan(renderer, hc, f"degenerate rays with counters on {scene.name}", "nan.counters")


# --------------------------------------------------------------------------- agreement with the oracle


def check_near_origin_hits(renderer: Renderer, scene: str = "closed"):
    """Hits a fraction of the scene's size from the ray origin (``near_origin_rays``): closest
    hits and occlusion agree with the oracle (a renderer must not drop hits near the origin)."""
    sc, rays = G.near_origin_rays(scene)
    oracle = A.oracle()
    oracle.build(sc)
    ref, ref_occ = oracle.intersect(rays), np.asarray(oracle.occluded(rays))
    oracle.close()
    renderer.build(sc)
    label = f"near-origin {sc.name}"
    A.compare_with_oracle(renderer, sc, rays, ref, renderer.intersect(rays), label)
    A.compare_occlusion(renderer, sc, rays, ref_occ, ref, renderer.occluded(rays), label)


def check_matches_oracle_on_stairs(renderer: Renderer):
    """Camera rays over the stairs agree with the oracle, and vertical rays hit the analytic tread."""
    A.check_against_oracle(renderer, S.stairs, 48, 48, "stairs")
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
        i = first_ray(wrong)
        fail(renderer, "stairs.analytic",
              f"{int(wrong.sum())} of {len(k)} vertical rays miss the analytic tread (first: ray {i} over "
              f"step {k[i]}: t={h.t[i]} prim {h.prim[i]}, expected t={expect_t[i]} prim {4 * k[i]} or "
              f"{4 * k[i] + 1}).")


def check_matches_oracle_on_cornell(renderer: Renderer):
    """The Cornell box at 64x64: primary, shadow and probe rays agree with the oracle."""
    A.check_against_oracle(renderer, S.cornell, 64, 64, "cornell")


def check_matches_oracle_on_procedural(renderer: Renderer):
    """A ~5k-triangle blob at 64x64: primary, shadow and probe rays agree with the oracle."""
    A.check_against_oracle(renderer, S.blob, 64, 64, "blob")


def check_matches_oracle_on_real_mesh(renderer: Renderer):
    """The Stanford bunny (69k triangles) at 40x40, when the meshes folder has it.

    40x40 keeps brute-force renderers (naive: 69k triangles per ray) to seconds; the runner's
    suites compare full-resolution images."""
    if S.real_mesh_path() is None:
        raise unittest.SkipTest(f"no real mesh: {S.MESHES / 'bunny.ply'} is absent (set RAYBENCH_MESHES)")
    A.check_against_oracle(renderer, S.bunny, 40, 40, "bunny")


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
        i = first_ray(miss)
        fail(renderer, "watertight.miss",
              f"{int(miss.sum())} of {n} rays aimed at shared edges and vertices of a closed cube (exactly, "
              f"or within an ULP from inside) miss (first: ray {i}, origin {rays.origins[i]}, direction "
              f"{rays.directions[i]}); the renderer declares robust_watertight=True.")
    if (~occ).any():
        i = first_ray(~occ)
        fail(renderer, "watertight.occluded",
              f"occluded() passes {int((~occ).sum())} of {n} rays aimed at shared edges and vertices "
              f"of a closed cube (first: ray {i}); the renderer declares robust_watertight=True.")
    with np.errstate(invalid="ignore"):
        off = ~(np.abs(np.asarray(h.t, np.float64) - 1.0) <= 1e-5)
    if off.any():
        i = first_ray(off)
        fail(renderer, "watertight.t", f"{int(off.sum())} of {n} rays aimed at edges and vertices hit at "
                                        f"t != 1 ± 1e-5 (first: ray {i}: t={h.t[i]}).")


# Hits' counter fields and what one count of each is
_COUNTED = {"nodes": "node visited", "tris": "triangle tested", "boxes": "box tested"}


@_requires("counters")
def check_counters_shape(renderer: Renderer):
    """counters=True fills Hits.nodes and/or Hits.tris with (N,) int32 >= 0 (Hits.boxes too, where
    the renderer counts box tests) and changes no hit."""
    renderer.build(S.soup())
    rays = G.soup_rays()
    plain = renderer.intersect(rays)
    counted = renderer.intersect(rays, counters=True)
    if counted.nodes is None and counted.tris is None:
        fail(renderer, "counters.missing", "intersect(counters=True) returns neither Hits.nodes nor Hits.tris, "
                                            "but the renderer declares counters=True.")
    for field, unit in _COUNTED.items():
        c = getattr(counted, field)
        if c is None:
            continue
        if (c < 0).any():
            fail(renderer, "counters.negative", f"Hits.{field} is negative for {int((c < 0).sum())} of {len(rays)} "
                                                 f"rays (first: ray {first_ray(c < 0)}).")
        zero = plain.hit & (c == 0)
        if zero.any():
            fail(renderer, "counters.zero", f"Hits.{field} is 0 for {int(zero.sum())} rays that hit something "
                                             f"(first: ray {first_ray(zero)}); a hit needs at least one "
                                             f"{unit}.")
    _assert_same_hits(renderer, plain, counted, "counters=True", "Counting must not change the traversal.",
                      "counters.changes-hits")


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
        check_phases_match_intersect,
        check_miss_convention,
        p(check_occluded_agrees_with_intersect, tmax="inf"),
        p(check_occluded_agrees_with_intersect, tmax="below"),
        p(check_occluded_agrees_with_intersect, tmax="above"),
        p(check_occluded_agrees_with_intersect, tmax="half"),
        check_tmin_tmax_window,
        check_no_nan_outputs,
        p(check_near_origin_hits, scene="closed"),
        p(check_near_origin_hits, scene="open"),
        check_matches_oracle_on_stairs,
        check_matches_oracle_on_cornell,
        check_matches_oracle_on_procedural,
        check_matches_oracle_on_real_mesh,
        check_edges_and_vertices_watertight,
        check_counters_shape,
    ]
