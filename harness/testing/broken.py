"""Tiny renderers that each break one contract rule, to prove the checks can fail.

Each wraps a correct renderer from the registry (the oracle, or naive where counters are
needed) and bends one thing, the way a real renderer plausibly would (scikit-learn's
``NotInvariantPredict`` & co. in ``sklearn/utils/tests/test_estimator_checks.py``). Wrapping
through the registry, rather than subclassing ``renderers.oracle.Oracle``, keeps the harness
free of imports of ``renderers.*`` (tests/test_layering.py). ``PROOFS`` lists, for every
check variant, which broken renderer must fail it and with which rule (``checks.RULES``); the
kit's own tests run them all and assert that every rule is proven.
"""
from __future__ import annotations

import dataclasses
import functools

import numpy as np

from harness import registry
from harness.contract import BuildInfo, Capabilities, Hits, RayBatch, Renderer
from harness.testing import checks as C

_ORACLE_CAPS = Capabilities(robust_watertight=True, counters=False, device="cpu", float64=True, exact_tmin=True)
_NAIVE_CAPS = Capabilities(robust_watertight=False, counters=True, device="cpu", float64=False, exact_tmin=True)


def _replace(h: Hits, **fields) -> Hits:
    return dataclasses.replace(h, **{k: np.ascontiguousarray(v) for k, v in fields.items()})


def _where(mask: np.ndarray, a: Hits, b: Hits) -> Hits:
    """Hits of ``a`` where ``mask``, of ``b`` elsewhere (counters dropped)."""
    pick = lambda f: np.ascontiguousarray(np.where(mask, getattr(a, f), getattr(b, f)))  # noqa: E731
    return Hits(pick("t"), pick("prim"), pick("u"), pick("v"))


def _with(rays: RayBatch, tmin=None, tmax=None) -> RayBatch:
    n = len(rays)
    lo = rays.tmin if tmin is None else np.ascontiguousarray(np.broadcast_to(tmin, (n,)), np.float32)
    hi = rays.tmax if tmax is None else np.ascontiguousarray(np.broadcast_to(tmax, (n,)), np.float32)
    return RayBatch(rays.origins, rays.directions, lo, hi)


class Wrapped(Renderer):
    """Delegates build/intersect/occluded to the registered renderer ``inner`` (no parameters)."""

    inner = "oracle"
    capabilities = _ORACLE_CAPS

    def __init__(self, **params):
        super().__init__(**params)
        self._inner = registry.create(self.inner)
        self.scene = None

    def build(self, scene) -> BuildInfo:
        self.scene = scene
        return self._inner.build(scene)

    def intersect(self, rays, counters=False):
        return self._inner.intersect(rays, counters)

    def occluded(self, rays):
        return self._inner.occluded(rays)

    def close(self):
        self._inner.close()


class WrappedNaive(Wrapped):
    inner = "naive"
    capabilities = _NAIVE_CAPS


# --------------------------------------------------------------------------- rays not mutated


class MutatesRays(Wrapped):
    """Clamps infinite tmax in place (a common 'optimisation' before uploading to a device)."""

    name = "mutates-rays"

    def intersect(self, rays, counters=False):
        np.minimum(rays.tmax, np.float32(1e30), out=rays.tmax)
        return super().intersect(rays, counters)


class OccludedMutatesRays(Wrapped):
    """Normalises the directions in place before the any-hit query."""

    name = "occluded-mutates-rays"

    def occluded(self, rays):
        occ = super().occluded(rays)
        np.divide(rays.directions, np.linalg.norm(rays.directions, axis=1, keepdims=True), out=rays.directions)
        return occ


class CountersMutateRays(WrappedNaive):
    """Writes its per-ray counter scratch into tmin (only on the counting path)."""

    name = "counters-mutate-rays"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        if counters:
            rays.tmin[:] = 0.0
            rays.tmin[h.prim >= 0] = np.float32(1e-30)
        return h


# --------------------------------------------------------------------------- build


class StaleBuild(Wrapped):
    """Keeps the first scene it was built with (a cache keyed on nothing)."""

    name = "stale-build"

    def build(self, scene):
        if getattr(self, "_first_scene", None) is None:
            self._first_scene = scene
        return super().build(self._first_scene)


class OccludedStaleBuild(Wrapped):
    """Builds its any-hit structure once, on the first build, and never again."""

    name = "occluded-stale-build"

    def build(self, scene):
        if getattr(self, "_shadow", None) is None:
            self._shadow = registry.create(self.inner)
            self._shadow.build(scene)
        return super().build(scene)

    def occluded(self, rays):
        return self._shadow.occluded(rays)


# --------------------------------------------------------------------------- batch and order


class DependsOnBatchSize(Wrapped):
    """Rounds t differently when the batch is not a multiple of its 'SIMD width' of 3."""

    name = "depends-on-batch-size"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        return _replace(h, t=h.t * (1.0 + 1e-9 * (len(rays) % 3)))


class OccludedDependsOnBatchSize(Wrapped):
    """Inverts the any-hit answer of the last ray of a batch that is not a multiple of its
    packet width of 3 (a tail mask computed the wrong way round)."""

    name = "occluded-depends-on-batch-size"

    def occluded(self, rays):
        occ = np.asarray(super().occluded(rays)).copy()
        if len(rays) % 3:
            occ[-1] = ~occ[-1]
        return occ


class PhasesSkipLastRay(Wrapped):
    """A resident path whose kernel launch is one ray short (a rounding of the global size)."""

    name = "phases-skip-last-ray"

    def prepare(self, rays, slot="rays"):
        return rays

    def intersect_prepared(self, prepared, counters=False):
        h = self._inner.intersect(prepared, counters)
        if len(h):
            h.t[-1], h.prim[-1], h.u[-1], h.v[-1] = np.inf, -1, 0.0, 0.0
        return h


class OccludedPhasesInvert(Wrapped):
    """A resident any-hit path that returns the device's 'lit' flags instead of 'blocked'."""

    name = "occluded-phases-invert"

    def prepare(self, rays, slot="rays"):
        return rays

    def occluded_prepared(self, prepared):
        return ~np.asarray(self._inner.occluded(prepared), bool)


class SlotsShareMemory(Wrapped):
    """Prepares every batch into the same device buffer, whatever its slot."""

    name = "slots-share-memory"

    def prepare(self, rays, slot="rays"):
        self._buffer = rays.copy()
        return "buffer"

    def intersect_prepared(self, prepared, counters=False):
        return self._inner.intersect(self._buffer, counters)

    def occluded_prepared(self, prepared):
        return self._inner.occluded(self._buffer)


class DeviceClockNegative(Wrapped):
    """A device clock read as end minus start of the wrong events: negative seconds."""

    name = "device-clock-negative"

    def prepare(self, rays, slot="rays"):
        return rays

    def device_seconds(self, result):
        return -1e-3


class DependsOnRayOrder(Wrapped):
    """Sorts rays by direction for coherence and forgets to scatter the hits back."""

    name = "depends-on-ray-order"

    def intersect(self, rays, counters=False):
        order = np.argsort(rays.directions[:, 0], kind="stable")
        return super().intersect(rays.subset(order), counters)


class OccludedDependsOnRayOrder(Wrapped):
    """Sorts shadow rays by direction and forgets to scatter the answers back."""

    name = "occluded-depends-on-ray-order"

    def occluded(self, rays):
        order = np.argsort(rays.directions[:, 0], kind="stable")
        return super().occluded(rays.subset(order))


# --------------------------------------------------------------------------- miss convention, tmin/tmax


class WrongMissConvention(Wrapped):
    """Reports a miss as t = FLT_MAX instead of inf."""

    name = "wrong-miss-convention"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        return _replace(h, t=np.where(h.prim < 0, np.finfo(np.float32).max, h.t))


class DropsLastRay(Wrapped):
    """Returns one hit fewer than rays (an off-by-one in the output loop)."""

    name = "drops-last-ray"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        n = max(len(h) - 1, 0)
        return Hits(*(np.ascontiguousarray(getattr(h, f)[:n]) for f in ("t", "prim", "u", "v")))


class IntersectIgnoresTmax(Wrapped):
    """Closest hit that forgets tmax (occluded() is right)."""

    name = "intersect-ignores-tmax"

    def intersect(self, rays, counters=False):
        return super().intersect(_with(rays, tmax=np.inf), counters)


class HitsBehindOrigin(Wrapped):
    """Treats a ray as a line: a ray that misses forwards reports what lies behind its origin."""

    name = "hits-behind-origin"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        back = super().intersect(RayBatch(rays.origins, np.ascontiguousarray(-rays.directions), rays.tmin, rays.tmax))
        return _where(h.hit, h, back)


class EmptyBatchFails(Wrapped):
    """occluded() allocates max(N, 1) answers (a guard against zero-size buffers)."""

    name = "empty-batch-fails"

    def occluded(self, rays):
        return np.zeros(1, bool) if len(rays) == 0 else super().occluded(rays)


class OccludedIgnoresTmax(Wrapped):
    """Any-hit query that forgets the shadow ray's tmax (blocks by things behind the light)."""

    name = "occluded-ignores-tmax"

    def occluded(self, rays):
        return super().occluded(_with(rays, tmax=np.inf))


class OccludedReturnsInts(Wrapped):
    """occluded() returns the kernel's uint8 flags instead of bool."""

    name = "occluded-returns-ints"

    def occluded(self, rays):
        return np.asarray(super().occluded(rays)).astype(np.uint8)


class NeverOccludes(Wrapped):
    """An any-hit query that never blocks (shadows vanish)."""

    name = "never-occludes"

    def occluded(self, rays):
        return np.zeros(len(rays), bool)


class ShrinksTmax(Wrapped):
    """Shortens every ray's tmax by 2e-5 relative (an 'epsilon' against self-hits at the far end)."""

    name = "shrinks-tmax"

    def intersect(self, rays, counters=False):
        return super().intersect(_with(rays, tmax=rays.tmax * np.float32(1 - 2e-5)), counters)

    def occluded(self, rays):
        return super().occluded(_with(rays, tmax=rays.tmax * np.float32(1 - 2e-5)))


class IgnoresTmin(Wrapped):
    """Treats tmin as 0 (closest hit from the origin, whatever the window)."""

    name = "ignores-tmin"

    def intersect(self, rays, counters=False):
        return super().intersect(_with(rays, tmin=0.0), counters)

    def occluded(self, rays):
        return super().occluded(_with(rays, tmin=0.0))


class IgnoresNearHits(Wrapped):
    """Ignores every hit nearer than 3 % of the scene's size (a large fixed self-hit epsilon),
    in intersect() and occluded()."""

    name = "ignores-near-hits"

    def _far(self, rays):
        lo, hi = self.scene.bounds()
        size = float(np.linalg.norm(np.asarray(hi, np.float64) - np.asarray(lo, np.float64)))
        with np.errstate(divide="ignore"):
            near = 0.03 * size / np.linalg.norm(rays.directions.astype(np.float64), axis=1)
        return _with(rays, tmin=np.maximum(rays.tmin, np.where(np.isfinite(near), near, 0.0)).astype(np.float32))

    def intersect(self, rays, counters=False):
        return super().intersect(self._far(rays), counters)

    def occluded(self, rays):
        return super().occluded(self._far(rays))


class OccludedIgnoresNearHits(IgnoresNearHits):
    """intersect() is right; only the any-hit query ignores hits nearer than 3 % of the scene."""

    name = "occluded-ignores-near-hits"

    def intersect(self, rays, counters=False):
        return Wrapped.intersect(self, rays, counters)


# --------------------------------------------------------------------------- NaN and degenerate rays


class ReturnsNaN(Wrapped):
    """Computes u, v as 0 * inf for rays with a zero direction component (no guard)."""

    name = "returns-nan"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        return _replace(h, u=np.where(np.any(rays.directions == 0, axis=1), np.nan, h.u))


class ZeroDirectionHits(Wrapped):
    """A zero-length direction 'hits' triangle 0 at t = 0 (the slab test's 0/0 taken as inside)."""

    name = "zero-direction-hits"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        zero = ~np.any(rays.directions != 0, axis=1)
        fake = Hits(np.zeros(len(rays), h.t.dtype), np.zeros(len(rays), np.int32),
                    np.zeros(len(rays), h.u.dtype), np.zeros(len(rays), h.v.dtype))
        return _where(zero, fake, h)


class NaNWithCounters(WrappedNaive):
    """Its counting kernel divides by a zero direction component without a guard."""

    name = "nan-with-counters"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        if counters:
            h = _replace(h, v=np.where(np.any(rays.directions == 0, axis=1), np.nan, h.v))
        return h


class NaNOnGrazing(Wrapped):
    """u = 0/0 for rays that graze their triangle (|cos θ| < 0.3), as a naive normalisation does."""

    name = "nan-on-grazing"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        hit = np.flatnonzero(h.prim >= 0)
        tri = self.scene.vertices[self.scene.faces[h.prim[hit]]].astype(np.float64)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        d = rays.directions[hit].astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            cos = np.abs(np.einsum("ij,ij->i", n, d)) / (np.linalg.norm(n, axis=1) * np.linalg.norm(d, axis=1))
        u = h.u.copy()
        u[hit[cos < 0.3]] = np.nan
        return _replace(h, u=u)


class ZeroComponentMisses(Wrapped):
    """Rays with an exactly zero direction component miss (an unguarded 1/0 slab test)."""

    name = "zero-component-misses"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        return _where(np.any(rays.directions == 0, axis=1), Hits.misses(len(rays), h.t.dtype), h)


# --------------------------------------------------------------------------- agreement with the oracle


class DropsTriangles(Wrapped):
    """Loses every 5th triangle while building (an off-by-one in a partition)."""

    name = "drops-triangles"

    def build(self, scene):
        keep = np.arange(scene.n_triangles) % 5 != 4
        faces = scene.faces.copy()
        faces[~keep] = faces[~keep][:, [0, 0, 0]]  # zero-area: never hit, ids stay aligned
        info = super().build(scene.replace(faces=faces))
        self.scene = scene
        return info


class GrowsTriangles(Wrapped):
    """Tests every triangle enlarged by 20 % about its centroid (a padded inside test)."""

    name = "grows-triangles"

    def build(self, scene):
        tri = scene.vertices[scene.faces].astype(np.float64)
        c = tri.mean(axis=1, keepdims=True)
        big = (c + 1.2 * (tri - c)).reshape(-1, 3).astype(np.float32)
        faces = np.arange(len(big), dtype=np.int32).reshape(-1, 3)
        info = super().build(scene.replace(vertices=big, faces=faces))
        self.scene = scene
        return info


class ScalesT(Wrapped):
    """Reports t 1e-4 too far (t measured along a direction normalised in float16)."""

    name = "scales-t"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        return _replace(h, t=h.t * (1.0 + 1e-4))


class SwappedUV(Wrapped):
    """Returns (v, u) for (u, v): the barycentric weights of p2 and p1 swapped."""

    name = "swapped-uv"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        return _replace(h, u=h.v, v=h.u)


class NeighbourTriangle(Wrapped):
    """Reports the triangle after the one hit (prim + 1), at the right distance with the right
    (u, v): an off-by-one in the leaf's index list."""

    name = "neighbour-triangle"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        n = self.scene.n_triangles
        return _replace(h, prim=np.where(h.prim >= 0, (h.prim + 1) % n, h.prim).astype(np.int32))


class SkipsFirstHit(Wrapped):
    """Reports the second surface along the ray where there is one (a traversal that pops the
    wrong child first and stops at the first leaf with a hit)."""

    name = "skips-first-hit"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        t = np.where(h.hit, np.asarray(h.t, np.float64) * (1 + 1e-4) + 1e-6, 0.0)
        nxt = super().intersect(_with(rays, tmin=np.maximum(rays.tmin, t).astype(np.float32)))
        return _where(nxt.hit, nxt, h)


# --------------------------------------------------------------------------- watertightness


class LeaksEdges(Wrapped):
    """Claims robust_watertight but rejects hits exactly on an edge (strict inside test)."""

    name = "leaks-edges"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        edge = (h.prim >= 0) & (np.minimum(np.minimum(h.u, h.v), 1.0 - h.u - h.v) <= 1e-12)
        return _where(edge, Hits.misses(len(rays), np.float64), h)

    def occluded(self, rays):
        return self.intersect(rays).hit


class OccludedLeaksEdges(Wrapped):
    """intersect() is watertight, its any-hit kernel uses a strict inside test on edges."""

    name = "occluded-leaks-edges"

    def occluded(self, rays):
        h = super().intersect(rays)
        edge = (h.prim >= 0) & (np.minimum(np.minimum(h.u, h.v), 1.0 - h.u - h.v) <= 1e-12)
        return np.asarray(super().occluded(rays)) & ~edge


class NaiveClaimsWatertight(WrappedNaive):
    """The paper's float32 Möller–Trumbore claiming robust_watertight: it is not, and the
    watertight check must see its cracks (rays from inside a closed cube slip through edges)."""

    name = "naive-claims-watertight"
    capabilities = dataclasses.replace(_NAIVE_CAPS, robust_watertight=True)


# --------------------------------------------------------------------------- counters


class CountersMissing(Wrapped):
    """Declares counters=True but never fills them."""

    name = "counters-missing"
    capabilities = dataclasses.replace(_ORACLE_CAPS, counters=True)


class NegativeCounters(WrappedNaive):
    """Its counters wrap around for rays that miss (a signed 8-bit accumulator)."""

    name = "negative-counters"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        if counters:
            h = _replace(h, **{f: np.where(h.prim < 0, -1, getattr(h, f)).astype(np.int32)
                               for f in ("nodes", "tris") if getattr(h, f) is not None})
        return h


class ZeroCounters(WrappedNaive):
    """Allocates the counters and never increments them."""

    name = "zero-counters"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        if counters:
            h = _replace(h, **{f: np.zeros(len(rays), np.int32) for f in ("nodes", "tris") if getattr(h, f) is not None})
        return h


class CountingChangesHits(WrappedNaive):
    """Its counting kernel is a separate copy that rounds t differently."""

    name = "counting-changes-hits"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        if counters:
            h = _replace(h, t=np.where(h.prim >= 0, np.nextafter(h.t, np.float32(np.inf)), h.t).astype(h.t.dtype))
        return h


class DeclaresNothing(Wrapped):
    """The oracle declaring no capabilities: capability-gated checks must not run on it."""

    name = "declares-nothing"
    capabilities = Capabilities()


# --------------------------------------------------------------------------- the proofs


def _p(check, **kw):
    return functools.partial(check, **kw) if kw else check


# (broken renderer, check variant, the rule its failure must name). Every check variant of
# ``checks.all_checks()`` and every rule of ``checks.RULES`` appears at least once.
PROOFS = [
    (PhasesSkipLastRay, _p(C.check_phases_match_intersect), "phases.hits"),
    (OccludedPhasesInvert, _p(C.check_phases_match_intersect), "phases.occluded"),
    (SlotsShareMemory, _p(C.check_phases_match_intersect), "phases.slots"),
    (DeviceClockNegative, _p(C.check_phases_match_intersect), "phases.clock"),
    (MutatesRays, _p(C.check_rays_not_mutated), "rays.mutated-by-intersect"),
    (OccludedMutatesRays, _p(C.check_rays_not_mutated), "rays.mutated-by-occluded"),
    (CountersMutateRays, _p(C.check_rays_not_mutated), "rays.mutated-by-counters"),
    (StaleBuild, _p(C.check_build_is_idempotent), "build.hits-depend-on-history"),
    (OccludedStaleBuild, _p(C.check_build_is_idempotent), "build.occluded-depends-on-history"),
    (DependsOnBatchSize, _p(C.check_hits_invariant_to_batch_split, batch=1), "batch.hits"),
    (DependsOnBatchSize, _p(C.check_hits_invariant_to_batch_split, batch=7), "batch.hits"),
    (DependsOnBatchSize, _p(C.check_hits_invariant_to_batch_split, batch=1000), "batch.hits"),
    (OccludedDependsOnBatchSize, _p(C.check_hits_invariant_to_batch_split, batch=1), "batch.occluded"),
    (OccludedDependsOnBatchSize, _p(C.check_hits_invariant_to_batch_split, batch=7), "batch.occluded"),
    (OccludedDependsOnBatchSize, _p(C.check_hits_invariant_to_batch_split, batch=1000), "batch.occluded"),
    (DependsOnRayOrder, _p(C.check_hits_invariant_to_ray_order), "order.hits"),
    (OccludedDependsOnRayOrder, _p(C.check_hits_invariant_to_ray_order), "order.occluded"),
    (DropsLastRay, _p(C.check_miss_convention), "miss.count"),
    (WrongMissConvention, _p(C.check_miss_convention), "miss.sentinel"),
    (IntersectIgnoresTmax, _p(C.check_miss_convention), "miss.invalid-hit"),
    (HitsBehindOrigin, _p(C.check_miss_convention), "miss.outward-hit"),
    (EmptyBatchFails, _p(C.check_miss_convention), "miss.empty-batch"),
    (OccludedReturnsInts, _p(C.check_occluded_agrees_with_intersect, tmax="inf"), "occluded.dtype"),
    (IntersectIgnoresTmax, _p(C.check_occluded_agrees_with_intersect, tmax="inf"), "occluded.beyond-tmax"),
    (OccludedIgnoresTmax, _p(C.check_occluded_agrees_with_intersect, tmax="inf"), "occluded.blocks"),
    (OccludedIgnoresTmax, _p(C.check_occluded_agrees_with_intersect, tmax="below"), "occluded.blocks"),
    (OccludedIgnoresTmax, _p(C.check_occluded_agrees_with_intersect, tmax="above"), "occluded.blocks"),
    (OccludedIgnoresTmax, _p(C.check_occluded_agrees_with_intersect, tmax="half"), "occluded.blocks"),
    (NeverOccludes, _p(C.check_occluded_agrees_with_intersect, tmax="inf"), "occluded.passes"),
    (IntersectIgnoresTmax, _p(C.check_occluded_agrees_with_intersect, tmax="below"), "occluded.beyond-tmax"),
    (ShrinksTmax, _p(C.check_occluded_agrees_with_intersect, tmax="above"), "occluded.lost-above"),
    (IntersectIgnoresTmax, _p(C.check_tmin_tmax_window), "window.false-hit"),
    (IgnoresTmin, _p(C.check_tmin_tmax_window), "window.wrong-layer"),
    (ReturnsNaN, _p(C.check_no_nan_outputs), "nan.values"),
    (OccludedReturnsInts, _p(C.check_no_nan_outputs), "nan.occluded-dtype"),
    (ZeroDirectionHits, _p(C.check_no_nan_outputs), "nan.zero-direction"),
    (NaNWithCounters, _p(C.check_no_nan_outputs), "nan.counters"),
    (IgnoresNearHits, _p(C.check_near_origin_hits, scene="closed"), "agreement.false-miss"),
    (IgnoresNearHits, _p(C.check_near_origin_hits, scene="open"), "agreement.false-miss"),
    (OccludedIgnoresNearHits, _p(C.check_near_origin_hits, scene="closed"), "agreement.shadow"),
    (OccludedIgnoresNearHits, _p(C.check_near_origin_hits, scene="open"), "agreement.shadow"),
    (DropsLastRay, _p(C.check_matches_oracle_on_stairs), "agreement.count"),
    (NaNOnGrazing, _p(C.check_matches_oracle_on_stairs), "agreement.nan"),
    (DropsTriangles, _p(C.check_matches_oracle_on_stairs), "agreement.false-miss"),
    (ZeroComponentMisses, _p(C.check_matches_oracle_on_stairs), "stairs.analytic"),
    (DropsTriangles, _p(C.check_matches_oracle_on_cornell), "agreement.false-miss"),
    (GrowsTriangles, _p(C.check_matches_oracle_on_cornell), "agreement.false-hit"),
    (ScalesT, _p(C.check_matches_oracle_on_cornell), "agreement.t"),
    (SwappedUV, _p(C.check_matches_oracle_on_cornell), "agreement.uv"),
    (NeighbourTriangle, _p(C.check_matches_oracle_on_cornell), "agreement.off-triangle"),
    (SkipsFirstHit, _p(C.check_matches_oracle_on_cornell), "agreement.wrong-triangle"),
    (OccludedReturnsInts, _p(C.check_matches_oracle_on_cornell), "agreement.shadow-dtype"),
    (NeverOccludes, _p(C.check_matches_oracle_on_cornell), "agreement.shadow"),
    (DropsTriangles, _p(C.check_matches_oracle_on_procedural), "agreement.false-miss"),
    (NeverOccludes, _p(C.check_matches_oracle_on_procedural), "agreement.shadow"),
    (SwappedUV, _p(C.check_matches_oracle_on_procedural), "agreement.uv"),
    (NeighbourTriangle, _p(C.check_matches_oracle_on_procedural), "agreement.off-triangle"),
    (DropsTriangles, _p(C.check_matches_oracle_on_real_mesh), "agreement.false-miss"),
    (NeighbourTriangle, _p(C.check_matches_oracle_on_real_mesh), "agreement.off-triangle"),
    (LeaksEdges, _p(C.check_edges_and_vertices_watertight), "watertight.miss"),
    (NaiveClaimsWatertight, _p(C.check_edges_and_vertices_watertight), "watertight.miss"),
    (OccludedLeaksEdges, _p(C.check_edges_and_vertices_watertight), "watertight.occluded"),
    (ScalesT, _p(C.check_edges_and_vertices_watertight), "watertight.t"),
    (CountersMissing, _p(C.check_counters_shape), "counters.missing"),
    (NegativeCounters, _p(C.check_counters_shape), "counters.negative"),
    (ZeroCounters, _p(C.check_counters_shape), "counters.zero"),
    (CountingChangesHits, _p(C.check_counters_shape), "counters.changes-hits"),
]

# The renderers that break a rule the suite states, by name (``raybench check`` on each names its rule).
BROKEN = {cls.name: cls for cls, _, _ in PROOFS}
