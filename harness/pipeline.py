"""The one shared shading pipeline: camera rays -> intersect -> shade -> shadow rays -> occluded.

Rendering is never a renderer's job. Every renderer goes through this module, so two images
can differ only where the renderers' intersections differ.

Model (the paper's: recursion depth 2, primary + shadow rays):

    L = albedo * ambient + sum_lights  albedo / pi * I * max(0, cos theta) / r**2 * V

with two-sided geometric normals (faced towards the incoming ray), V = 1 when the shadow ray
from the hit point to the light is unblocked, and black for primary misses. ``albedo / pi`` is
the Lambertian BRDF, so the same scene rendered by Mitsuba's ``diffuse`` BSDF lit by a
``point`` emitter gives the same radiance.

Shadow-ray origins: the hit point o + t·d is first projected back onto its triangle's plane
(in float64, so the float32 error of t, which grows with distance, does not leave the point
below the surface), then pushed off along the normal by 256 float32 ULPs *of the triangle's
coordinate magnitude* (2^-15 · max |coordinate| of its vertices and the point). That is the
scale-aware idea of Wächter & Binder (Ray Tracing Gems, ch. 6) with one correction: their
per-component ULP offset, with its fixed 1/65536 step near zero, is too small where a large
triangle passes through a coordinate plane (the Cornell box's x = 0 wall at 555 units), because
a float32 intersector's error there scales with the triangle's coordinates (~555 · 2^-23), not
with the point's. A fixed epsilon is either too small far from the origin (self-shadowing
"acne" at 1e5) or too large near it (light leaking through thin walls at 1e-6); it stays
available as ``offset="epsilon"`` for the hard-case comparison.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.contract import Hits, RayBatch, Renderer
from scenes.model import Camera, Scene

OFFSET_METHODS = ("scale-aware", "epsilon")
EPSILON = 1e-4  # the naive fixed offset, world units (only for offset="epsilon")
# Shadow rays stop this fraction short of the light, so a light placed on a surface (the Cornell
# box's ceiling light) is not blocked by that surface.
SHADOW_TMAX_SCALE = 1.0 - 1e-4


def primary_rays(camera: Camera) -> RayBatch:
    """One ray per pixel centre, row-major from the top-left pixel, unit directions, t in [0, inf].

    Returns a RayBatch of width * height rays; pixel (row, col) is ray row * width + col, and
    the batch says so (``RayBatch.width``).
    """
    w, h = camera.width, camera.height
    right, up, fwd = camera.basis()
    half_h = np.tan(np.radians(camera.fov_deg) * 0.5)
    half_w = half_h * w / h
    xs = ((np.arange(w) + 0.5) / w * 2.0 - 1.0) * half_w
    ys = (1.0 - (np.arange(h) + 0.5) / h * 2.0) * half_h
    d = fwd[None, None, :] + xs[None, :, None] * right[None, None, :] + ys[:, None, None] * up[None, None, :]
    d = d.reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = w * h
    return RayBatch(np.ascontiguousarray(np.broadcast_to(camera.eye.astype(np.float32), (n, 3))),
                    np.ascontiguousarray(d, dtype=np.float32),
                    np.zeros(n, np.float32), np.full(n, np.inf, np.float32), width=w)


def geometric_normals(scene: Scene, prim: np.ndarray) -> np.ndarray:
    """(K, 3) float64 unit geometric normals of triangles ``prim`` (zero for degenerate ones)."""
    tri = scene.vertices[scene.faces[prim]].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def offset_origins(p: np.ndarray, n: np.ndarray, method: str = "scale-aware",
                   scale: np.ndarray | None = None) -> np.ndarray:
    """Move points ``p`` (K,3) off their surface along unit normals ``n`` (K,3); float32 result.

    "scale-aware": p + 2^-15 · s · n, i.e. 256 float32 ULPs at magnitude s, where
    s = max(scale, max |p_i|) per point (``scale``: (K,) magnitude of the surface's coordinates,
    e.g. the largest |vertex coordinate| of the hit triangle; default: the point's own).
    "epsilon": p + 1e-4 · n, the classic fixed epsilon.
    """
    p64 = np.asarray(p, np.float64)
    n64 = np.asarray(n, np.float64)
    if method == "epsilon":
        return (np.asarray(p, np.float32) + np.float32(EPSILON) * np.asarray(n, np.float32)).astype(np.float32)
    if method != "scale-aware":
        raise ValueError(f"offset method: expected one of {OFFSET_METHODS}, got {method!r}")
    mag = np.abs(p64).max(axis=1) if len(p64) else np.zeros(0)
    if scale is not None:
        mag = np.maximum(mag, np.asarray(scale, np.float64))
    # A point at the exact origin of a degenerate triangle still moves by 256 of the smallest
    # normal float32 steps rather than not at all.
    delta = np.float64(2.0 ** -15) * np.maximum(mag, np.float64(np.finfo(np.float32).tiny))
    return (p64 + delta[:, None] * n64).astype(np.float32)


@dataclass(frozen=True)
class ShadowRays:
    """Shadow rays for the lit hit points of a primary batch.

    batch : the rays, unit directions towards the light, t in [0, 0.9999 * distance]
    ray_index : (K,) int64 index of the primary ray each one belongs to
    light_index : (K,) int64 index into scene.lights
    cos_theta, dist2 : (K,) float64 the shading terms, so shading needs no recomputation
    """

    batch: RayBatch
    ray_index: np.ndarray
    light_index: np.ndarray
    cos_theta: np.ndarray
    dist2: np.ndarray

    def __len__(self) -> int:
        return len(self.batch)


def shadow_rays(scene: Scene, rays: RayBatch, hits: Hits, offset: str = "scale-aware") -> ShadowRays:
    """Shadow rays from every primary hit to every light that faces it.

    Hit points are o + t d in float64 projected onto the hit triangle's plane (independent of
    each renderer's barycentric convention); the normal is the geometric one, flipped to the side
    the primary ray came from, and the origin is offset to that side (see the module docstring). A light behind the surface gets no ray (it contributes 0).
    """
    idx = np.flatnonzero(hits.prim >= 0)
    o = rays.origins[idx].astype(np.float64)
    d = rays.directions[idx].astype(np.float64)
    p = o + hits.t[idx].astype(np.float64)[:, None] * d
    n = geometric_normals(scene, hits.prim[idx])
    tri = scene.vertices[scene.faces[hits.prim[idx]]].astype(np.float64)
    # Back onto the triangle's plane: the error of a float32 t moves p along the ray, and any
    # part of that below the surface would make the shadow ray hit its own triangle.
    p -= np.einsum("ij,ij->i", p - tri[:, 0], n)[:, None] * n
    n = np.where((np.einsum("ij,ij->i", n, d) > 0)[:, None], -n, n)
    scale = np.abs(tri).max(axis=(1, 2)) if len(tri) else np.zeros(0)
    origin = offset_origins(p, n, offset, scale=scale)
    parts = []
    for li, light in enumerate(scene.lights):
        # Shading terms from the surface point itself; the ray from the offset origin.
        surf = light.position[None, :] - p
        dist2 = np.einsum("ij,ij->i", surf, surf)
        cos = np.einsum("ij,ij->i", surf, n) / np.sqrt(np.where(dist2 > 0, dist2, 1.0))
        to_l = light.position[None, :] - origin.astype(np.float64)
        dist = np.sqrt(np.einsum("ij,ij->i", to_l, to_l))
        ldir = np.divide(to_l, dist[:, None], out=np.zeros_like(to_l), where=dist[:, None] > 0)
        keep = (cos > 0) & (dist > 0) & (dist2 > 0)
        parts.append((idx[keep], np.full(int(keep.sum()), li), origin[keep], ldir[keep], dist[keep],
                      cos[keep], dist2[keep]))
    if not parts:
        empty = np.zeros((0, 3), np.float32)
        return ShadowRays(RayBatch(empty, empty.copy(), np.zeros(0, np.float32), np.zeros(0, np.float32)),
                          np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
    cat = lambda k: np.concatenate([pt[k] for pt in parts])  # noqa: E731
    dist = cat(4)
    batch = RayBatch(np.ascontiguousarray(cat(2), np.float32), np.ascontiguousarray(cat(3), np.float32),
                     np.zeros(len(dist), np.float32),
                     np.ascontiguousarray(dist * SHADOW_TMAX_SCALE, np.float32))
    return ShadowRays(batch, cat(0).astype(np.int64), cat(1).astype(np.int64), cat(5), cat(6))


def shade(scene: Scene, hits: Hits, shadows: ShadowRays, occluded: np.ndarray) -> np.ndarray:
    """(N, 3) float32 linear radiance per primary ray (see the module docstring for the model)."""
    n = len(hits)
    out = np.zeros((n, 3), np.float64)
    hit = hits.prim >= 0
    albedo = scene.albedo[hits.prim[hit]].astype(np.float64)
    out[hit] = albedo * scene.ambient.astype(np.float64)
    if len(shadows):
        lit = ~np.asarray(occluded, bool)
        intensity = np.array([lt.intensity for lt in scene.lights], np.float64)[shadows.light_index]
        contrib = intensity * (shadows.cos_theta / (np.pi * shadows.dist2))[:, None] * lit[:, None]
        contrib *= scene.albedo[hits.prim[shadows.ray_index]].astype(np.float64)
        np.add.at(out, shadows.ray_index, contrib)
    return out.astype(np.float32)


@dataclass(frozen=True)
class Render:
    """Everything one pass of the pipeline produced."""

    image: np.ndarray  # (H, W, 3) float32 linear radiance
    primary: RayBatch
    hits: Hits
    shadows: ShadowRays
    occluded: np.ndarray


def render(scene: Scene, renderer: Renderer, offset: str = "scale-aware") -> Render:
    """Render ``scene`` with an already built ``renderer`` through the shared pipeline."""
    cam = scene.camera
    primary = primary_rays(cam)
    hits = renderer.intersect(primary)
    shadows = shadow_rays(scene, primary, hits, offset)
    occ = renderer.occluded(shadows.batch) if len(shadows) else np.zeros(0, bool)
    radiance = shade(scene, hits, shadows, occ)
    return Render(radiance.reshape(cam.height, cam.width, 3), primary, hits, shadows, np.asarray(occ, bool))


def to_srgb8(image: np.ndarray) -> np.ndarray:
    """Linear float image -> sRGB-encoded uint8 (clamped to [0, 1] first)."""
    x = np.clip(np.nan_to_num(np.asarray(image, np.float64)), 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


def save_image(path: str | Path, image: np.ndarray) -> tuple[Path, Path]:
    """Write ``path`` as an 8-bit sRGB PNG and the linear float32 image beside it as ``.npy``."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(to_srgb8(image)).save(path)
    npy = path.with_suffix(".npy")
    np.save(npy, np.asarray(image, np.float32))
    return path, npy
