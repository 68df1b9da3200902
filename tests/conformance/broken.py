"""Tiny renderers that each break exactly one contract rule, to prove the checks can fail.

Each wraps the oracle (so everything else about it is right) and bends one thing, the way a
real renderer plausibly would (scikit-learn's ``NotInvariantPredict`` & co. in
``sklearn/utils/tests/test_estimator_checks.py``). ``test_checks.py`` asserts that the matching
check fails on it with the expected message, and passes on the oracle.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from harness.contract import Capabilities, Hits, RayBatch
from renderers.naive import Naive
from renderers.oracle import Oracle


class MutatesRays(Oracle):
    """Clamps infinite tmax in place (a common 'optimisation' before uploading to a device)."""

    name = "mutates-rays"

    def intersect(self, rays, counters=False):
        np.minimum(rays.tmax, np.float32(1e30), out=rays.tmax)
        return super().intersect(rays, counters)


class DependsOnBatchSize(Oracle):
    """Rounds t differently when the batch is not a multiple of its 'SIMD width' of 3."""

    name = "depends-on-batch-size"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        t = h.t * (1.0 + 1e-9 * (len(rays) % 3))
        return dataclasses.replace(h, t=np.ascontiguousarray(t))


class DependsOnRayOrder(Oracle):
    """Sorts rays by direction for coherence and forgets to scatter the hits back."""

    name = "depends-on-ray-order"

    def intersect(self, rays, counters=False):
        order = np.argsort(rays.directions[:, 0], kind="stable")
        return super().intersect(rays.subset(order), counters)

    def occluded(self, rays):
        order = np.argsort(rays.directions[:, 0], kind="stable")
        return super().occluded(rays.subset(order))


class OccludedIgnoresTmax(Oracle):
    """Any-hit query that forgets the shadow ray's tmax (blocks by things behind the light)."""

    name = "occluded-ignores-tmax"

    def occluded(self, rays):
        far = RayBatch(rays.origins, rays.directions, rays.tmin, np.full(len(rays), np.inf, np.float32))
        return super().occluded(far)


class IgnoresTmin(Oracle):
    """Treats tmin as 0 (closest hit from the origin, whatever the window)."""

    name = "ignores-tmin"

    def _trace(self, rays, any_hit):
        zero = RayBatch(rays.origins, rays.directions, np.zeros(len(rays), np.float32), rays.tmax)
        return super()._trace(zero, any_hit)


class ReturnsNaN(Oracle):
    """Computes u, v as 0 * inf for rays with a zero direction component (no guard)."""

    name = "returns-nan"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        zero = np.any(rays.directions == 0, axis=1)
        u = np.where(zero, np.nan, h.u)
        return dataclasses.replace(h, u=np.ascontiguousarray(u))


class WrongMissConvention(Oracle):
    """Reports a miss as t = FLT_MAX instead of inf."""

    name = "wrong-miss-convention"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        t = np.where(h.prim < 0, np.finfo(np.float32).max, h.t)
        return dataclasses.replace(h, t=np.ascontiguousarray(t))


class StaleBuild(Oracle):
    """Keeps the first scene it was built with (a cache keyed on nothing)."""

    name = "stale-build"

    def build(self, scene):
        if getattr(self, "_first_scene", None) is None:
            self._first_scene = scene
        return super().build(self._first_scene)


class DropsTriangles(Oracle):
    """Loses every 5th triangle while building (an off-by-one in a partition)."""

    name = "drops-triangles"

    def build(self, scene):
        keep = np.arange(scene.n_triangles) % 5 != 4
        faces = scene.faces.copy()
        faces[~keep] = faces[~keep][:, [0, 0, 0]]  # zero-area: never hit, ids stay aligned
        return super().build(scene.replace(faces=faces))


class LeaksEdges(Oracle):
    """Claims robust_watertight but rejects hits exactly on an edge (strict inside test)."""

    name = "leaks-edges"

    def intersect(self, rays, counters=False):
        h = super().intersect(rays, counters)
        edge = (h.prim >= 0) & (np.minimum(np.minimum(h.u, h.v), 1.0 - h.u - h.v) <= 1e-12)
        miss = Hits.misses(len(rays), np.float64)
        pick = lambda a, b: np.ascontiguousarray(np.where(edge, a, b))  # noqa: E731
        return Hits(pick(miss.t, h.t), pick(miss.prim, h.prim), pick(miss.u, h.u), pick(miss.v, h.v))

    def occluded(self, rays):
        return self.intersect(rays).hit


class CountersMissing(Oracle):
    """Declares counters=True but never fills them."""

    name = "counters-missing"
    capabilities = dataclasses.replace(Oracle.capabilities, counters=True)


class DeclaresNothing(Oracle):
    """The oracle declaring no capabilities: capability-gated checks must not run on it."""

    name = "declares-nothing"
    capabilities = Capabilities()


class NaiveClaimsWatertight(Naive):
    """The paper's float32 Möller–Trumbore claiming robust_watertight: it is not, and the
    watertight check must see its cracks (rays from inside a closed cube slip through edges)."""

    name = "naive-claims-watertight"
    capabilities = dataclasses.replace(Naive.capabilities, robust_watertight=True)
