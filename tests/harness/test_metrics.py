"""Tests for harness/analyze/metrics.py: hand-built Hits with known mismatch fractions, known images."""
from __future__ import annotations

import math

import numpy as np
import pytest

from harness.analyze import metrics
from harness.contract import Hits, RayBatch
from scenes.model import Camera, Scene


def _quad_scene() -> Scene:
    # Two triangles forming the unit square in z = 0; they share the diagonal (0,0)-(1,1).
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    f = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    return Scene("quad", v, f, np.full(3, 0.5, np.float32), Camera([0.5, 0.5, 2], [0.5, 0.5, 0]))


def _rays(xy: list[tuple[float, float]]) -> RayBatch:
    o = np.array([[x, y, 1.0] for x, y in xy], np.float32)
    return RayBatch.make(o, np.tile(np.array([0, 0, -1], np.float32), (len(xy), 1)))


def _hits(t, prim) -> Hits:
    t = np.asarray(t, np.float32)
    prim = np.asarray(prim, np.int32)
    z = np.zeros(len(t), np.float32)
    return Hits(t, prim, z, z.copy())


def test_identical_hits_agree_exactly():
    scene = _quad_scene()
    rays = _rays([(0.7, 0.2), (0.2, 0.7), (2.0, 2.0)])
    ref = _hits([1.0, 1.0, np.inf], [0, 1, -1])
    m = metrics.ray_agreement(scene, rays, ref, ref)
    assert m["n_rays"] == 3
    for key in ("hit_mismatch", "false_miss", "false_hit", "false_miss_edge", "prim_mismatch", "prim_tie",
                "t_rel_p50", "t_rel_p99", "t_rel_max"):
        assert m[key] == 0.0, key
    assert m["nan_count"] == 0
    assert set(metrics.RAY_KEYS) == set(m)


def test_known_mismatch_fractions():
    scene = _quad_scene()
    # ray 0: interior of tri 0, test misses it (false miss, not near an edge)
    # ray 1: exactly on the shared diagonal, test misses it (false miss at an edge)
    # ray 2: ref misses, test hits (false hit)
    # ray 3: both hit, different prim, same t (tie on the shared edge)
    # ray 4: both hit, different prim, different t (a real mismatch)
    # ray 5..7: both hit the same prim; t off by 0, 1e-3 and 1e-1 relative
    rays = _rays([(0.8, 0.1), (0.5, 0.5), (3.0, 3.0), (0.3, 0.3), (0.2, 0.8), (0.9, 0.2), (0.9, 0.3), (0.9, 0.4)])
    ref = _hits([1, 1, np.inf, 1, 1, 1, 1, 1], [0, 0, -1, 0, 1, 0, 0, 0])
    test = _hits([np.inf, np.inf, 2, 1, 1.5, 1, 1.001, 1.1], [-1, -1, 0, 1, 0, 0, 0, 0])
    m = metrics.ray_agreement(scene, rays, ref, test)
    assert m["false_miss"] == pytest.approx(2 / 8)
    assert m["false_hit"] == pytest.approx(1 / 8)
    assert m["hit_mismatch"] == pytest.approx(3 / 8)
    assert m["false_miss_edge"] == pytest.approx(1 / 8)
    # 5 rays are hit by both: 1 tie, 1 mismatch
    assert m["prim_tie"] == pytest.approx(1 / 5)
    assert m["prim_mismatch"] == pytest.approx(1 / 5)
    assert m["t_rel_max"] == pytest.approx(0.5)
    # ray 4 went through tri 1 to a farther triangle: a leak like the two false misses
    assert m["leak"] == pytest.approx(3 / 8)
    assert m["closest_mismatch"] == pytest.approx(4 / 8)
    # relative errors among both-hit: [0, 0.5, 0, 1e-3, 0.1] -> median 1e-3 (float32 t)
    assert m["t_rel_p50"] == pytest.approx(1e-3, rel=1e-3)
    assert m["nan_count"] == 0


def test_leak_is_a_hit_behind_the_surface_not_one_in_front():
    """A wrong triangle farther along is a leak (the ray went through the reference's surface,
    as through a crack of a closed mesh); one in front is wrong but no leak; a tie is neither."""
    scene = _quad_scene()
    rays = _rays([(0.2, 0.8), (0.2, 0.8), (0.3, 0.3), (0.9, 0.2)])
    ref = _hits([1, 1, 1, 1], [1, 1, 0, 0])
    test = _hits([1.5, 0.5, 1, 1], [0, 0, 1, 0])
    m = metrics.ray_agreement(scene, rays, ref, test)
    assert m["false_miss"] == 0.0
    assert m["leak"] == pytest.approx(1 / 4)
    assert m["closest_mismatch"] == pytest.approx(2 / 4)
    assert m["prim_tie"] == pytest.approx(1 / 4)


def test_nan_outputs_are_counted_and_not_hits():
    scene = _quad_scene()
    rays = _rays([(0.8, 0.1), (0.8, 0.1), (3.0, 3.0)])
    ref = _hits([1, 1, np.inf], [0, 0, -1])
    t = np.array([np.nan, 1.0, np.inf], np.float32)
    u = np.array([0.0, np.nan, 0.0], np.float32)
    test = Hits(t, np.array([0, 0, -1], np.int32), u, np.zeros(3, np.float32))
    m = metrics.ray_agreement(scene, rays, ref, test)
    assert m["nan_count"] == 2
    assert m["false_miss"] == pytest.approx(2 / 3)  # a NaN hit is no usable hit


def test_inf_t_on_a_reported_hit_is_counted():
    scene = _quad_scene()
    rays = _rays([(0.8, 0.1)])
    m = metrics.ray_agreement(scene, rays, _hits([1], [0]), _hits([np.inf], [0]))
    assert m["nan_count"] == 1


def test_zero_reference_t_gives_zero_or_inf_relative_error():
    scene = _quad_scene()
    rays = _rays([(0.8, 0.1), (0.9, 0.1)])
    m = metrics.ray_agreement(scene, rays, _hits([0, 0], [0, 0]), _hits([0, 1e-3], [0, 0]))
    assert m["t_rel_p50"] == 0.0  # 0/0: both exactly at the origin
    assert m["t_rel_max"] == math.inf


def test_no_common_hits_gives_nan_percentiles():
    scene = _quad_scene()
    rays = _rays([(3.0, 3.0)])
    m = metrics.ray_agreement(scene, rays, Hits.misses(1), Hits.misses(1))
    assert math.isnan(m["t_rel_p50"]) and math.isnan(m["prim_tie"])
    assert m["hit_mismatch"] == 0.0


def test_length_mismatch_raises():
    scene = _quad_scene()
    with pytest.raises(ValueError, match="2 rays"):
        metrics.ray_agreement(scene, _rays([(0, 0), (1, 1)]), Hits.misses(2), Hits.misses(3))


def test_occlusion_agreement_fractions():
    ref = np.array([True, True, False, False, True])
    occ = np.array([True, False, True, False, True])
    m = metrics.occlusion_agreement(ref, occ)
    assert m == {"occ_mismatch": pytest.approx(2 / 5), "occ_false_block": pytest.approx(1 / 5),
                 "occ_false_pass": pytest.approx(1 / 5)}
    assert math.isnan(metrics.occlusion_agreement(np.zeros(0, bool), np.zeros(0, bool))["occ_mismatch"])


def test_identical_images_give_infinite_psnr_and_zero_flip():
    rng = np.random.default_rng(12345)
    img = rng.random((32, 48, 3)).astype(np.float32)
    m, fmap = metrics.image_agreement(img, img.copy())
    assert m["psnr"] == math.inf
    assert m["flip_mean"] == 0.0 and m["flip_q3"] == 0.0 and m["max_abs_err"] == 0.0
    assert fmap.shape == (32, 48) and fmap.dtype == np.float32
    assert set(m) == set(metrics.IMAGE_KEYS)


def test_known_perturbation_gives_expected_psnr():
    # Constant display value 0.5 vs 0.6 (sRGB) everywhere: MSE = 0.01 -> PSNR = 20 dB.
    def srgb_to_linear(s):
        return ((s + 0.055) / 1.055) ** 2.4

    a = np.full((16, 16, 3), srgb_to_linear(0.5), np.float32)
    b = np.full((16, 16, 3), srgb_to_linear(0.6), np.float32)
    m, fmap = metrics.image_agreement(a, b)
    assert m["psnr"] == pytest.approx(20.0, abs=1e-3)
    assert m["max_abs_err"] == pytest.approx(srgb_to_linear(0.6) - srgb_to_linear(0.5), rel=1e-5)
    assert 0.0 < m["flip_mean"] <= 1.0
    assert m["flip_q1"] <= m["flip_median"] <= m["flip_q3"]


def test_local_error_shows_in_flip_map_where_it_is():
    rng = np.random.default_rng(7)
    a = rng.random((40, 40, 3)).astype(np.float32) * 0.5
    b = a.copy()
    b[5:10, 5:10] = 1.0
    _, fmap = metrics.image_agreement(a, b)
    assert fmap[5:10, 5:10].mean() > 10 * fmap[25:, 25:].mean()


def test_image_shape_mismatch_raises():
    with pytest.raises(ValueError, match="same shape|one shape"):
        metrics.image_agreement(np.zeros((4, 4, 3)), np.zeros((4, 5, 3)))


def test_save_flip_map_writes_magma_png(tmp_path):
    from PIL import Image

    fmap = np.linspace(0, 1, 64, dtype=np.float32).reshape(8, 8)
    path = metrics.save_flip_map(tmp_path / "sub" / "flip.png", fmap)
    img = np.asarray(Image.open(path))
    assert img.shape == (8, 8, 3) and img.dtype == np.uint8
    # magma: black-ish at 0, light yellow at 1
    assert img[0, 0].sum() < 60 and img[-1, -1].sum() > 600


def test_different_prim_at_a_shared_vertex_is_a_tie_even_with_t_noise():
    # Ray straight down at vertex (0, 0) shared by both triangles; the test reports the other
    # triangle with a 1e-3 relative t error (ill-conditioned needle-like t): still a tie, and the
    # t error still shows in t_rel_max.
    scene = _quad_scene()
    rays = _rays([(0.0, 0.0), (0.2, 0.8)])
    ref = _hits([1.0, 1.0], [0, 1])
    test = _hits([1.001, 1.001], [1, 0])  # ray 1: (0.2, 0.8) is not on triangle 0 -> mismatch
    m = metrics.ray_agreement(scene, rays, ref, test)
    assert m["prim_tie"] == pytest.approx(0.5)
    assert m["prim_mismatch"] == pytest.approx(0.5)
    assert m["t_rel_max"] == pytest.approx(1e-3, rel=1e-3)
