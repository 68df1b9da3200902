"""What is specific to ``naive``: brute-force counters and the lowest-id tie rule."""
from __future__ import annotations

import numpy as np

from harness.contract import RayBatch
from renderers.naive import Naive
from tests.conformance import scenes_for_checks as S


def test_naive_counts_every_triangle_for_closest_hit_and_stops_at_the_first_any_hit():
    scene = S.layers(4)  # layer j = triangles 2(j-1), 2(j-1)+1 at z = j
    r = Naive()
    info = r.build(scene)
    assert info.accel_bytes == 0 and info.extra["packed_bytes"] == scene.n_triangles * 36
    rays = RayBatch.make([(0.5, 0.25, 0.0), (0.5, 0.25, 2.5), (0.5, 0.25, 9.0)], [(0, 0, 1), (0, 0, 1), (0, 0, 1)])
    h = r.intersect(rays, counters=True)
    np.testing.assert_array_equal(h.tris, [scene.n_triangles] * 3)
    assert h.nodes is None  # no nodes in brute force
    np.testing.assert_array_equal(h.prim // 2, [0, 2, -1])
    occ, tested = r.occluded_counts(rays)
    np.testing.assert_array_equal(occ, [True, True, False])
    # Any hit exits at the first triangle hit in index order. (0.5, 0.25) lies below the quads'
    # diagonal y = x, i.e. in each layer's first triangle: triangle 0 for ray 0, triangle 4 (layer
    # 3) for ray 1; a miss tests them all.
    np.testing.assert_array_equal(tested, [1, 5, scene.n_triangles])
    np.testing.assert_array_equal(r.occluded(rays), occ)
    plain = r.intersect(rays)
    assert plain.tris is None and plain.nodes is None
    np.testing.assert_array_equal(plain.t, h.t)


def test_naive_tie_goes_to_the_lowest_prim_id():
    tri = S.layers(1)
    dup = tri.replace(faces=np.vstack([tri.faces, tri.faces]), albedo=np.vstack([tri.albedo, tri.albedo]))
    r = Naive()
    r.build(dup)
    h = r.intersect(RayBatch.make([(0.5, 0.25, 0.0)], [(0, 0, 1)]))
    assert h.prim[0] == 0  # triangle 0 and its copy 2 tie at t = 1; the lower id wins
    assert h.t.dtype == np.float32 and h.t[0] == 1.0
