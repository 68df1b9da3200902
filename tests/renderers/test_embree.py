"""What is specific to ``embree``: tmin emulation, the robust flag, threads, the u/v convention.

The shared rules (batch invariance, occluded vs intersect, no NaN, ...) are checked for every
renderer by ``tests/conformance``.
"""
from __future__ import annotations

import numpy as np
import pytest

from harness.contract import RayBatch
from scenes.model import Camera, PointLight, Scene

pytest.importorskip("embreex", reason="embreex is not installed (pip install embreex)")

from renderers.embree import CHUNK_RAYS, CHUNKS_PER_THREAD, MIN_CHUNK_RAYS, Embree, chunk_spans  # noqa: E402


def _two_planes() -> Scene:
    """Two unit squares facing +z at z = 0 (prims 0, 1) and z = -1 (prims 2, 3)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                  [0, 0, -1], [1, 0, -1], [1, 1, -1], [0, 1, -1]], np.float32)
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]], np.int32)
    return Scene("two-planes", v, f, (0.5, 0.5, 0.5), Camera([0.5, 0.5, 3], [0.5, 0.5, 0]),
                 (PointLight([0.5, 0.5, 3], 1.0),))


def _wavy_grid(n: int = 48) -> Scene:
    xs = np.linspace(0.0, 1.0, n + 1)
    X, Y = np.meshgrid(xs, xs)
    v = np.stack([X.ravel(), Y.ravel(), 0.1 * np.sin(7 * X.ravel()) * np.cos(5 * Y.ravel())], 1)
    a = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    f = np.concatenate([np.stack([a, a + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + n + 1], 1)])
    return Scene("wavy", v.astype(np.float32), f.astype(np.int32), (0.5, 0.5, 0.5),
                 Camera([0.5, 0.5, 3], [0.5, 0.5, 0]), (PointLight([0.5, 0.5, 3], 1.0),))


def _down_rays(n: int, seed: int = 12345, **kw) -> RayBatch:
    rng = np.random.default_rng(seed)
    o = np.c_[rng.uniform(0.05, 0.95, (n, 2)), np.full(n, 2.0)]
    d = np.c_[rng.normal(0, 0.05, (n, 2)), -np.ones(n)] * rng.uniform(0.5, 2.0, (n, 1))
    return RayBatch.make(o, d, **kw)


@pytest.fixture
def embree():
    r = Embree(threads=2)
    yield r
    r.close()


def test_embree_barycentrics_follow_the_contract(embree):
    """point = (1-u-v) p0 + u p1 + v p2 with the scene's own vertex order."""
    scene = _wavy_grid(8)
    embree.build(scene)
    rays = _down_rays(500)
    hits = embree.intersect(rays)
    assert hits.hit.mean() > 0.8
    rays, hits = rays.subset(hits.hit), embree.intersect(rays.subset(hits.hit))
    tri = scene.vertices[scene.faces[hits.prim]].astype(np.float64)
    u, v = hits.u.astype(np.float64)[:, None], hits.v.astype(np.float64)[:, None]
    from_uv = (1 - u - v) * tri[:, 0] + u * tri[:, 1] + v * tri[:, 2]
    from_t = rays.origins + hits.t[:, None].astype(np.float64) * rays.directions
    np.testing.assert_allclose(from_uv, from_t, atol=2e-6)


def test_embree_tmin_emulation_skips_near_hits_and_reports_t_from_the_origin(embree):
    embree.build(_two_planes())
    # Origins at z = 2, straight down with |d| = 2: planes at t = 1 (z=0) and t = 1.5 (z=-1).
    o = [[0.3, 0.6, 2.0]] * 6
    d = [[0.0, 0.0, -2.0]] * 6
    tmin = [0.0, 0.5, 1.2, 1.6, 1.0, 1.2]
    tmax = [np.inf, np.inf, np.inf, np.inf, 1.0, 1.4]
    rays = RayBatch.make(o, d, tmin, tmax)
    before = rays.copy()
    hits = embree.intersect(rays)
    np.testing.assert_allclose(hits.t[:4], [1.0, 1.0, 1.5, np.inf], rtol=1e-6)
    assert hits.prim[:4].tolist()[3] == -1
    assert set(hits.prim[:2]) <= {0, 1} and hits.prim[2] in (2, 3)
    # tmin == tmax == 1.0 exactly on the plane: [tmin, tmax] is closed, within the emulation's
    # one-ULP rounding; the last ray's interval [1.2, 1.4] contains no surface.
    assert hits.prim[5] == -1 and hits.t[5] == np.inf
    occ = embree.occluded(rays)
    assert occ.tolist()[:4] == [True, True, True, False] and not occ[5]
    assert occ[4] == (hits.prim[4] >= 0)
    # the rays (and in particular tmax, which embreex overwrites in place) are untouched
    for name in ("origins", "directions", "tmin", "tmax"):
        np.testing.assert_array_equal(getattr(rays, name), getattr(before, name))


def test_embree_tmin_emulation_matches_oracle_on_random_intervals(embree):
    from renderers.oracle import Oracle

    scene = _wavy_grid()
    rng = np.random.default_rng(7)
    n = 4000
    base = _down_rays(n)
    rays = RayBatch.make(base.origins, base.directions, rng.uniform(0, 2, n), rng.uniform(0.5, 3, n))
    embree.build(scene)
    oracle = Oracle()
    oracle.build(scene)
    ref, got = oracle.intersect(rays), embree.intersect(rays)
    # Random rays essentially never graze edges; the only legitimate differences are hits
    # within float32 rounding of tmin/tmax (the emulation's known ULP slack).
    differ = ref.prim != got.prim
    near_bound = (np.minimum(np.abs(ref.t - rays.tmin), np.abs(ref.t - rays.tmax)) < 1e-5
                  ) | (np.minimum(np.abs(got.t - rays.tmin), np.abs(got.t - rays.tmax)) < 1e-5)
    assert not (differ & ~near_bound).any(), f"first disagreeing ray: {np.flatnonzero(differ & ~near_bound)[:5]}"
    both = ref.hit & got.hit
    np.testing.assert_allclose(got.t[both], ref.t[both], rtol=1e-5)
    np.testing.assert_array_equal(embree.occluded(rays), got.hit)


@pytest.mark.parametrize("robust", [True, False])
def test_embree_records_robust_mode(robust):
    r = Embree(robust=robust, threads=1)
    info = r.build(_two_planes())
    assert info.extra["robust"] is robust
    assert info.accel_bytes is None  # embreex does not expose the BVH size: unknown, not 0
    assert r.intersect(RayBatch.make([[0.5, 0.4, 1.0]], [[0.0, 0.0, -1.0]])).prim[0] in (0, 1)


def _one_and_many(scene: Scene, rays: RayBatch):
    """Embree with one thread and with three, built on ``scene``; asserts that both give the
    same hits and occlusion answers for ``rays`` and returns (one, many, one's hits)."""
    one, many = Embree(threads=1), Embree(threads=3)
    one.build(scene)
    many.build(scene)
    a, b = one.intersect(rays), many.intersect(rays)
    for name in ("t", "prim", "u", "v"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(one.occluded(rays), many.occluded(rays))
    return one, many, a


def test_embree_threads_give_identical_results():
    scene = _wavy_grid()
    rays = _down_rays(2 * CHUNK_RAYS + 123)  # several chunks, a ragged last one
    one, many, _ = _one_and_many(scene, rays)
    assert one.build(scene).extra["threads"] == 1 and many.build(scene).extra["threads"] == 3
    many.close()


def test_embree_threads_zero_means_all_cores():
    import os

    assert Embree(threads=0).build(_two_planes()).extra["threads"] == (os.cpu_count() or 1)


def test_embree_degenerate_rays_are_clean_misses(embree):
    embree.build(_two_planes())
    o = [[0.5, 0.5, 2.0], [np.nan, 0.5, 2.0], [0.5, 0.5, 2.0], [0.5, 0.5, 2.0], [0.5, 0.5, 2.0]]
    d = [[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [np.inf, 0.0, -1.0], [0.0, 0.0, -1.0]]
    rays = RayBatch.make(o, d, [0, 0, 3, 0, np.inf], [np.inf, np.inf, 1, np.inf, np.inf])
    hits = embree.intersect(rays)
    assert (hits.prim == -1).all() and np.isinf(hits.t).all()
    assert (hits.u == 0).all() and (hits.v == 0).all()
    assert not embree.occluded(rays).any()


def test_embree_empty_scene_misses(embree):
    scene = _two_planes()
    embree.build(scene.replace(faces=np.zeros((0, 3), np.int32), albedo=np.zeros((0, 3), np.float32)))
    rays = _down_rays(5)
    assert (embree.intersect(rays).prim == -1).all() and not embree.occluded(rays).any()


@pytest.mark.parametrize("threads", [1, 2, 3, 16, 64])
@pytest.mark.parametrize("n", [1, 2047, 2048, 67_313, 262_144, 1_000_003])
def test_chunk_spans_cover_the_rays_and_keep_every_thread_busy(n, threads):
    spans = chunk_spans(n, threads)
    assert spans[0][0] == 0 and spans[-1][1] == n
    assert all(a < b and b == c for (a, b), (c, _) in zip(spans, spans[1:] + [(n, None)]))
    sizes = [b - a for a, b in spans[:-1]] or [spans[0][1]]
    assert len(set(sizes)) == 1 and sizes[0] <= CHUNK_RAYS
    if threads == 1:
        assert sizes[0] == min(n, CHUNK_RAYS)
    elif n >= threads * CHUNKS_PER_THREAD * MIN_CHUNK_RAYS:
        assert len(spans) >= threads * CHUNKS_PER_THREAD  # no core waits for lack of spans
    else:
        assert sizes[0] == min(n, MIN_CHUNK_RAYS)


def test_embree_rays_left_out_and_moved_keep_their_places_across_chunks():
    """A batch of several chunks whose rays are in part left out (NaN origin, empty interval)
    and in part moved (tmin > 0): prepared once for the whole batch, each chunk's answers must
    land on the rays they belong to, with one thread or several, and match ray-by-ray calls."""
    scene = _wavy_grid()
    n = 3 * MIN_CHUNK_RAYS + 77
    base = _down_rays(n, seed=7)
    rng = np.random.default_rng(3)
    o, tmin, tmax = base.origins.copy(), np.zeros(n, np.float32), np.full(n, np.inf, np.float32)
    o[rng.random(n) < 0.05, 0] = np.nan
    tmin[rng.random(n) < 0.5] = 0.5
    empty = rng.random(n) < 0.05
    tmin[empty], tmax[empty] = 2.0, 1.0
    rays = RayBatch.make(o, base.directions, tmin, tmax)
    one, many, a = _one_and_many(scene, rays)
    bad = np.isnan(o[:, 0]) | empty
    assert (a.prim[bad] == -1).all() and not one.occluded(rays)[bad].any()
    assert (a.prim[~bad] >= 0).mean() > 0.9
    for i in rng.choice(n, 40, replace=False):  # each answer belongs to its own ray
        single = one.intersect(RayBatch.make(o[i:i + 1], base.directions[i:i + 1], tmin[i:i + 1], tmax[i:i + 1]))
        assert single.prim[0] == a.prim[i] and single.t[0] == a.t[i]
    many.close()
