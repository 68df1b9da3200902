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

Rules
-----
Every failure branch raises with its own rule id, a key of ``RULES`` (``_fail`` refuses any
other), so the suite's own tests can prove each branch with a broken renderer
(``harness.testing.broken``) and a new branch cannot go unproven unseen. The comparison with
the oracle is one function shared by the scene checks, so its rules (``agreement.*``) are shared.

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
import unittest
from pathlib import Path

import numpy as np

from harness import pipeline, registry
from harness.contract import Capabilities, Hits, RayBatch, Renderer
from harness.testing import scenes as S
from scenes.model import Scene

HIT_MISS_RATE = 1e-4
EDGE_TOL_REL = 1e-5
T_RTOL = 1e-5
TIE_RTOL = 1e-5
ABS_T_REL = 1e-6
BATCH_RAYS = 1500  # rays of the invariance checks: more than the largest batch (1000)
NEAR_FRACTIONS = (1e-4, 1e-3, 3e-3, 1e-2, 2e-2)  # near-origin offsets, fractions of the scene scale

# rule id -> what it means. Every failure branch of every check raises exactly one of these.
RULES: dict[str, str] = {
    "rays.mutated-by-intersect": "intersect() writes to the RayBatch",
    "rays.mutated-by-occluded": "occluded() writes to the RayBatch",
    "rays.mutated-by-counters": "intersect(counters=True) writes to the RayBatch",
    "build.hits-depend-on-history": "intersect() after a build depends on earlier builds",
    "build.occluded-depends-on-history": "occluded() after a build depends on earlier builds",
    "batch.hits": "intersect() depends on how the rays are split into batches",
    "batch.occluded": "occluded() depends on how the rays are split into batches",
    "order.hits": "intersect() depends on the order of the rays",
    "order.occluded": "occluded() depends on the order of the rays",
    "miss.count": "intersect() returns a different number of hits than rays",
    "miss.sentinel": "a miss is not t=inf, prim=-1, u=v=0",
    "miss.invalid-hit": "a hit has an invalid prim or t outside [tmin, tmax]",
    "miss.outward-hit": "a ray pointing away from the scene reports a hit",
    "miss.empty-batch": "an empty batch does not give empty results",
    "occluded.dtype": "occluded() does not return an (N,) bool array",
    "occluded.beyond-tmax": "intersect() reports hits beyond tmax",
    "occluded.blocks": "occluded() blocks rays that intersect() finds no hit for",
    "occluded.passes": "occluded() passes rays that intersect() finds a hit for",
    "occluded.lost-above": "raising tmax just above a hit loses the hit",
    "window.false-hit": "a [tmin, tmax] window with no surface inside reports a hit",
    "window.wrong-layer": "a [tmin, tmax] window does not find the surface inside it",
    "nan.values": "intersect() returns NaN or non-finite t/u/v for degenerate rays",
    "nan.occluded-dtype": "occluded() on degenerate rays is not bool",
    "nan.zero-direction": "a zero-length direction reports a hit or occlusion",
    "nan.counters": "intersect(counters=True) returns NaN for degenerate rays",
    "agreement.count": "intersect() returns a different number of hits than rays",
    "agreement.nan": "intersect() returns NaN or non-finite t/u/v",
    "agreement.false-miss": "misses what the oracle hits, away from any edge",
    "agreement.false-hit": "hits what the oracle misses, away from any edge",
    "agreement.t": "t differs from the oracle's on the same triangle",
    "agreement.uv": "(u, v) name a different point than the oracle's on the same triangle",
    "agreement.off-triangle": "the reported triangle does not contain the reported hit point",
    "agreement.wrong-triangle": "a different triangle than the oracle's at a different distance",
    "agreement.shadow-dtype": "occluded() on shadow rays is not an (N,) bool array",
    "agreement.shadow": "occluded() disagrees with the oracle on shadow or probe rays",
    "stairs.analytic": "vertical rays miss the analytic tread of the stairs",
    "watertight.miss": "rays at shared edges and vertices of a closed cube miss",
    "watertight.occluded": "occluded() passes rays at shared edges and vertices of a closed cube",
    "watertight.t": "rays at edges and vertices hit at the wrong distance",
    "counters.missing": "counters=True fills neither Hits.nodes nor Hits.tris",
    "counters.negative": "a counter is negative",
    "counters.zero": "a counter is 0 for a ray that hits",
    "counters.changes-hits": "counters=True changes the hits",
    "phases.hits": "fetch_hits(intersect_prepared(prepare(rays))) differs from intersect(rays)",
    "phases.occluded": "fetch_occluded(occluded_prepared(prepare(rays))) differs from occluded(rays)",
    "phases.slots": "preparing a batch in one slot changes a batch prepared in another",
    "phases.clock": "device_seconds is neither None nor a finite number of seconds >= 0",
}


class CheckFailure(AssertionError):
    """A conformance failure; ``rules`` are the ``RULES`` ids it broke, in order."""

    def __init__(self, message: str, rules: tuple[str, ...]):
        super().__init__(message)
        self.rules = rules


# --------------------------------------------------------------------------- helpers


def _name(renderer: Renderer) -> str:
    return renderer.name or type(renderer).__name__


def _raise(renderer: Renderer, problems: list[tuple[str, str]], suffix: str = ""):
    """Raise one CheckFailure for (rule, message) ``problems``; the message ends with the rules."""
    unknown = [r for r, _ in problems if r not in RULES]
    if unknown:
        raise KeyError(f"undeclared conformance rule {unknown[0]!r}: add it to RULES")
    rules = tuple(dict.fromkeys(r for r, _ in problems))
    text = "; ".join(m for _, m in problems).rstrip(".") + "." + suffix
    raise CheckFailure(f"{_name(renderer)}: {text} [{', '.join(rules)}]", rules)


def _fail(renderer: Renderer, rule: str, message: str):
    _raise(renderer, [(rule, message)])


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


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


def _scale(scene: Scene) -> float:
    lo, hi = scene.bounds()
    return float(np.max(np.abs(np.concatenate([lo, hi]))) + np.max(hi - lo))


def _oracle(**params) -> Renderer:
    # Through the registry: the harness never imports renderers.* (tests/test_layering.py).
    return registry.create("oracle", params)


def probe_rays(scene: Scene, rays: RayBatch, hits: Hits, seed: int = 17) -> RayBatch:
    """Segments from every hit of ``hits`` to a seeded point on a sphere around the scene.

    The origin is the hit point projected onto its triangle's plane and pushed off towards the
    side the ray came from by ``pipeline.offset_origins`` (as shadow-ray origins are); the
    target lies on a sphere of radius 1.5 × the bounds' diagonal around their centre, so about
    half the segments pass through the object. Direction = target - origin, t in [0, 1 - 1e-4].
    """
    idx = np.flatnonzero(hits.prim >= 0)
    o = rays.origins[idx].astype(np.float64)
    d = rays.directions[idx].astype(np.float64)
    p = o + np.asarray(hits.t, np.float64)[idx, None] * d
    n = pipeline.geometric_normals(scene, hits.prim[idx])
    tri = scene.vertices[scene.faces[hits.prim[idx]]].astype(np.float64)
    p -= np.einsum("ij,ij->i", p - tri[:, 0], n)[:, None] * n
    n = np.where((np.einsum("ij,ij->i", n, d) > 0)[:, None], -n, n)
    origin = pipeline.offset_origins(p, n, scale=np.abs(tri).max(axis=(1, 2)) if len(tri) else None)
    lo, hi = (np.asarray(b, np.float64) for b in scene.bounds())
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(len(idx), 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    target = (lo + hi) / 2 + 1.5 * np.linalg.norm(hi - lo) * u
    return RayBatch.make(origin, target - origin.astype(np.float64), 0.0, pipeline.SHADOW_TMAX_SCALE)


@functools.lru_cache(maxsize=None)
def _reference(scene_fn, width: int, height: int):
    """(scene, primary rays, oracle hits, [(label, shadow-like rays, oracle occluded, oracle
    hits)]) for a scene: the pipeline's shadow rays and the probe rays."""
    scene = scene_fn()
    rays = pipeline.primary_rays(scene.camera.with_resolution(width, height))
    oracle = _oracle()
    oracle.build(scene)
    ref = oracle.intersect(rays)
    shadows = []
    for what, batch in (("shadow", pipeline.shadow_rays(scene, rays, ref).batch),
                        ("probe", probe_rays(scene, rays, ref))):
        if len(batch):
            shadows.append((what, batch, np.asarray(oracle.occluded(batch)), oracle.intersect(batch)))
    oracle.close()
    return scene, rays, ref, shadows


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


def _edge_signed(scene: Scene, p: np.ndarray, prim: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For points ``p`` (K,3) and triangles ``prim``: (signed in-plane distance to the nearest
    edge line, positive inside; distance to the plane; area2 = 2 × area), float64 world units."""
    tri = scene.vertices[scene.faces[prim]].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        nh = n / area2[:, None]
        inside = np.full(len(prim), np.inf)
        for i in range(3):
            a, b = tri[:, i], tri[:, (i + 1) % 3]
            e = b - a
            di = np.einsum("ij,ij->i", np.cross(e, p - a), nh) / np.linalg.norm(e, axis=1)
            inside = np.minimum(inside, np.where(np.isfinite(di), di, 0.0))
        plane = np.abs(np.einsum("ij,ij->i", p - tri[:, 0], nh))
    return np.where(area2 > 0, inside, 0.0), np.where(area2 > 0, plane, 0.0), area2


def _points(rays: RayBatch, t: np.ndarray) -> np.ndarray:
    return rays.origins.astype(np.float64) + np.asarray(t, np.float64)[:, None] * rays.directions.astype(np.float64)


def edge_distance(scene: Scene, rays: RayBatch, t: np.ndarray, prim: np.ndarray) -> np.ndarray:
    """(K,) float64 distance along triangle ``prim`` from the point o + t·d to the nearest edge
    line, in world units; 0 for degenerate triangles (all edge)."""
    if len(prim) == 0:
        return np.zeros(0)
    return np.abs(_edge_signed(scene, _points(rays, t), prim)[0])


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


def on_triangle(scene: Scene, rays: RayBatch, idx: np.ndarray, t: np.ndarray, prim: np.ndarray,
                plane_tol: np.ndarray) -> np.ndarray:
    """(len(idx),) bool: the point o + t·d of rays[idx] lies on triangle prim[idx]: inside it or
    within edge_tol of it in its plane, and within ``plane_tol[idx]`` of its plane. A prim
    outside the scene is on nothing; a degenerate triangle is all edge (the point is on it)."""
    idx = np.asarray(idx, np.int64)
    out = np.zeros(len(idx), bool)
    p = np.asarray(prim)[idx]
    ok = (p >= 0) & (p < scene.n_triangles)
    if np.any(ok):
        sel = idx[ok]
        sub = rays.subset(sel)
        inside, plane, area2 = _edge_signed(scene, _points(sub, np.asarray(t)[sel]), p[ok])
        with np.errstate(invalid="ignore"):
            out[ok] = (area2 == 0) | ((inside >= -edge_tolerance(scene, sub, p[ok])) & (plane <= plane_tol[sel]))
    return out


def _evidence(renderer: Renderer, label: str, **arrays) -> str:
    folder = Path(os.environ.get("RAYBENCH_EVIDENCE_DIR", Path(tempfile.gettempdir()) / "raybench-conformance"))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{_name(renderer)}-{label}.npz".replace(" ", "_")
    np.savez(path, **arrays)
    return str(path)


def _nan_problems(hits: Hits) -> np.ndarray:
    t = np.asarray(hits.t, np.float64)
    bad = np.isnan(t) | (t == -np.inf) | ~np.isfinite(hits.u) | ~np.isfinite(hits.v)
    bad |= (hits.prim >= 0) & ~np.isfinite(t)
    return bad


def _assert_no_nan(renderer: Renderer, hits: Hits, what: str, rule: str):
    bad = _nan_problems(hits)
    if bad.any():
        i = _first(bad)
        _fail(renderer, rule, f"intersect() returns NaN or non-finite t/u/v for {int(bad.sum())} of {len(hits)} "
                              f"{what} (first: ray {i}: t={hits.t[i]}, u={hits.u[i]}, v={hits.v[i]}, "
                              f"prim={hits.prim[i]}).")


def _same_hits_diff(a: Hits, b: Hits) -> np.ndarray:
    diff = np.zeros(len(a), bool)
    for f in ("t", "prim", "u", "v"):
        x, y = getattr(a, f), getattr(b, f)
        diff |= ~((x == y) | (np.isnan(x) & np.isnan(y))) if x.dtype.kind == "f" else (x != y)
    return diff


def _assert_same_hits(renderer: Renderer, a: Hits, b: Hits, what: str, fix: str, rule: str):
    """Bitwise equality of t, prim, u, v (the contract's rules are exact, not approximate)."""
    if len(a) != len(b):
        _fail(renderer, rule, f"{what} returns {len(b)} hits instead of {len(a)}. {fix}")
    diff = _same_hits_diff(a, b)
    if diff.any():
        i = _first(diff)
        _fail(renderer, rule, f"{what} changes the hits of {int(diff.sum())} of {len(a)} rays (first: ray {i}: "
                              f"t={a.t[i]} prim={a.prim[i]} vs t={b.t[i]} prim={b.prim[i]}). {fix}")


def _assert_same_occ(renderer: Renderer, a: np.ndarray, b: np.ndarray, what: str, rule: str):
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or not np.array_equal(a, b):
        diff = (a != b) if a.shape == b.shape else np.ones(1, bool)
        _fail(renderer, rule, f"occluded() changes for {int(diff.sum())} of {len(a)} rays {what} "
                              f"(first: ray {_first(diff)}).")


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


# --------------------------------------------------------------------------- the oracle comparison


def _uv_point(scene: Scene, prim: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    tri = scene.vertices[scene.faces[prim]].astype(np.float64)
    u = np.asarray(u, np.float64)[:, None]
    v = np.asarray(v, np.float64)[:, None]
    return (1.0 - u - v) * tri[:, 0] + u * tri[:, 1] + v * tri[:, 2]


def compare_with_oracle(renderer: Renderer, scene: Scene, rays: RayBatch, ref: Hits, hits: Hits,
                        label: str) -> None:
    """Raise CheckFailure (``agreement.*`` rules) where ``hits`` disagree with the oracle's ``ref``
    beyond the tolerances of the module docstring."""
    n = len(rays)
    if len(hits) != n:
        _fail(renderer, "agreement.count", f"intersect() returned {len(hits)} hits for {n} {label} rays.")
    _assert_no_nan(renderer, hits, f"{label} rays", "agreement.nan")
    allowed = int(np.floor(HIT_MISS_RATE * n))
    t_ref = np.asarray(ref.t, np.float64)
    t = np.asarray(hits.t, np.float64)
    dlen = np.linalg.norm(rays.directions.astype(np.float64), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        abs_t = ABS_T_REL * _scale(scene) / dlen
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
        i = _first(t_bad)
        problems.append(("agreement.t",
                         f"t differs from the oracle's by more than {T_RTOL:g} relative on {int(t_bad.sum())} "
                         f"of {n} {label} rays (first: ray {i}, t={t[i]:.9g} vs oracle {t_ref[i]:.9g})"))
    # Barycentrics: the points they name, compared within edge_tol (module docstring).
    cand = np.flatnonzero(same & ~t_bad)
    uv_bad = np.zeros(0, np.int64)
    if len(cand):
        pr = ref.prim[cand]
        d_uv = np.linalg.norm(_uv_point(scene, pr, hits.u[cand], hits.v[cand])
                              - _uv_point(scene, pr, ref.u[cand], ref.v[cand]), axis=1)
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
        path = _evidence(renderer, label, ray=bad, origins=rays.origins[bad], directions=rays.directions[bad],
                         tmin=rays.tmin[bad], tmax=rays.tmax[bad], t=hits.t[bad], prim=hits.prim[bad],
                         u=hits.u[bad], v=hits.v[bad], oracle_t=ref.t[bad], oracle_prim=ref.prim[bad],
                         oracle_u=ref.u[bad], oracle_v=ref.v[bad])
        _raise(renderer, problems, f" Evidence: {path}")


def compare_occlusion(renderer: Renderer, scene: Scene, rays: RayBatch, ref_occ, ref_hits: Hits, occ,
                      label: str) -> None:
    """Raise CheckFailure (``agreement.shadow*``) where ``occ`` disagrees with the oracle's
    ``ref_occ`` on ``rays`` away from any edge (module docstring)."""
    k = len(rays)
    occ = np.asarray(occ)
    if occ.shape != (k,) or occ.dtype != np.bool_:
        _fail(renderer, "agreement.shadow-dtype", f"occluded() returned {occ.dtype} {occ.shape} for {k} {label} "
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
        path = _evidence(renderer, f"{label}-occlusion", ray=bad, origins=rays.origins[bad],
                         directions=rays.directions[bad], tmin=rays.tmin[bad], tmax=rays.tmax[bad],
                         occluded=occ[bad], oracle_occluded=ref_occ[bad])
        n_block = int(occ[bad].sum())
        _fail(renderer, "agreement.shadow",
              f"occluded() disagrees with the oracle on {len(bad)} of {k} {label} rays away from any edge "
              f"({n_block} blocked that the oracle passes, {len(bad) - n_block} passed that it blocks; first: "
              f"ray {i}: {bool(occ[i])} vs oracle {bool(ref_occ[i])}). Evidence: {path}")


def _check_against_oracle(renderer: Renderer, scene_fn, width: int, height: int, label: str):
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
        rays = _soup_rays()  # fresh for each call, so each call's own writes are seen
        before = rays.copy()
        call(rays)
        for field in ("origins", "directions", "tmin", "tmax"):
            a, b = getattr(before, field), getattr(rays, field)
            changed = ~((a == b) | (np.isnan(a) & np.isnan(b)))
            if changed.ndim == 2:
                changed = changed.any(axis=1)
            if changed.any():
                _fail(renderer, rule, f"{what} modifies rays.{field} ({int(changed.sum())} of {len(rays)} rays "
                                      f"changed, first: ray {_first(changed)}). Copy the arrays before writing.")


def check_build_is_idempotent(renderer: Renderer):
    """build() twice, or after building another scene, gives the hits and occlusion of a fresh build.

    The sequence soup, soup, stairs, soup is compared step by step with a fresh instance built
    with that step's scene only."""
    soup_rays = _soup_rays()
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
        occ.append(np.asarray(renderer.occluded(sub)))
    _assert_same_hits(renderer, whole, Hits.concat(parts), f"splitting {len(rays)} rays into batches of {batch}",
                      "Rays must be independent of their batch.", "batch.hits")
    _assert_same_occ(renderer, whole_occ, np.concatenate(occ), f"when split into batches of {batch}", "batch.occluded")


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
    rays = _soup_rays()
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
        _fail(renderer, "phases.slots", "rays prepared in slot 'primary' give other hits after a batch was "
                                        "prepared in slot 'shadow'. Keep each slot's memory apart.")


def _check_device_clock(renderer: Renderer, result, call: str):
    """``device_seconds`` of a ``*_prepared`` result: None (no device clock) or seconds >= 0."""
    sec = renderer.device_seconds(result)
    if sec is not None and not (isinstance(sec, (int, float, np.floating)) and np.isfinite(sec) and sec >= 0):
        _fail(renderer, "phases.clock", f"device_seconds of {call}'s result is {sec!r}: return the device's "
                                        "seconds for that call (>= 0), or None when there is no device clock.")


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
            _fail(renderer, "miss.count", f"intersect() returned {len(h)} hits for {len(rb)} {what} rays.")
        miss = h.prim < 0
        bad = miss & ~((h.t == np.inf) & (h.prim == -1) & (h.u == 0) & (h.v == 0))
        if bad.any():
            i = _first(bad)
            _fail(renderer, "miss.sentinel",
                  f"{int(bad.sum())} of {len(rb)} {what} rays miss without the miss convention "
                  f"t=inf, prim=-1, u=v=0 (first: ray {i}: t={h.t[i]}, prim={h.prim[i]}, u={h.u[i]}, v={h.v[i]}).")
        hit = ~miss
        with np.errstate(invalid="ignore"):
            bad = hit & ~((h.prim < scene.n_triangles) & np.isfinite(h.t) & (h.t >= rb.tmin) & (h.t <= rb.tmax))
        if bad.any():
            i = _first(bad)
            _fail(renderer, "miss.invalid-hit",
                  f"{int(bad.sum())} of {len(rb)} {what} rays report a hit with an invalid prim or t outside "
                  f"[tmin, tmax] (first: ray {i}: t={h.t[i]}, prim={h.prim[i]}, tmax={rb.tmax[i]}).")
        if what == "outward" and hit.any():
            i = _first(hit)
            _fail(renderer, "miss.outward-hit", f"{int(hit.sum())} of {len(rb)} rays pointing away from the scene "
                                                f"report a hit (first: ray {i}, prim {h.prim[i]}).")
    empty = rays.subset(slice(0, 0))
    h = renderer.intersect(empty)
    occ = np.asarray(renderer.occluded(empty))
    if len(h) != 0 or occ.shape != (0,):
        _fail(renderer, "miss.empty-batch", f"an empty batch returns {len(h)} hits and occluded of shape "
                                            f"{occ.shape}; expected 0 and (0,).")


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
        _fail(renderer, "occluded.dtype", f"occluded() returned {occ.dtype} {occ.shape}; expected ({n},) bool.")
    with np.errstate(invalid="ignore"):
        beyond = hits.hit & ~(hits.t <= rays.tmax)
    if beyond.any():
        i = _first(beyond)
        _fail(renderer, "occluded.beyond-tmax", f"intersect() returns {int(beyond.sum())} of {n} hits beyond tmax "
                                                f"(first: ray {i}: t={hits.t[i]} > tmax={rays.tmax[i]}).")
    blocks = occ & ~hits.hit
    if blocks.any():
        _fail(renderer, "occluded.blocks", f"occluded() blocks {int(blocks.sum())} of {n} rays where intersect() "
                                           f"finds no hit within tmax (first: ray {_first(blocks)}).")
    passes = ~occ & hits.hit
    if passes.any():
        _fail(renderer, "occluded.passes", f"occluded() passes {int(passes.sum())} of {n} rays where intersect() "
                                           f"finds a hit within tmax (first: ray {_first(passes)}).")
    if tmax == "above":
        lost = base.hit & ~hits.hit
        if lost.any():
            i = _first(lost)
            _fail(renderer, "occluded.lost-above", f"intersect() loses {int(lost.sum())} of {n} hits when tmax is "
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
                i = _first(wrong)
                _fail(renderer, "window.false-hit",
                      f"with t in [{lo}, {hi}] (no layer inside) {int(wrong.sum())} of {n} rays report a "
                      f"hit or occlusion (first: ray {i}: t={h.t[i]}, occluded={bool(occ[i])}).")
            continue
        with np.errstate(invalid="ignore"):
            wrong = ~(np.abs(np.asarray(h.t, np.float64) - layer) <= 1e-5 * layer) | ~occ
        if wrong.any():
            i = _first(wrong)
            _fail(renderer, "window.wrong-layer",
                  f"with t in [{lo}, {hi}] {int(wrong.sum())} of {n} rays do not hit layer z={layer} at "
                  f"t={layer} (first: ray {i}: t={h.t[i]}, occluded={bool(occ[i])}).")


def hard_rays() -> RayBatch:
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


_hard_rays = hard_rays  # the name tests/renderers used before the kit moved into the package


def check_no_nan_outputs(renderer: Renderer):
    """No NaN anywhere for degenerate rays; zero-length directions miss and are not occluded."""
    rays = hard_rays()
    zero = ~np.any(rays.directions != 0, axis=1)
    for scene in (S.grid_cube(4), S.stairs()):
        renderer.build(scene)
        h = renderer.intersect(rays)
        _assert_no_nan(renderer, h, f"degenerate rays on {scene.name}", "nan.values")
        occ = np.asarray(renderer.occluded(rays))
        if occ.dtype != np.bool_:
            _fail(renderer, "nan.occluded-dtype", f"occluded() returned dtype {occ.dtype}; expected bool.")
        wrong = zero & (h.hit | occ)
        if wrong.any():
            i = _first(wrong)
            _fail(renderer, "nan.zero-direction",
                  f"{int(wrong.sum())} of {int(zero.sum())} zero-length directions report a hit or "
                  f"occlusion on {scene.name} (first: ray {i}, direction {rays.directions[i]}); a ray "
                  f"without direction must miss.")
        if capabilities_of(renderer).counters:
            hc = renderer.intersect(rays, counters=True)
            _assert_no_nan(renderer, hc, f"degenerate rays with counters on {scene.name}", "nan.counters")


def _surface_samples(scene_kind: str) -> tuple[Scene, np.ndarray, np.ndarray, np.ndarray]:
    """(scene, points (K,3), unit normals (K,3), tangents (K,3)) on faces of the closed cube or
    the open stairs, each at least 0.07 from any edge or diagonal of its triangle."""
    pts, nrm, tan = [], [], []
    if scene_kind == "closed":
        half = 4
        scene = S.grid_cube(half)
        for axis in range(3):
            for side in (-1, 1):
                for i, j in ((-3, 1), (0, -2), (2, 2), (-1, -4)):
                    p = np.zeros(3)
                    p[axis] = side * half
                    p[(axis + 1) % 3] = i + 0.3
                    p[(axis + 2) % 3] = j + 0.6
                    n = np.zeros(3)
                    n[axis] = side
                    t = np.zeros(3)
                    t[(axis + 1) % 3] = 1.0
                    pts.append(p), nrm.append(n), tan.append(t)
    elif scene_kind == "open":
        scene = S.stairs()
        for k in range(6):
            for a, z in ((0.3, 2.8), (0.7, 1.0)):
                pts.append((k + a, k + 1.0, z)), nrm.append((0, 1, 0)), tan.append((1, 0, 0))   # tread
                pts.append((k, k + a, z + 0.1)), nrm.append((-1, 0, 0)), tan.append((0, 0, 1))  # riser
    else:
        raise ValueError(f"scene: expected 'closed' or 'open', got {scene_kind!r}")
    return scene, np.asarray(pts, np.float64), np.asarray(nrm, np.float64), np.asarray(tan, np.float64)


def near_origin_rays(scene_kind: str) -> tuple[Scene, RayBatch]:
    """Rays whose closest hit is near their origin, on the closed cube or the open stairs.

    For every surface sample p with normal n: rays from p ± δ·n (δ = NEAR_FRACTIONS × scene
    scale, all under 3 %) aimed obliquely back at the surface, with tmin 0 and with a small
    positive tmin (1e-6 × scale) below the hit; and rays starting exactly on the surface, towards
    either side, with tmin = 1e-3 × scale, which must skip their own surface and report what
    lies beyond (the far wall, another step, or nothing). A ray starting exactly on a surface with
    tmin = 0 is not among them: whether float32 rounding puts that origin in front of or behind
    the plane decides its answer, so no rule does.
    """
    scene, p, n, tg = _surface_samples(scene_kind)
    scale = _scale(scene)
    o, d, lo = [], [], []
    for k, frac in enumerate(NEAR_FRACTIONS):
        slant = 0.5 * (-1) ** k
        for side in (1, -1):
            o.append(p + side * frac * scale * n)
            d.append(-side * n + slant * tg)
            lo.append(np.zeros(len(p)))
            o.append(p + side * frac * scale * n)
            d.append(-side * n - slant * tg)
            lo.append(np.full(len(p), 1e-6 * scale))
    for side in (1, -1):
        o.append(p)
        d.append(side * n + 0.4 * tg)
        lo.append(np.full(len(p), 1e-3 * scale / np.linalg.norm(side * n + 0.4 * tg, axis=1)))
    return scene, RayBatch.make(np.vstack(o), np.vstack(d), np.concatenate(lo).astype(np.float32), np.inf)


def check_near_origin_hits(renderer: Renderer, scene: str = "closed"):
    """Hits a fraction of the scene's size from the ray origin (``near_origin_rays``): closest
    hits and occlusion agree with the oracle (a renderer must not drop hits near the origin)."""
    sc, rays = near_origin_rays(scene)
    oracle = _oracle()
    oracle.build(sc)
    ref, ref_occ = oracle.intersect(rays), np.asarray(oracle.occluded(rays))
    oracle.close()
    renderer.build(sc)
    label = f"near-origin {sc.name}"
    compare_with_oracle(renderer, sc, rays, ref, renderer.intersect(rays), label)
    compare_occlusion(renderer, sc, rays, ref_occ, ref, renderer.occluded(rays), label)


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
        _fail(renderer, "stairs.analytic",
              f"{int(wrong.sum())} of {len(k)} vertical rays miss the analytic tread (first: ray {i} over "
              f"step {k[i]}: t={h.t[i]} prim {h.prim[i]}, expected t={expect_t[i]} prim {4 * k[i]} or "
              f"{4 * k[i] + 1}).")


def check_matches_oracle_on_cornell(renderer: Renderer):
    """The Cornell box at 64x64: primary, shadow and probe rays agree with the oracle."""
    _check_against_oracle(renderer, S.cornell, 64, 64, "cornell")


def check_matches_oracle_on_procedural(renderer: Renderer):
    """A ~5k-triangle blob at 64x64: primary, shadow and probe rays agree with the oracle."""
    _check_against_oracle(renderer, S.blob, 64, 64, "blob")


def check_matches_oracle_on_real_mesh(renderer: Renderer):
    """The Stanford bunny (69k triangles) at 40x40, when the meshes folder has it.

    40x40 keeps brute-force renderers (naive: 69k triangles per ray) to seconds; the runner's
    suites compare full-resolution images."""
    if S.real_mesh_path() is None:
        raise unittest.SkipTest(f"no real mesh: {S.MESHES / 'bunny.ply'} is absent (set RAYBENCH_MESHES)")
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
        _fail(renderer, "watertight.miss",
              f"{int(miss.sum())} of {n} rays aimed at shared edges and vertices of a closed cube (exactly, "
              f"or within an ULP from inside) miss (first: ray {i}, origin {rays.origins[i]}, direction "
              f"{rays.directions[i]}); the renderer declares robust_watertight=True.")
    if (~occ).any():
        i = _first(~occ)
        _fail(renderer, "watertight.occluded",
              f"occluded() passes {int((~occ).sum())} of {n} rays aimed at shared edges and vertices "
              f"of a closed cube (first: ray {i}); the renderer declares robust_watertight=True.")
    with np.errstate(invalid="ignore"):
        off = ~(np.abs(np.asarray(h.t, np.float64) - 1.0) <= 1e-5)
    if off.any():
        i = _first(off)
        _fail(renderer, "watertight.t", f"{int(off.sum())} of {n} rays aimed at edges and vertices hit at "
                                        f"t != 1 ± 1e-5 (first: ray {i}: t={h.t[i]}).")


# Hits' counter fields and what one count of each is
_COUNTED = {"nodes": "node visited", "tris": "triangle tested", "boxes": "box tested"}


@_requires("counters")
def check_counters_shape(renderer: Renderer):
    """counters=True fills Hits.nodes and/or Hits.tris with (N,) int32 >= 0 (Hits.boxes too, where
    the renderer counts box tests) and changes no hit."""
    renderer.build(S.soup())
    rays = _soup_rays()
    plain = renderer.intersect(rays)
    counted = renderer.intersect(rays, counters=True)
    if counted.nodes is None and counted.tris is None:
        _fail(renderer, "counters.missing", "intersect(counters=True) returns neither Hits.nodes nor Hits.tris, "
                                            "but the renderer declares counters=True.")
    for field, unit in _COUNTED.items():
        c = getattr(counted, field)
        if c is None:
            continue
        if (c < 0).any():
            _fail(renderer, "counters.negative", f"Hits.{field} is negative for {int((c < 0).sum())} of {len(rays)} "
                                                 f"rays (first: ray {_first(c < 0)}).")
        zero = plain.hit & (c == 0)
        if zero.any():
            _fail(renderer, "counters.zero", f"Hits.{field} is 0 for {int(zero.sum())} rays that hit something "
                                             f"(first: ray {_first(zero)}); a hit needs at least one "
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
