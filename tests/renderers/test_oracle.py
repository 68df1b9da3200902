"""The oracle against hand-built ray/triangle cases with closed-form answers.

The oracle decides every dispute in the conformance suite, so it is checked here on its own:
edges, vertices, parallel rays, hits behind the origin, exact t, the closest-hit tie rule,
exact tmin/tmax, degenerate rays, and its conservative BVH against brute force.
"""
from __future__ import annotations

import numpy as np
import pytest

from harness.contract import RayBatch
from harness.errors import UserError
from renderers.oracle import Oracle
from scenes.model import Camera, Scene
from tests.conformance import scenes_for_checks as S

CAM = Camera(eye=(0.3, 0.3, 3.0), look_at=(0.3, 0.3, 0.0))
TRI = Scene("one-triangle", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)], (0.5, 0.5, 0.5), CAM)
# Unit square split along its diagonal (0,0)-(1,1): triangles 0 and 1 share that edge.
SQUARE = Scene("square", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], [(0, 1, 2), (0, 2, 3)],
               (0.5, 0.5, 0.5), CAM)


def oracles():
    return [Oracle(), Oracle(brute=True)]


def trace(scene, origins, directions, tmin=0.0, tmax=np.inf):
    rays = RayBatch.make(origins, directions, tmin, tmax)
    out = []
    for o in oracles():
        o.build(scene)
        out.append((o.intersect(rays), o.occluded(rays)))
    (h, occ), (hb, occb) = out
    for f in ("t", "prim", "u", "v"):
        np.testing.assert_array_equal(getattr(h, f), getattr(hb, f), err_msg=f"BVH and brute force differ in {f}")
    np.testing.assert_array_equal(occ, occb)
    np.testing.assert_array_equal(occ, h.hit)
    return h


def test_oracle_hit_inside_triangle_has_exact_t_and_barycentrics():
    h = trace(TRI, [(0.25, 0.5, 1.0)], [(0, 0, -1)])
    assert h.t.dtype == np.float64
    assert (h.prim[0], h.t[0], h.u[0], h.v[0]) == (0, 1.0, 0.25, 0.5)


def test_oracle_t_is_in_units_of_direction_length():
    h = trace(TRI, [(0.25, 0.25, 1.0)], [(0, 0, -4)])
    assert h.t[0] == 0.25


def test_oracle_hits_both_sides():
    h = trace(TRI, [(0.25, 0.25, -2.0)], [(0, 0, 1)])
    assert (h.prim[0], h.t[0]) == (0, 2.0)


@pytest.mark.parametrize("point", [(0.5, 0.0), (0.0, 0.5), (0.5, 0.5), (0.0, 0.0), (1.0, 0.0), (0.0, 1.0)],
                         ids=["edge-p0p1", "edge-p0p2", "edge-p1p2", "vertex-p0", "vertex-p1", "vertex-p2"])
def test_oracle_counts_edges_and_vertices_as_inside(point):
    x, y = point
    h = trace(TRI, [(x, y, 1.0), (x + 0.125, y + 0.25, 1.0)], [(0, 0, -1), (-0.125, -0.25, -1)])
    np.testing.assert_array_equal(h.prim, [0, 0])
    np.testing.assert_array_equal(h.t, [1.0, 1.0])


def test_oracle_misses_just_outside_an_edge():
    eps = np.float32(2.0 ** -20)
    h = trace(TRI, [(0.5, -eps, 1.0), (-eps, 0.5, 1.0), (0.5 + eps, 0.5 + eps, 1.0)], [(0, 0, -1)] * 3)
    np.testing.assert_array_equal(h.prim, [-1, -1, -1])


def test_oracle_ray_in_the_triangle_plane_misses():
    # det = 0: the ray lies in the plane (crossing the triangle) or runs parallel above it.
    h = trace(TRI, [(-1.0, 0.25, 0.0), (-1.0, 0.25, 0.5)], [(1, 0, 0), (1, 0, 0)])
    np.testing.assert_array_equal(h.prim, [-1, -1])
    assert np.all(np.isinf(h.t)) and np.all(h.u == 0) and np.all(h.v == 0)


def test_oracle_hit_behind_the_origin_needs_a_negative_tmin():
    o, d = [(0.25, 0.25, -1.0)], [(0, 0, -1)]
    assert trace(TRI, o, d).prim[0] == -1
    h = trace(TRI, o, d, tmin=-2.0)
    assert (h.prim[0], h.t[0]) == (0, -1.0)


def test_oracle_honours_tmin_and_tmax_exactly():
    one = np.float32(1.0)
    below, above = np.nextafter(one, np.float32(0)), np.nextafter(one, np.float32(2))
    o, d = [(0.25, 0.25, 1.0)] * 4, [(0, 0, -1)] * 4
    h = trace(TRI, o, d, tmin=[0, 0, one, above], tmax=[one, below, np.inf, np.inf])
    np.testing.assert_array_equal(h.prim, [0, -1, 0, -1])
    assert trace(TRI, [(0.25, 0.25, 1.0)], [(0, 0, -1)], tmin=2.0, tmax=1.0).prim[0] == -1


def test_oracle_shared_edge_tie_goes_to_the_lowest_prim_id():
    o, d = [(0.5, 0.5, 1.0), (0.25, 0.25, 1.0)], [(0, 0, -1), (0, 0, -1)]
    np.testing.assert_array_equal(trace(SQUARE, o, d).prim, [0, 0])
    swapped = SQUARE.replace(faces=SQUARE.faces[::-1].copy())
    np.testing.assert_array_equal(trace(swapped, o, d).prim, [0, 0])
    # Exactly duplicated triangles: the same t, the lower id wins whichever is listed first.
    dup = TRI.replace(faces=np.repeat(TRI.faces, 3, axis=0), albedo=np.full((3, 3), 0.5, np.float32))
    assert trace(dup, [(0.25, 0.25, 1.0)], [(0, 0, -1)]).prim[0] == 0


def test_oracle_closest_hit_is_the_nearest_layer():
    h = trace(S.layers(4), [(0.1, 0.2, 0.0), (0.1, 0.2, 5.0)], [(0, 0, 1), (0, 0, -1)])
    np.testing.assert_array_equal(h.t, [1.0, 1.0])
    np.testing.assert_array_equal(h.prim // 2, [0, 3])


def test_oracle_degenerate_rays_miss_without_nan():
    o = [(0.25, 0.25, 1.0)] * 5
    d = [(0, 0, 0), (-0.0, -0.0, -0.0), (np.nan, 0, -1), (0, 0, -np.inf), (0.0, -0.0, -1.0)]
    h = trace(TRI, o, d)
    np.testing.assert_array_equal(h.prim, [-1, -1, -1, -1, 0])
    assert not np.isnan(h.t).any() and not np.isnan(h.u).any() and not np.isnan(h.v).any()
    assert trace(TRI, [(np.nan, 0.25, 1.0)], [(0, 0, -1)]).prim[0] == -1


def test_oracle_degenerate_triangle_is_never_hit():
    flat = Scene("degenerate", [(0, 0, 0), (1, 0, 0), (2, 0, 0)], [(0, 1, 2)], (0.5, 0.5, 0.5), CAM)
    h = trace(flat, [(0.5, 1.0, 0.0), (0.5, 0.0, 1.0)], [(0, -1, 0), (0, 0, -1)])
    np.testing.assert_array_equal(h.prim, [-1, -1])


@pytest.mark.parametrize("scale", [1e5, 1e-6])
def test_oracle_is_exact_at_large_and_tiny_scales(scale):
    s = np.float32(scale)
    big = TRI.replace(vertices=(TRI.vertices * s + s).astype(np.float32))
    origin = np.array([(1.25 * s, 1.25 * s, 3 * s)], np.float32)
    h = trace(big, origin, [(0, 0, -1)])
    assert h.prim[0] == 0
    # Exact answer from the float32 inputs, taken in float64: o_z - plane z.
    expect = float(origin[0, 2]) - float(big.vertices[0, 2])
    assert abs(h.t[0] - expect) <= 1e-15 * expect


def test_oracle_closed_mesh_never_leaks_from_inside():
    """Every ray from inside a closed icosphere hits it: no crack between triangles."""
    v, f = S.icosphere(subdiv=3)
    ball = Scene("ball", v.astype(np.float32), f, (0.5, 0.5, 0.5), CAM)
    rng = np.random.default_rng(12345)
    n = 20000
    o = rng.uniform(-0.3, 0.3, (n, 3))
    d = rng.normal(size=(n, 3))
    d[np.arange(n // 4), rng.integers(0, 3, n // 4)] = 0.0  # directions in an axis plane
    # Rays aimed exactly at mesh vertices (shared by 5-6 triangles).
    o2 = np.zeros((len(v), 3), np.float32)
    h = trace(ball, np.vstack([o, o2]), np.vstack([d, ball.vertices]))
    assert h.hit.all(), f"{int((~h.hit).sum())} rays leak (first: {int(np.flatnonzero(~h.hit)[0])})"


def test_oracle_bvh_agrees_with_brute_force_on_a_soup():
    scene = S.soup(2000, seed=4)
    rng = np.random.default_rng(1)
    n = 5000
    o = rng.uniform(-2, 2, (n, 3))
    d = rng.uniform(-1, 1, (n, 3)) - o
    d[::7, 0] = 0.0
    d[::11, 1] = -0.0
    tmax = np.where(rng.random(n) < 0.3, rng.uniform(0.1, 1.0, n), np.inf)
    h = trace(scene, o, d, tmax=tmax)  # trace() asserts bitwise BVH == brute
    assert 0.2 < h.hit.mean() < 0.99


def test_oracle_reports_its_bvh_and_validates_parameters():
    info = Oracle().build(S.blob())
    assert info.nodes >= 1 and info.leaves >= 1 and info.accel_bytes > 0 and info.tri_refs == S.blob().n_triangles
    assert Oracle(brute=True).build(S.blob()).accel_bytes == 0
    with pytest.raises(UserError, match=r"oracle: parameter leaf_size: expected int ≥ 1, got 0"):
        Oracle(leaf_size=0)


def test_oracle_handles_an_empty_scene_and_an_empty_batch():
    empty = TRI.replace(faces=np.zeros((0, 3), np.int32), albedo=np.zeros((0, 3), np.float32))
    for o in oracles():
        o.build(empty)
        h = o.intersect(RayBatch.make([(0, 0, 1)], [(0, 0, -1)]))
        assert h.prim[0] == -1 and np.isinf(h.t[0])
        o.build(TRI)
        assert len(o.intersect(RayBatch.make(np.zeros((0, 3)), np.zeros((0, 3))))) == 0


def test_oracle_bvh_agrees_with_brute_force_on_axis_aligned_and_degenerate_rays():
    """Rays starting on box planes, in face planes and with ±0 components: the BVH's slab test
    meets 0·inf there, and must still prune nothing."""
    from tests.conformance.checks import _hard_rays

    cube = S.grid_cube(4)
    rays = _hard_rays()
    g = np.arange(-8, 9) / 2.0
    xs, ys = np.meshgrid(g, g)
    grid_o = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, 6.0)])
    o = np.vstack([rays.origins, grid_o, grid_o * [1, 1, 0]])
    d = np.vstack([rays.directions, np.tile([0, 0, -1.0], (len(grid_o), 1)), np.tile([1.0, -0.0, 0], (len(grid_o), 1))])
    h = trace(cube, o, d)
    assert h.hit[len(rays):len(rays) + len(grid_o)].all()  # every grid point of the top face, edges included


def test_oracle_bvh_agrees_with_brute_force_on_a_real_mesh():
    """Conservativeness on real data: camera and shadow rays on the 16k-triangle bunny."""
    path = S.MESHES / "bunny_res2.ply"
    if not path.exists():
        pytest.skip(f"no real mesh: {path} is absent")
    from harness import pipeline
    from scenes.loaders import load_mesh

    scene = load_mesh(path)
    rays = pipeline.primary_rays(scene.camera.with_resolution(48, 48))
    h = trace(scene, rays.origins, rays.directions)
    shadows = pipeline.shadow_rays(scene, rays, h)
    b = shadows.batch
    trace(scene, b.origins, b.directions, b.tmin, b.tmax)
    assert h.hit.mean() > 0.1
