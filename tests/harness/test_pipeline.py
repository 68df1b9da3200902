"""The shared shading pipeline against hand-computed answers, and ``raybench render`` end to end.

Radiance model (harness/pipeline.py): L = albedo·ambient + Σ albedo/π · I · max(0, cos θ)/r² · V.
The oracle serves as the renderer: it is exact, so any difference is the pipeline's.
"""
from __future__ import annotations

import numpy as np
import pytest

from harness import pipeline
from renderers.oracle import Oracle
from scenes.model import Camera, PointLight, Scene

ALBEDO = np.array([0.5, 0.25, 1.0])
AMBIENT = np.array([0.1, 0.1, 0.1])
INTENSITY = np.array([10.0, 20.0, 30.0])
# A big triangle in the z = 0 plane facing +z, a one-pixel camera at z = 5 looking down -z: the
# pixel's ray hits the origin at t = 5. The light at (0, 3, 4) is 5 away: cos θ = 4/5, r² = 25.
FLOOR = [(-10, -10, 0), (10, -10, 0), (0, 10, 0)]
CAM1 = Camera(eye=(0, 0, 5), look_at=(0, 0, 0), up=(0, 1, 0), fov_deg=30, width=1, height=1)


def _scene(extra_tris=(), light=(0.0, 3.0, 4.0)):
    verts = np.array(FLOOR + [p for tri in extra_tris for p in tri], np.float32)
    faces = np.arange(len(verts), dtype=np.int32).reshape(-1, 3)
    return Scene("hand", verts, faces, ALBEDO, CAM1, (PointLight(light, INTENSITY),), AMBIENT)


def _render(scene, offset="scale-aware"):
    r = Oracle()
    r.build(scene)
    return pipeline.render(scene, r, offset=offset)


def test_hand_computed_pixel():
    out = _render(_scene())
    assert out.hits.prim[0] == 0 and out.hits.t[0] == 5.0
    expected = ALBEDO * AMBIENT + ALBEDO / np.pi * INTENSITY * (4 / 5) / 25
    # Shading terms come from the surface point, not the offset shadow-ray origin: exact.
    np.testing.assert_allclose(out.image[0, 0], expected, rtol=1e-6)
    assert out.image.shape == (1, 1, 3) and out.image.dtype == np.float32
    assert len(out.shadows) == 1 and not out.occluded[0]
    np.testing.assert_allclose(out.shadows.cos_theta[0], 0.8, rtol=1e-5)
    np.testing.assert_allclose(out.shadows.dist2[0], 25.0, rtol=1e-5)


def test_blocker_leaves_the_pixel_ambient_only():
    # A small triangle halfway between the hit point (origin) and the light (0, 3, 4).
    blocker = [(-0.5, 1.0, 2.0), (0.5, 1.0, 2.0), (0.0, 2.0, 2.0)]
    out = _render(_scene(extra_tris=[blocker]))
    assert out.hits.prim[0] == 0 and out.occluded[0]
    np.testing.assert_allclose(out.image[0, 0], ALBEDO * AMBIENT, rtol=1e-6)


def test_light_behind_the_surface_gives_ambient_only_and_no_shadow_ray():
    out = _render(_scene(light=(0.0, 3.0, -4.0)))
    assert len(out.shadows) == 0
    np.testing.assert_allclose(out.image[0, 0], ALBEDO * AMBIENT, rtol=1e-6)


def test_a_miss_is_black():
    scene = _scene().replace(camera=Camera(eye=(0, 0, 5), look_at=(0, 0, 10), width=1, height=1))
    out = _render(scene)
    assert out.hits.prim[0] == -1 and np.all(out.image == 0)


@pytest.mark.parametrize("scale", [1e5, 1e-6])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_scale_aware_offset_moves_points_off_the_surface(scale, sign):
    p = np.array([[scale, -scale, sign * scale], [0.0, scale, sign * scale]], np.float32)
    n = np.array([[0, 0, sign], [0, 0, sign]], np.float32)
    q = pipeline.offset_origins(p, n)
    assert q.dtype == np.float32
    moved = (q[:, 2] - p[:, 2]) * sign
    assert np.all(moved > 0), f"offset did not leave the surface at scale {scale}: {q[:, 2]} vs {p[:, 2]}"
    np.testing.assert_array_equal(q[:, :2], p[:, :2])  # only along the normal
    # Small: a few hundred ULPs far out, 1/65536 near the origin.
    assert np.all(moved <= max(1e-3 * scale, 2.0 / 65536))


def test_fixed_epsilon_is_absorbed_at_large_scale_but_scale_aware_is_not():
    p = np.array([[1e5, 1e5, 1e5]], np.float32)
    n = np.array([[0, 0, 1]], np.float32)
    assert pipeline.offset_origins(p, n, "epsilon")[0, 2] == p[0, 2]  # 1e5 + 1e-4 rounds back to 1e5
    assert pipeline.offset_origins(p, n)[0, 2] > p[0, 2]
    with pytest.raises(ValueError, match="offset method: expected one of"):
        pipeline.offset_origins(p, n, "bogus")


def test_shadow_rays_do_not_self_shadow_far_from_the_origin():
    """At 1e5 the fixed epsilon leaves the shadow ray on its own surface (acne); scale-aware does not."""
    s = 1e5
    verts = np.array([(s - 100, s - 100, s), (s + 100, s - 100, s), (s, s + 100, s)], np.float32)
    cam = Camera(eye=(s, s, s + 50), look_at=(s, s, s), width=1, height=1)
    scene = Scene("far", verts, np.array([[0, 1, 2]], np.int32), ALBEDO, cam,
                  (PointLight((s, s + 30, s + 40), INTENSITY),), AMBIENT)
    assert not _render(scene).occluded[0]
    assert _render(scene, offset="epsilon").occluded[0]


def test_primary_rays_centre_pixel_looks_along_the_view_direction():
    cam = Camera(eye=(1.0, 2.0, 3.0), look_at=(4.0, -1.0, 7.0), up=(0, 1, 0), fov_deg=50, width=5, height=3)
    rays = pipeline.primary_rays(cam)
    assert len(rays) == 15
    view = (cam.look_at - cam.eye) / np.linalg.norm(cam.look_at - cam.eye)
    np.testing.assert_allclose(rays.directions[1 * 5 + 2], view, atol=1e-7)
    np.testing.assert_allclose(np.linalg.norm(rays.directions, axis=1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(rays.origins, np.broadcast_to(cam.eye.astype(np.float32), (15, 3)))
    assert np.all(rays.tmin == 0) and np.all(np.isinf(rays.tmax))
    # Row-major from the top-left pixel: pixel 0 is left of and above the view direction.
    right, up, _ = cam.basis()
    assert rays.directions[0] @ right < 0 and rays.directions[0] @ up > 0
    assert rays.directions[14] @ right > 0 and rays.directions[14] @ up < 0


def test_primary_rays_span_the_vertical_field_of_view():
    cam = Camera(eye=(0, 0, 0), look_at=(0, 0, -1), fov_deg=90, width=1, height=2)
    d = pipeline.primary_rays(cam).directions
    # Pixel centres at ±tan(45°)/2 of the image half-height: angle atan(0.5) above and below.
    np.testing.assert_allclose(np.degrees(np.arctan2(d[:, 1], -d[:, 2])), [np.degrees(np.arctan(0.5)),
                                                                          -np.degrees(np.arctan(0.5))], atol=1e-5)


@pytest.mark.parametrize("width, height", [(9, 9), (513, 513), (7, 4)])
def test_primary_rays_with_centres_span_put_the_outer_rows_at_half_the_fov(width, height):
    # NFF's angle: from the centre of the top pixel row to the centre of the bottom one.
    cam = Camera(eye=(0, 0, 0), look_at=(0, 0, -1), fov_deg=50, width=width, height=height,
                 fov_spans="centres")
    d = pipeline.primary_rays(cam).directions.astype(np.float64).reshape(height, width, 3)
    elevation = np.degrees(np.arctan2(d[..., 1], -d[..., 2]))
    np.testing.assert_allclose(elevation[0], 25.0, atol=1e-5)
    np.testing.assert_allclose(elevation[-1], -25.0, atol=1e-5)
    # Square pixels: the column pitch on the image plane equals the row pitch.
    x = d[..., 0] / -d[..., 2]
    y = d[..., 1] / -d[..., 2]
    pitch = 2 * np.tan(np.radians(25.0)) / (height - 1)
    col, row = np.meshgrid(np.arange(width), np.arange(height))
    np.testing.assert_allclose(x, (col - (width - 1) / 2) * pitch, atol=1e-6)
    np.testing.assert_allclose(y, ((height - 1) / 2 - row) * pitch, atol=1e-6)


def test_primary_rays_with_centres_span_and_one_row_span_the_columns():
    cam = Camera(eye=(0, 0, 0), look_at=(0, 0, -1), fov_deg=90, width=3, height=1, fov_spans="centres")
    d = pipeline.primary_rays(cam).directions
    np.testing.assert_allclose(np.degrees(np.arctan2(d[:, 0], -d[:, 2])), [-45.0, 0.0, 45.0], atol=1e-5)
    one = pipeline.primary_rays(cam.with_resolution(1, 1)).directions
    np.testing.assert_allclose(one, [[0.0, 0.0, -1.0]], atol=1e-7)


def test_primary_rays_start_on_the_near_plane():
    cam = Camera(eye=(1, 2, 3), look_at=(1, 2, 0), fov_deg=80, width=6, height=4, near=2.5)
    rays = pipeline.primary_rays(cam)
    # The near plane is z = 3 - 2.5, perpendicular to the view direction, not a sphere around the eye.
    start = rays.origins.astype(np.float64) + rays.tmin[:, None] * rays.directions.astype(np.float64)
    np.testing.assert_allclose(start[:, 2], 0.5, atol=1e-6)
    assert rays.tmin.min() >= 2.5 and rays.tmin.max() > 2.5 * 1.2


def test_camera_rejects_an_unknown_fov_span_and_a_negative_near():
    with pytest.raises(ValueError, match=r"Camera.fov_spans: expected one of edges, centres, got 'corners'"):
        Camera(eye=(0, 0, 1), look_at=(0, 0, 0), fov_spans="corners")
    with pytest.raises(ValueError, match=r"Camera.near: expected a finite distance >= 0, got -1"):
        Camera(eye=(0, 0, 1), look_at=(0, 0, 0), near=-1)


def test_save_image_writes_srgb_png_and_linear_npy(tmp_path):
    img = np.zeros((2, 3, 3), np.float32)
    img[0, 0] = 1.0
    img[1, 2] = 0.5
    png, npy = pipeline.save_image(tmp_path / "sub" / "x.png", img)
    from PIL import Image

    px = np.asarray(Image.open(png))
    assert px.shape == (2, 3, 3) and px[0, 0, 0] == 255 and px[1, 2, 0] == 188  # sRGB(0.5) = 187.5 -> 188
    np.testing.assert_array_equal(np.load(npy), img)


def test_render_command_writes_the_cornell_box(tmp_path, capsys):
    pytest.importorskip("scenes.library", reason="scenes.library (the Cornell generator) is not written yet")
    from harness import cli

    out = tmp_path / "cornell.png"
    rc = cli.main(["render", "--scene", "cornell", "--renderer", "oracle", "-o", str(out),
                   "--width", "64", "--height", "48"])
    assert rc == 0, capsys.readouterr().err
    assert out.exists() and out.with_suffix(".npy").exists()
    img = np.load(out.with_suffix(".npy"))
    assert img.shape == (48, 64, 3) and np.isfinite(img).all()
    assert (img.sum(axis=2) > 0).mean() > 0.5  # the box fills most of the frame
    assert "cornell" in capsys.readouterr().out


def test_render_command_reports_an_unknown_renderer_on_one_line(tmp_path, capsys):
    pytest.importorskip("scenes.library", reason="scenes.library is not written yet")
    from harness import cli

    rc = cli.main(["render", "--scene", "cornell", "--renderer", "kd-gpu", "-o", str(tmp_path / "x.png")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "renderer 'kd-gpu' is not registered (known: " in err
