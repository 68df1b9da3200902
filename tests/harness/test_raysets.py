"""Ray sets (``harness.run.raysets``): deterministic from their seed, and each the kind it claims,
checked against geometry whose answer is known (an octahedron, a square) and the float64 oracle."""
from __future__ import annotations

import numpy as np
import pytest

from harness import registry
from harness.run import raysets
from scenes.model import Camera, Scene


def _scene(vertices, faces, eye, look_at=(0.0, 0.0, 0.0)) -> Scene:
    return Scene("t", np.asarray(vertices, np.float32), np.asarray(faces, np.int32), np.full(3, 0.8, np.float32),
                 Camera(eye=np.asarray(eye, float), look_at=np.asarray(look_at, float), width=8, height=8))


def octahedron(eye=(0.3, 0.2, 4.0)) -> Scene:
    """Closed and outward-wound; from ``eye`` (above +z) the top vertex's four faces all face the
    eye, the bottom one's four all face away, and every equatorial vertex has faces of both kinds."""
    v = [(1, 0, 0), (0, 1, 0), (-1, 0, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    f = [(0, 1, 4), (1, 2, 4), (2, 3, 4), (3, 0, 4), (1, 0, 5), (2, 1, 5), (3, 2, 5), (0, 3, 5)]
    return _scene(v, f, eye)


def square() -> Scene:
    """Two triangles of the plane z = 0, wound to face +z."""
    return _scene([(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)], [(0, 1, 2), (0, 2, 3)], (0.0, -3.0, 2.0))


@pytest.fixture(scope="module")
def oracle():
    return registry.create("oracle", {})


@pytest.mark.parametrize("kind", raysets.KINDS)
def test_ray_sets_are_deterministic_from_their_seed(kind):
    scene = octahedron()
    a, b = raysets.rays_for(scene, kind, 64, seed=7), raysets.rays_for(scene, kind, 64, seed=7)
    other = raysets.rays_for(scene, kind, 64, seed=8)
    for name in ("origins", "directions", "tmin", "tmax"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.origins, other.origins) or not np.array_equal(a.directions, other.directions)
    assert len(a) == 64 and a.width == 0
    np.testing.assert_allclose(np.linalg.norm(a.directions, axis=1), 1.0, rtol=1e-6)


def test_vertex_rays_aim_at_one_sided_closed_fans_and_hit_at_the_vertex_distance(oracle):
    scene = octahedron()
    rays = raysets.rays_for(scene, "vertices", 40, seed=1)
    eye = np.asarray(scene.camera.eye)
    top, bottom = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])
    unit = lambda p: (p - eye) / np.linalg.norm(p - eye)  # noqa: E731
    to_top = np.linalg.norm(rays.directions - unit(top), axis=1) < 1e-6
    to_bottom = np.linalg.norm(rays.directions - unit(bottom), axis=1) < 1e-6
    assert np.all(to_top | to_bottom), "a ray aims at an equatorial vertex, whose fan is two-sided"
    assert to_top.any() and to_bottom.any()
    oracle.build(scene)
    hits = oracle.intersect(rays)
    assert np.all(hits.prim >= 0)
    np.testing.assert_allclose(hits.t[to_top], np.linalg.norm(top - eye), rtol=1e-6)
    # The bottom vertex is behind the front faces: those rays stop earlier, on the surface.
    assert np.all(hits.t[to_bottom] < np.linalg.norm(bottom - eye) * (1 - 1e-3))


def test_edge_rays_pass_through_the_shared_edge(oracle):
    scene = square()  # one shared edge, the diagonal x = y; the four outer edges are boundary edges
    rays = raysets.rays_for(scene, "edges", 200, seed=3)
    oracle.build(scene)
    hits = oracle.intersect(rays)
    assert np.all(hits.prim >= 0)
    p = rays.origins.astype(np.float64) + hits.t.astype(np.float64)[:, None] * rays.directions
    np.testing.assert_allclose(p[:, 0], p[:, 1], atol=1e-6)
    assert np.ptp(p[:, 0]) > 1.0  # spread along the edge, not one point


def test_edge_rays_skip_edges_whose_triangles_face_opposite_sides():
    scene = octahedron()  # the equator's edges join a face towards the eye and one away from it
    edges, uses, pair = raysets.mesh_edges(scene)
    assert np.all(uses == 2) and np.all(pair >= 0)
    rays = raysets.rays_for(scene, "edges", 300, seed=4)
    eye = np.asarray(scene.camera.eye)
    d = rays.directions.astype(np.float64)
    for a, b in ([0, 1], [1, 2], [2, 3], [3, 0]):  # equatorial edges: no ray's line crosses them
        va, vb = scene.vertices[a].astype(np.float64), scene.vertices[b].astype(np.float64)
        # The ray eye + t d meets segment va-vb when d = α (va - eye) + β (vb - eye), α, β ≥ 0.
        basis = np.stack([va - eye, vb - eye], axis=1)
        coef, *_ = np.linalg.lstsq(basis, d.T, rcond=None)
        off_plane = np.linalg.norm(basis @ coef - d.T, axis=0)
        through = (off_plane < 1e-6) & np.all(coef >= -1e-9, axis=0)
        assert not np.any(through), f"a ray passes through equatorial edge {a}-{b}"


def test_grazing_rays_meet_the_surface_nearly_tangent(oracle):
    scene = square()
    rays = raysets.rays_for(scene, "grazing", 500, seed=2)
    oracle.build(scene)
    hits = oracle.intersect(rays)
    assert np.all(hits.prim >= 0)
    sin_elev = -rays.directions[:, 2].astype(np.float64)  # arriving from +z, the side the square faces
    lo, hi = (np.sin(10.0 ** x) for x in raysets.GRAZING_LOG10_RAD)
    assert np.all((sin_elev >= lo * (1 - 1e-3)) & (sin_elev <= hi * (1 + 1e-3)))
    p = rays.origins.astype(np.float64) + hits.t.astype(np.float64)[:, None] * rays.directions
    assert np.all(np.abs(p[:, :2]) <= 1 + 1e-5) and np.all(np.abs(p[:, 2]) < 1e-5)


def test_random_rays_leave_the_surface_into_the_cosine_hemisphere(oracle):
    scene = square()
    rays = raysets.rays_for(scene, "random", 4000, seed=5)
    cos = rays.directions[:, 2].astype(np.float64)
    assert np.all(rays.origins[:, 2] > 0) and np.all(np.abs(rays.origins[:, :2]) <= 1 + 1e-6)
    assert np.all(cos > 0)
    # Cosine-weighted: E[cos θ] = 2/3 (uniform on the hemisphere would give 1/2).
    assert abs(cos.mean() - 2 / 3) < 0.02
    oracle.build(scene)
    assert not np.any(oracle.intersect(rays).prim >= 0)  # offset origins: no self-intersection


def test_unknown_kind_and_bad_count_are_errors():
    with pytest.raises(ValueError, match="expected one of vertices, edges"):
        raysets.rays_for(square(), "faces", 10)
    with pytest.raises(ValueError, match="count ≥ 1"):
        raysets.rays_for(square(), "edges", 0)


def test_ao_rays_are_short_cosine_hemisphere_rays_from_the_surface(oracle):
    scene = square()
    rays = raysets.rays_for(scene, "ao", 4000, seed=5)
    diag = np.linalg.norm(np.array([2.0, 2.0, 0.0]))
    np.testing.assert_allclose(rays.tmax, raysets.AO_TMAX_FRACTION * diag, rtol=1e-6)
    assert raysets.ao_tmax(scene) == pytest.approx(raysets.AO_TMAX_FRACTION * diag)
    cos = rays.directions[:, 2].astype(np.float64)
    assert np.all(rays.origins[:, 2] > 0) and np.all(cos > 0)
    assert abs(cos.mean() - 2 / 3) < 0.02
    # its own stream: not the random set's points
    rnd = raysets.rays_for(scene, "random", 4000, seed=5)
    assert not np.array_equal(rays.origins, rnd.origins)
    oracle.build(scene)
    assert not np.any(oracle.intersect(rays).prim >= 0)  # offset origins: no self-intersection


def test_ao_rays_are_occluded_by_a_wall_only_within_tmax(oracle):
    """A square floor with a vertical wall along its x = 0.9 edge: rays leaving floor points
    near the wall towards it hit it, while the ones as close to it as tmax allows decide on
    tmax alone, so the oracle's occlusion equals "the wall is nearer than tmax" ray by ray."""
    floor = [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)]
    wall = [(0.9, -1, 0), (0.9, 1, 0), (0.9, 1, 2), (0.9, -1, 2)]
    faces = [(0, 1, 2), (0, 2, 3), (4, 6, 5), (4, 7, 6)]
    scene = _scene(floor + wall, faces, (0.0, -3.0, 2.0))
    rays = raysets.rays_for(scene, "ao", 20000, seed=2)
    tmax = raysets.ao_tmax(scene)
    assert 0 < tmax < 0.5 and np.all(rays.tmax == np.float32(tmax))
    o, d = rays.origins.astype(np.float64), rays.directions.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_wall = np.where(d[:, 0] > 0, (0.9 - o[:, 0]) / d[:, 0], np.inf)
    y_at, z_at = o[:, 1] + t_wall * d[:, 1], o[:, 2] + t_wall * d[:, 2]
    expect = (t_wall > 0) & (t_wall < tmax) & (np.abs(y_at) < 1) & (z_at > 0) & (z_at < 2)
    # floor points in front of the wall only (those on the wall see the floor, those behind it
    # nothing), and no ray ending at the wall to within rounding
    on_floor = (o[:, 2] < 1e-3) & (o[:, 0] < 0.9 - 1e-3)
    clear = on_floor & (np.abs(t_wall - tmax) > 1e-4) & (np.abs(np.abs(y_at) - 1) > 1e-4)
    oracle.build(scene)
    got = oracle.intersect(rays).prim >= 0
    assert expect[clear].any() and (~expect[clear]).any()
    np.testing.assert_array_equal(got[clear], expect[clear])
    assert got[~on_floor & (o[:, 0] > 0.85)].any()  # wall points: the floor is within tmax below
