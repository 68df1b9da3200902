"""Independent check of raybench's shading model: Mitsuba 3 renders the same scene with its own
integrator, and raybench's shared pipeline image must agree with it away from edges.

This proves the pipeline's images are physically right, not only self-consistent: a wrong
cosine, a missing 1/pi, a mirrored camera or an inverse-square slip would all show here.

How the Mitsuba scene mirrors raybench's model
- Geometry: the scene's triangles, split by albedo into one ``mi.Mesh`` per distinct colour
  (per-triangle albedo), each with a ``twosided`` ``diffuse`` BSDF — raybench shades with
  two-sided geometric normals, Mitsuba's diffuse alone is black from behind. No vertex normals,
  so Mitsuba also shades flat.
- Light: each ``PointLight`` becomes a ``point`` emitter with the same RGB intensity (radiant
  intensity, irradiance I cos / r^2), the same as the pipeline's albedo/pi * I * cos / r^2.
- Ambient: Mitsuba has none, so the raybench scene is rendered with ``ambient = 0``.
- Camera: ``perspective`` with the vertical fov (``fov_axis="y"``), ``look_at`` from eye, target
  and up, ``hdrfilm`` of the same size with a ``box`` filter, ``independent`` sampler.
- Integrator: ``direct`` with one emitter sample and no BSDF samples (a point light cannot be
  hit by BSDF sampling), i.e. exactly depth 2: primary + shadow ray, like the paper.
- raybench's side is rendered with the ``oracle`` (float64 hits), so intersection error plays no
  part: the comparison is about shading only.

Why an edge mask, and which one
Mitsuba integrates each pixel's footprint (box filter, ``SPP`` jittered samples); raybench samples
the pixel centre. The two differ legitimately wherever the radiance is discontinuous inside a
pixel, so those pixels are masked (then dilated by one pixel): a neighbouring pixel (8-
neighbourhood) that is a hit where this one misses, hits a triangle that shares no vertex with
this one's (a silhouette or occlusion boundary), has another albedo, has another set of lights
visible (a shadow edge), or whose triangle's normal differs by more than ``CREASE_DEG`` (a crease;
flat-shaded smooth meshes change normal by a few degrees between facets, which box filtering
averages but does not change much — measured, see thresholds). Triangles smaller than a pixel
mean neighbouring pixels often hit triangles that share no vertex on one smooth surface: such a
neighbour counts as a silhouette only when its hit point is more than two pixel footprints off
this pixel's triangle plane.

Metrics and thresholds (measured, then given margin)
- On the unmasked lit pixels (pixels black in both images, background and full shadow, are
  left out: they agree trivially and would dilute the figures): mean FLIP (``flip_evaluator``,
  LDR, via ``harness.analyze.metrics``; the FLIP map is computed on the whole image, so its spatial
  filter spreads edge errors a pixel or two, which is why the mask is dilated twice) and PSNR
  of the clamped sRGB images. Thresholds (``THRESHOLDS``) are the measured values with a margin
  of about 2x in FLIP and 6-8 dB in PSNR, so Monte Carlo noise at ``SPP`` and sub-pixel shading
  gradients pass, while a real model error fails by far (checked by
  ``test_comparison_detects_a_wrong_shading_model``: a missing 1/pi, a mirrored image).
- A failing comparison writes both images, the FLIP map and the mask to the test's tmp folder
  and prints their paths.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from renderers import _llvm

SPP = 64
RES = 256
CREASE_DEG = 20.0
DILATE = 2
MESHES = Path(__file__).resolve().parents[3] / "shared" / "meshes"

# scene -> (max mean FLIP, min PSNR dB, min fraction of the lit pixels kept) on unmasked lit pixels.
# Measured at RES=256, SPP=64, DILATE=2 (mitsuba 3.9.1 llvm_ad_rgb, oracle): cornell FLIP 0.0091,
# PSNR 58.1 dB, 79 % kept; bunny FLIP 0.0198, PSNR 40.4 dB, 35 % kept (flat-shaded facets smaller
# than a pixel: centre sample vs footprint average gives a fine speckle, the bunny's floor).
THRESHOLDS = {"cornell": (0.02, 50.0, 0.70), "bunny": (0.04, 34.0, 0.25)}

LLVM = _llvm.find_libllvm()
pytestmark = pytest.mark.skipif(LLVM.path is None, reason=f"mitsuba llvm: {LLVM.reason} — {LLVM.fix}")


# ----------------------------------------------------------------------------- helpers


def mitsuba_render(scene, spp: int = SPP, variant: str = "llvm_ad_rgb", seed: int = 0) -> np.ndarray:
    """(H, W, 3) float32 linear radiance of ``scene`` rendered by Mitsuba's ``direct`` integrator."""
    from renderers.mitsuba import import_mitsuba

    dr, mi = import_mitsuba(variant)
    keys, group = np.unique(scene.albedo, axis=0, return_inverse=True)
    group = group.reshape(-1)
    d = {"type": "scene",
         "integrator": {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}}
    for k, albedo in enumerate(keys):
        faces = scene.faces[group == k]
        used, inv = np.unique(faces.reshape(-1), return_inverse=True)
        props = mi.Properties()
        props["bsdf"] = mi.load_dict({"type": "twosided", "bsdf": {
            "type": "diffuse", "reflectance": {"type": "rgb", "value": [float(x) for x in albedo]}}})
        mesh = mi.Mesh(f"albedo{k}", len(used), len(faces), props)
        params = mi.traverse(mesh)
        params["vertex_positions"] = mi.Float(np.ascontiguousarray(scene.vertices[used], np.float32).reshape(-1))
        params["faces"] = mi.UInt32(inv.astype(np.uint32))
        params.update()
        d[f"mesh{k}"] = mesh
    for i, light in enumerate(scene.lights):
        d[f"light{i}"] = {"type": "point", "position": [float(x) for x in light.position],
                          "intensity": {"type": "rgb", "value": [float(x) for x in light.intensity]}}
    cam = scene.camera
    lo, hi = scene.bounds()
    reach = float(np.linalg.norm(cam.eye - lo) + np.linalg.norm(hi - lo)) + 1.0
    d["sensor"] = {
        "type": "perspective", "fov": cam.fov_deg, "fov_axis": "y",
        "near_clip": reach * 1e-6, "far_clip": reach * 10.0,
        "to_world": mi.ScalarTransform4f().look_at(origin=[float(x) for x in cam.eye],
                                                   target=[float(x) for x in cam.look_at],
                                                   up=[float(x) for x in cam.up]),
        "sampler": {"type": "independent", "sample_count": spp, "seed": seed},
        "film": {"type": "hdrfilm", "width": cam.width, "height": cam.height,
                 "rfilter": {"type": "box"}, "pixel_format": "rgb"},
    }
    img = mi.render(mi.load_dict(d), spp=spp, seed=seed)
    return np.asarray(img, np.float32).reshape(cam.height, cam.width, 3)


def _neighbours(a: np.ndarray, fill):
    """The 8 shifted copies of (H, W, ...) array ``a`` (out-of-image neighbours are ``fill``)."""
    h, w = a.shape[:2]
    pad = np.full((h + 2, w + 2) + a.shape[2:], fill, a.dtype)
    pad[1:-1, 1:-1] = a
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy or dx:
                yield pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]


def edge_mask(scene, result, crease_deg: float = CREASE_DEG) -> np.ndarray:
    """(H, W) bool: pixels whose footprint may hold a radiance discontinuity (see module doc)."""
    from harness.pipeline import geometric_normals

    h, w = scene.camera.height, scene.camera.width
    prim = result.hits.prim.reshape(h, w)
    hit = prim >= 0
    safe = np.where(hit, prim, 0)
    faces = scene.faces[safe]                               # (H, W, 3)
    albedo = np.where(hit[..., None], scene.albedo[safe], -1.0)
    normal = np.where(hit[..., None], geometric_normals(scene, safe.reshape(-1)).reshape(h, w, 3), 0.0)
    r = result.primary
    t = np.where(hit.reshape(-1), result.hits.t, 0.0).astype(np.float64)
    point = (r.origins.astype(np.float64) + t[:, None] * r.directions).reshape(h, w, 3)
    # pixel footprint at the hit: distance between neighbouring primary rays there
    footprint = (t * 2.0 * np.tan(np.radians(scene.camera.fov_deg) / 2) / h).reshape(h, w)
    # lights visible per pixel as a bit set (shadow rays exist only for lights facing the point)
    lit = np.zeros(h * w, np.int64)
    sh = result.shadows
    vis = ~np.asarray(result.occluded, bool)
    np.bitwise_or.at(lit, sh.ray_index[vis], (1 << sh.light_index[vis]).astype(np.int64))
    lit = lit.reshape(h, w)
    cos_crease = np.cos(np.radians(crease_deg))
    edge = np.zeros((h, w), bool)
    for p_n, f_n, a_n, n_n, l_n, x_n in zip(_neighbours(prim, -2), _neighbours(faces, -1),
                                            _neighbours(albedo, -1.0), _neighbours(normal, 0.0),
                                            _neighbours(lit, -1), _neighbours(point, 0.0)):
        other_hit = p_n >= 0
        edge |= hit != other_hit
        both = hit & other_hit & (p_n != prim)
        share = (faces[..., :, None] == f_n[..., None, :]).any(axis=(-1, -2))
        # A neighbour on another, non-adjacent triangle is still the same surface when its hit
        # point lies near this triangle's plane (triangles smaller than a pixel); far off the
        # plane, measured in pixel footprints, it is a silhouette or an occluding surface.
        off_plane = np.abs(np.einsum("...i,...i", normal, x_n - point)) > 2.0 * footprint
        edge |= both & ~share & off_plane
        edge |= hit & other_hit & (albedo != a_n).any(axis=-1)
        # two-sided shading: compare normals up to sign
        edge |= both & (np.abs(np.einsum("...i,...i", normal, n_n)) < cos_crease)
        edge |= hit & other_hit & (lit != l_n)
    for _ in range(DILATE):
        grown = edge.copy()
        for e_n in _neighbours(edge, False):
            grown |= e_n
        edge = grown
    return edge


def masked_agreement(ref: np.ndarray, img: np.ndarray, mask: np.ndarray) -> tuple[dict, np.ndarray]:
    """Mean FLIP and PSNR of ``img`` vs ``ref`` over pixels where ``mask`` is False."""
    from harness.analyze import metrics

    _, fmap = metrics.image_agreement(ref, img)
    # Background pixels (black in both) would only dilute the figures: score lit geometry.
    lit = np.asarray(ref).max(axis=-1) + np.asarray(img).max(axis=-1) > 0
    keep = ~mask & lit
    a = metrics.linear_to_srgb(ref)[keep]
    b = metrics.linear_to_srgb(img)[keep]
    return {"flip_mean": float(fmap[keep].mean()), "psnr": metrics.psnr(a, b),
            "kept": float(keep.sum() / max(int(lit.sum()), 1))}, fmap


def _scene(name: str):
    if name == "cornell":
        from scenes.library import build_scene

        return build_scene(generator="cornell")
    path = MESHES / "bunny.ply"
    if not path.exists():
        pytest.skip(f"{path} not present (real meshes live in ../shared/meshes)")
    from scenes.loaders import load_mesh

    return load_mesh(path)


def compare(name: str, tmp_path: Path | None = None, res: int = RES, spp: int = SPP):
    """Render ``name`` both ways; returns (metrics, ours, mitsuba, mask, flip map)."""
    from harness.pipeline import render
    from renderers.oracle import Oracle

    scene = _scene(name)
    scene = scene.replace(ambient=np.zeros(3, np.float32), camera=scene.camera.with_resolution(res, res))
    oracle = Oracle()
    oracle.build(scene)
    ours = render(scene, oracle)
    theirs = mitsuba_render(scene, spp=spp)
    mask = edge_mask(scene, ours)
    stats, fmap = masked_agreement(theirs, ours.image, mask)
    return stats, ours.image, theirs, mask, fmap


def _evidence(tmp_path: Path, name: str, ours, theirs, mask, fmap) -> str:
    from harness.analyze.metrics import save_flip_map
    from harness.pipeline import save_image

    paths = [save_image(tmp_path / f"{name}_raybench.png", ours)[0],
             save_image(tmp_path / f"{name}_mitsuba.png", theirs)[0],
             save_flip_map(tmp_path / f"{name}_flip.png", fmap),
             save_image(tmp_path / f"{name}_mask.png", np.repeat(mask[..., None].astype(np.float32), 3, 2))[0]]
    return "evidence: " + ", ".join(str(p) for p in paths)


# ----------------------------------------------------------------------------- tests


@pytest.mark.parametrize("name", ["cornell", "bunny"])
def test_pipeline_matches_mitsuba_direct_illumination_away_from_edges(name, tmp_path):
    stats, ours, theirs, mask, fmap = compare(name)
    max_flip, min_psnr, min_kept = THRESHOLDS[name]
    ok = stats["flip_mean"] <= max_flip and stats["psnr"] >= min_psnr and stats["kept"] >= min_kept
    assert ok, (f"{name}: raybench vs Mitsuba on unmasked pixels: mean FLIP {stats['flip_mean']:.4f} "
                f"(max {max_flip}), PSNR {stats['psnr']:.2f} dB (min {min_psnr}), kept "
                f"{stats['kept']:.1%} (min {min_kept:.0%}); {_evidence(tmp_path, name, ours, theirs, mask, fmap)}")


def test_comparison_detects_a_wrong_shading_model(tmp_path):
    """The check can fail: dropping the 1/pi of the Lambert BRDF (3.14x too bright) or
    mirroring the image must break the thresholds by far."""
    stats, ours, theirs, mask, _ = compare("cornell", res=96, spp=16)
    max_flip, min_psnr, _ = THRESHOLDS["cornell"]
    wrong_pi, _ = masked_agreement(theirs, ours * np.float32(np.pi), mask)
    mirrored, _ = masked_agreement(theirs, np.ascontiguousarray(ours[:, ::-1]), mask | mask[:, ::-1])
    for what, s in (("missing 1/pi", wrong_pi), ("mirrored", mirrored)):
        assert s["flip_mean"] > 2 * max_flip and s["psnr"] < min_psnr - 6, (what, s)
