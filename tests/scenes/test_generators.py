"""Generators: triangle counts, determinism, SPD fidelity, Cornell box sanity."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from harness.errors import UserError
from scenes import generators

SPD = Path(__file__).resolve().parents[3] / "shared" / "spd"
MESHES = Path(__file__).resolve().parents[3] / "shared" / "meshes"  # ../shared beside the repo


def brute_force_hits(tris: np.ndarray, origins: np.ndarray, dirs: np.ndarray):
    """Closest hit per ray by float64 Möller–Trumbore over every triangle: (t (N,), prim (N,)).

    Edges count as hits (inclusive barycentric test), so rays through shared edges of a closed
    surface cannot slip between its triangles.
    """
    tris = tris.astype(np.float64)
    p0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    t_best = np.full(len(origins), np.inf)
    prim = np.full(len(origins), -1)
    for s in range(0, len(origins), 256):
        o, d = origins[s:s + 256, None, :], dirs[s:s + 256, None, :]
        pvec = np.cross(d, e2[None])
        det = np.einsum("rtk,tk->rt", pvec, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tvec = o - p0[None]
            u = np.einsum("rtk,rtk->rt", tvec, pvec) * inv
            qvec = np.cross(tvec, e1[None])
            v = np.einsum("rtk,rtk->rt", np.broadcast_to(d, qvec.shape), qvec) * inv
            t = np.einsum("rtk,tk->rt", qvec, e2) * inv
        eps = 1e-12
        ok = (det != 0) & (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (t > 1e-9)
        t = np.where(ok, t, np.inf)
        t_best[s:s + 256] = t.min(axis=1)
        prim[s:s + 256] = np.where(np.isfinite(t_best[s:s + 256]), t.argmin(axis=1), -1)
    return t_best, prim


def _random_dirs(rng, n):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# ------------------------------------------------------------------------------ counts
@pytest.mark.parametrize("gen", ["blob", "soup", "sphere"])
@pytest.mark.parametrize("triangles", [1000, 10000, 100000])
def test_generator_hits_requested_triangle_count_within_2_percent(gen, triangles):
    scene = getattr(generators, gen)(triangles=triangles)
    assert abs(scene.n_triangles - triangles) <= 0.02 * triangles


@pytest.mark.parametrize("triangles", [6, 50, 333, 2718, 31415, 250000])
def test_uv_grid_for_is_within_2_percent_over_a_wide_range(triangles):
    n_lon, n_lat = generators.uv_grid_for(triangles)
    count = 2 * n_lon * (n_lat - 1)
    assert abs(count - triangles) <= 0.02 * triangles
    v, f = generators.uv_sphere(n_lon, n_lat)
    assert len(f) == count and f.max() == len(v) - 1


@pytest.mark.parametrize("sf", [1, 2, 3, 5])
def test_tetra_has_4_to_the_sf_triangles(sf):
    assert generators.tetra(sf=sf).n_triangles == 4 ** sf


@pytest.mark.parametrize("sf", [1, 2, 4])
def test_mount_has_2_times_4_to_the_sf_triangles(sf):
    assert generators.mount(sf=sf).n_triangles == 2 * 4 ** sf


@pytest.mark.parametrize("gen, triangles, expected", [
    ("tetra", 1000, 1024), ("tetra", 3000, 4096), ("tetra", 100000, 65536), ("tetra", 2, 4),
    ("mount", 1000, 512), ("mount", 10000, 8192), ("mount", 100000, 131072),
])
def test_triangles_picks_the_nearest_size_factor(gen, triangles, expected):
    assert getattr(generators, gen)(triangles=triangles).n_triangles == expected


def test_size_factor_and_triangles_together_are_rejected():
    with pytest.raises(UserError, match=r"tetra: give sf or triangles, not both"):
        generators.tetra(sf=3, triangles=100)
    with pytest.raises(UserError, match=r"mount: sf=0 must be an integer in 1\.\.10"):
        generators.mount(sf=0)


def test_too_few_triangles_is_a_user_error():
    with pytest.raises(UserError, match=r"blob: triangles=2 is too small \(minimum 6\)"):
        generators.blob(triangles=2)
    with pytest.raises(UserError, match=r"soup: triangles must be an integer"):
        generators.soup(triangles=10.5)


@pytest.mark.skipif(not (SPD / "tetra6.nff.gz").exists(), reason="../shared/spd absent")
def test_tetra_sf6_is_spd_tetra6_triangle_for_triangle():
    from scenes import loaders

    def key(scene):
        corners = np.round(scene.triangles().astype(np.float64) * 64).astype(int).tolist()
        return sorted(tuple(sorted(map(tuple, t))) for t in corners)

    ours = generators.tetra(sf=6)
    spd = loaders.load_mesh(SPD / "tetra6.nff.gz")
    assert key(ours) == key(spd)
    np.testing.assert_allclose(ours.camera.eye, spd.camera.eye)
    np.testing.assert_allclose(ours.lights[0].intensity, spd.lights[0].intensity)


# ------------------------------------------------------------------------- determinism
@pytest.mark.parametrize("gen, kw", [("blob", {"triangles": 2000}), ("soup", {"triangles": 2000}),
                                     ("mount", {"sf": 4})])
def test_same_seed_same_scene_different_seed_different_scene(gen, kw):
    fn = getattr(generators, gen)
    a, b, c = fn(seed=1, **kw), fn(seed=1, **kw), fn(seed=2, **kw)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert a.faces.shape == c.faces.shape
    assert not np.array_equal(a.vertices, c.vertices)


@pytest.mark.parametrize("gen", ["cornell", "blob", "tetra", "mount", "sphere"])
def test_generated_meshes_have_no_degenerate_triangles(gen):
    assert getattr(generators, gen)().degenerate_count() == 0


def test_blob_stays_within_its_displacement_amplitude():
    scene = generators.blob(triangles=5000, amplitude=0.3, seed=7)
    r = np.linalg.norm(scene.vertices.astype(np.float64), axis=1)
    assert r.min() >= 0.7 - 1e-6 and r.max() <= 1.3 + 1e-6
    assert r.max() - r.min() > 0.1, "the displacement is visible"


def test_soup_rays_through_the_box_mostly_hit():
    scene = generators.soup(triangles=1000, seed=3)
    rng = np.random.default_rng(12345)
    n = 400
    origins = np.column_stack([rng.uniform(-0.9, 0.9, n), rng.uniform(-0.9, 0.9, n), np.full(n, -3.0)])
    dirs = np.tile([0.0, 0.0, 1.0], (n, 1))
    t, prim = brute_force_hits(scene.triangles(), origins, dirs)
    frac = np.mean(prim >= 0)
    # depth 2 -> about 1 - exp(-2) = 0.86 of the rays through the box hit something
    assert 0.7 < frac < 0.97


def test_soup_camera_rays_mostly_hit():
    scene = generators.soup(triangles=1000, seed=4, width=24, height=24)
    cam = scene.camera
    right, up, fwd = cam.basis()
    half = np.tan(np.radians(cam.fov_deg) / 2)
    px = ((np.arange(24) + 0.5) / 24 * 2 - 1) * half
    gx, gy = np.meshgrid(px, -px)
    dirs = fwd + gx.reshape(-1, 1) * right + gy.reshape(-1, 1) * up
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    _, prim = brute_force_hits(scene.triangles(), np.tile(cam.eye, (len(dirs), 1)), dirs)
    assert np.mean(prim >= 0) > 0.6


def test_every_generator_builds_a_complete_scene():
    for name in ("cornell", "blob", "tetra", "mount", "soup", "sphere"):
        scene = getattr(generators, name)(width=64, height=32)
        assert scene.n_triangles > 0 and len(scene.lights) >= 1
        assert (scene.camera.width, scene.camera.height) == (64, 32)
        # the camera sees the scene: the centre of the bounds is in front of the eye
        lo, hi = scene.bounds()
        _, _, fwd = scene.camera.basis()
        assert np.dot(0.5 * (lo + hi) - scene.camera.eye, fwd) > 0


# -------------------------------------------------------------------------- Cornell box
def test_cornell_box_geometry_matches_the_classic_box():
    scene = generators.cornell()
    assert scene.n_triangles == 30
    lo, hi = scene.bounds()
    np.testing.assert_allclose(lo, [0, 0, 0])
    np.testing.assert_allclose(hi, [556.0, 548.8, 559.2], rtol=1e-6)
    (light,) = scene.lights
    assert lo[1] < light.position[1] < hi[1] and hi[1] - light.position[1] < 2.0


def test_cornell_box_red_wall_left_green_wall_right_as_seen_from_camera():
    scene = generators.cornell()
    right, _, _ = scene.camera.basis()
    centroids = scene.triangles().astype(np.float64).mean(axis=1)
    side = (centroids - scene.camera.eye) @ right
    red = np.all(np.isclose(scene.albedo, generators.CORNELL_RED), axis=1)
    green = np.all(np.isclose(scene.albedo, generators.CORNELL_GREEN), axis=1)
    assert red.sum() == 2 and green.sum() == 2
    assert np.all(side[red] < 0) and np.all(side[green] > 0)


def test_cornell_box_walls_are_closed_except_the_open_front():
    scene = generators.cornell()
    rng = np.random.default_rng(12345)
    n = 1500
    # Random points inside the box; one inside a block hits the block's own walls, also fine.
    origins = rng.uniform([5, 5, 5], [545, 540, 550], size=(n, 3))
    dirs = _random_dirs(rng, n)
    t, prim = brute_force_hits(scene.triangles(), origins, dirs)
    miss = prim < 0
    assert miss.any(), "some rays leave through the open front"
    # Every miss must leave through the front opening (z = 0), not through a gap in the walls:
    # the ray's exit from the box's bounding box is on the z = 0 face.
    lo, hi = scene.bounds()
    o, d = origins[miss], dirs[miss]
    with np.errstate(divide="ignore"):
        t_exit = np.min(np.where(d > 0, (hi - o) / d, np.where(d < 0, (lo - o) / d, np.inf)), axis=1)
    exit_point = o + t_exit[:, None] * d
    assert np.all(d[:, 2] < 0)
    np.testing.assert_allclose(exit_point[:, 2], 0.0, atol=1e-6)
    # and every ray heading into the back half hits something
    assert not np.any(miss & (dirs[:, 2] > 0))


def test_cornell_box_is_lit_and_the_camera_looks_in_through_the_front():
    scene = generators.cornell()
    cam = scene.camera
    assert cam.eye[2] < 0 and cam.look_at[2] >= 0
    # Rays from the eye through the image centre region hit the back wall or the blocks, not nothing.
    rng = np.random.default_rng(5)
    right, up, fwd = cam.basis()
    offs = rng.uniform(-0.25, 0.25, size=(200, 2))
    dirs = fwd + offs[:, :1] * right + offs[:, 1:] * up
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    _, prim = brute_force_hits(scene.triangles(), np.tile(cam.eye, (200, 1)), dirs)
    assert np.all(prim >= 0)


@pytest.mark.skipif(not (MESHES / "cornell_box.obj").exists(), reason="../shared/meshes absent")
def test_cornell_matches_cornell_box_obj_minus_light_quad_and_block_footprints():
    from scenes import loaders

    def tri_set(scene):
        return {tuple(sorted(map(tuple, t))) for t in np.round(scene.triangles().astype(np.float64), 3).tolist()}

    ours, real = tri_set(generators.cornell()), tri_set(loaders.load_mesh(MESHES / "cornell_box.obj"))
    assert ours <= real
    extra = real - ours  # the light quad (y = 548) and the two block footprints on the floor (y = 0)
    assert len(extra) == 6
    assert all(len({p[1] for p in t}) == 1 and t[0][1] in (0.0, 548.0) for t in extra)
