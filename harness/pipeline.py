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

Compiled, in parallel: ``shadow_rays`` and ``shade`` are numba kernels (``parallel=True``,
``cache=True``, no fastmath) that reproduce the numpy array formulation they replaced bit for
bit (that formulation is kept as the reference in ``tests/harness/test_pipeline_numba.py``).
Why numba: it is already the CPU renderers' compiler, so the kernels run on the same OpenMP
thread pool as kd-cpu's traversal (a second pool spinning beside it slows both), and one pass
per ray replaces numpy's dozen passes over (K, 3) temporaries on one core. What was tried:
a second parallel region for the compaction of the shadow rays (on a busy 2-core machine a
region waits until every worker is scheduled, which cost more than the copy: it runs on one
thread); scratch arrays allocated inside the kernel (they miss numpy's huge-page advice and
their page faults cost more than the kernel: the caller allocates them); dynamic scheduling
(``numba.set_parallel_chunksize``) was no faster than dealing chunks round-robin, and its
``with`` form inside a kernel cannot be cached; fastmath would change results (FMA contraction,
reassociation). The first call compiles the kernels, or loads them from numba's cache.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from harness.contract import Hits, RayBatch, Renderer, use_numba_cache_dir

use_numba_cache_dir()  # before the kernels below are decorated: raybench's cache folder, not site-packages

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402
from scenes.model import Camera, Scene

OFFSET_METHODS = ("scale-aware", "epsilon")
EPSILON = 1e-4  # the naive fixed offset, world units (only for offset="epsilon")
# Shadow rays stop this fraction short of the light, so a light placed on a surface (the Cornell
# box's ceiling light) is not blocked by that surface.
SHADOW_TMAX_SCALE = 1.0 - 1e-4


def primary_rays(camera: Camera) -> RayBatch:
    """One ray per pixel centre, row-major from the top-left pixel, unit directions, t in
    [tmin, inf] with tmin 0, or the distance to the camera's near plane (``Camera.near``).

    The field of view spans the image's edges or its outermost pixel centres, as
    ``Camera.fov_spans`` says: with ``"centres"`` the pixel pitch is 2·tan(fov/2) / (rows − 1) on
    the image plane at distance 1, so the first and last rows' rays are exactly ±fov/2 off the
    view direction (NFF's ``angle``).

    Returns a RayBatch of width * height rays; pixel (row, col) is ray row * width + col, and
    the batch says so (``RayBatch.width``).
    """
    w, h = camera.width, camera.height
    right, up, fwd = camera.basis()
    if camera.fov_spans == "edges":
        half_h = np.tan(np.radians(camera.fov_deg) * 0.5)
        half_w = half_h * w / h
        xs = ((np.arange(w) + 0.5) / w * 2.0 - 1.0) * half_w
        ys = (1.0 - (np.arange(h) + 0.5) / h * 2.0) * half_h
    else:  # "centres": one row only -> the columns carry the span; 1x1 -> the view direction
        spans = h - 1 if h > 1 else w - 1
        pitch = 2.0 * np.tan(np.radians(camera.fov_deg) * 0.5) / spans if spans else 0.0
        xs = (np.arange(w) - 0.5 * (w - 1)) * pitch
        ys = (0.5 * (h - 1) - np.arange(h)) * pitch
    d = fwd[None, None, :] + xs[None, :, None] * right[None, None, :] + ys[:, None, None] * up[None, None, :]
    d = d.reshape(-1, 3)
    length = np.linalg.norm(d, axis=1, keepdims=True)
    d /= length
    n = w * h
    if camera.near > 0.0:
        # The near plane is perpendicular to the view direction (NFF's "hither plane"), and d's
        # component along it was 1 before normalising: the plane lies at t = near * |d|.
        tmin = np.ascontiguousarray((camera.near * length[:, 0]).astype(np.float32))
    else:
        tmin = np.zeros(n, np.float32)
    return RayBatch(np.ascontiguousarray(np.broadcast_to(camera.eye.astype(np.float32), (n, 3))),
                    np.ascontiguousarray(d, dtype=np.float32),
                    tmin, np.full(n, np.inf, np.float32), width=w)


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
    tiles : int, 0 or the width of the image the primary rays are the pixels of

    Order: all rays of light 0, then all of light 1, and so on; within a light by increasing
    ray_index (``tiles`` 0), or by increasing position of the ray's pixel in the image's 4×4-tile
    order (``tiles`` = the image width; ``tile_position``). Tile order is what ``shadow_rays``
    makes of camera rays: PACKET consecutive shadow rays then come from neighbouring pixels, as
    a tiled renderer would trace them, and packet tracers find them as coherent as the camera
    rays (rows of 16 pixels spread a packet four times as far across the surface).
    """

    batch: RayBatch
    ray_index: np.ndarray
    light_index: np.ndarray
    cos_theta: np.ndarray
    dist2: np.ndarray
    tiles: int = 0

    def __len__(self) -> int:
        return len(self.batch)


# --------------------------------------------------------------------------- compiled kernels
#
# The parallel kernels deal fixed chunks of rays (pixels) to the threads round-robin, as
# kd-cpu's traversal does: numba's prange gives each thread one contiguous block, and a mesh that
# fills only part of the image would leave one thread with most of the hits.
#
# Bit-for-bit agreement with the array formulation the kernels replace (kept as the reference
# in tests/harness/test_pipeline_numba.py): every quantity is computed with the same float64
# operations in the same order, no fastmath (no FMA contraction, no reassociation). A 3-vector
# dot product is (x0·y0 + x2·y2) + x1·y1, the order in which numpy's ``einsum("ij,ij->i")``
# adds three terms (in-order sums differ in the last bit for about a third of random inputs),
# and the normal's length adds in order, as ``np.linalg.norm`` does. error_model="numpy": a
# float division by zero gives inf/nan instead of raising, and the divisions carry no checks.

_CHUNK = 1024  # primary rays per scheduling chunk
TILE = 4  # side of the pixel tiles of the shadow rays' order (ShadowRays)
# shade: more runs of ray_index than this (shadow rays not in shadow_rays' order) are added on
# one thread, since each chunk would search every run
_MAX_RUNS = 64
_TINY32 = float(np.finfo(np.float32).tiny)  # the smallest normal float32, as a float64
_STEP = 2.0 ** -15  # the scale-aware offset: 256 float32 ULPs (2^-23 each) per unit magnitude


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def _dot3(x0, x1, x2, y0, y1, y2):
    return (x0 * y0 + x2 * y2) + x1 * y1


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def _tri_frame(verts, faces, f):
    """Triangle ``f``'s first vertex, unit geometric normal (zero if degenerate) and largest
    |vertex coordinate|, in float64."""
    a, b, e = faces[f, 0], faces[f, 1], faces[f, 2]
    a0, a1, a2 = np.float64(verts[a, 0]), np.float64(verts[a, 1]), np.float64(verts[a, 2])
    b0, b1, b2 = np.float64(verts[b, 0]), np.float64(verts[b, 1]), np.float64(verts[b, 2])
    c0, c1, c2 = np.float64(verts[e, 0]), np.float64(verts[e, 1]), np.float64(verts[e, 2])
    scale = max(abs(a0), abs(a1), abs(a2), abs(b0), abs(b1), abs(b2), abs(c0), abs(c1), abs(c2))
    u0, u1, u2 = b0 - a0, b1 - a1, b2 - a2
    v0, v1, v2 = c0 - a0, c1 - a1, c2 - a2
    n0 = u1 * v2 - u2 * v1
    n1 = u2 * v0 - u0 * v2
    n2 = u0 * v1 - u1 * v0
    length = np.sqrt((n0 * n0 + n1 * n1) + n2 * n2)
    if length > 0:
        n0, n1, n2 = n0 / length, n1 / length, n2 / length
    else:
        n0, n1, n2 = 0.0, 0.0, 0.0
    return a0, a1, a2, n0, n1, n2, scale


@nb.njit(error_model="numpy", fastmath=False, cache=True)
def _tri_frames(verts, faces):
    """(T, 7) float64: ``_tri_frame`` of every triangle, for scenes with far fewer triangles than
    hits (the Cornell box), where computing each triangle's frame once beats once per hit."""
    out = np.empty((faces.shape[0], 7), np.float64)
    for f in range(faces.shape[0]):
        a0, a1, a2, n0, n1, n2, scale = _tri_frame(verts, faces, f)
        out[f, 0], out[f, 1], out[f, 2], out[f, 3], out[f, 4], out[f, 5], out[f, 6] = a0, a1, a2, n0, n1, n2, scale
    return out


@nb.njit(inline="always", cache=True)
def _tile_pixel(pos, tw):
    """Pixel (row-major index) at ``pos`` in the TILE×TILE-tile order of a ``tw`` wide image;
    ``tw`` 0: the identity."""
    if tw == 0:
        return pos
    tile, r = pos // (TILE * TILE), pos % (TILE * TILE)
    ty, tx = tile // (tw // TILE), tile % (tw // TILE)
    return (ty * TILE + r // TILE) * tw + tx * TILE + r % TILE


@nb.njit(inline="always", cache=True)
def _tile_pos(i, tw):
    """Inverse of ``_tile_pixel``: the tile-order position of pixel ``i``."""
    if tw == 0:
        return i
    y, x = i // tw, i % tw
    return ((y // TILE) * (tw // TILE) + x // TILE) * (TILE * TILE) + (y % TILE) * TILE + x % TILE


def _whole_tiles(width: int, n: int) -> bool:
    """``n`` pixels ``width`` wide make an image of whole TILE×TILE tiles."""
    return width > 0 and width % TILE == 0 and n % (TILE * width) == 0


def tile_width(rays: RayBatch) -> int:
    """The image width whose tile order ``shadow_rays`` uses for ``rays``, or 0 (ray order): the
    batch must be an image (``RayBatch.width``) whose sides are multiples of TILE."""
    w = int(rays.width)
    return w if _whole_tiles(w, len(rays)) else 0


def tile_position(ray_index: np.ndarray, tiles: int) -> np.ndarray:
    """Tile-order positions of the pixels ``ray_index`` in an image ``tiles`` wide (0: the
    indices themselves), the key of ``ShadowRays``' order within a light (``_tile_pos``, on
    arrays)."""
    return _tile_pos(np.asarray(ray_index, np.int64), int(tiles))


@nb.njit(parallel=True, error_model="numpy", fastmath=False, cache=True)
def _shadow_slots(o, d, t, prim, verts, faces, frames, lpos, epsilon, nt, tw,
                  s_org, s_dir, s_tmax, s_cos, s_d2, s_ri, counts):
    """Shadow rays of every hit, into scratch slots, in parallel over chunks of the primary rays.

    o, d : (N, 3) float32 primary rays; t : (N,) hit distances; prim : (N,) int32 (-1 = miss);
    verts, faces : the scene's; frames : ``_tri_frames`` of the scene, or (0, 7) to compute each
    hit's triangle frame in place; lpos : (L, 3) float64 light positions; epsilon : the fixed
    offset instead of the scale-aware one; nt : threads; tw : the image width of the tile order
    (0: ray order). Chunk c covers positions c·_CHUNK onwards of that order and writes the rays
    it keeps for light l, in that order, to slots l·N + c·_CHUNK onwards of the ``s_*`` arrays
    (L·N rows) and their number to ``counts[l, c]``.
    """
    n = prim.shape[0]
    n_lights = lpos.shape[0]
    n_chunks = (n + _CHUNK - 1) // _CHUNK
    eps32 = np.float32(EPSILON)
    per = (n_chunks + nt - 1) // nt
    for q in nb.prange(per * nt):
        c = (q % per) * nt + q // per  # deal chunks round-robin: thread k gets k, k+nt, ...
        if c >= n_chunks:
            continue
        cnt = np.zeros(n_lights, np.int64)
        for pos in range(c * _CHUNK, min(n, (c + 1) * _CHUNK)):
            i = _tile_pixel(pos, tw)
            f = prim[i]
            if f < 0:
                continue
            ti = np.float64(t[i])
            d0, d1, d2 = np.float64(d[i, 0]), np.float64(d[i, 1]), np.float64(d[i, 2])
            p0 = np.float64(o[i, 0]) + ti * d0
            p1 = np.float64(o[i, 1]) + ti * d1
            p2 = np.float64(o[i, 2]) + ti * d2
            if frames.shape[0]:
                a0, a1, a2, n0, n1, n2, scale = (frames[f, 0], frames[f, 1], frames[f, 2], frames[f, 3],
                                                 frames[f, 4], frames[f, 5], frames[f, 6])
            else:
                a0, a1, a2, n0, n1, n2, scale = _tri_frame(verts, faces, f)
            # back onto the triangle's plane (see the module docstring)
            h = _dot3(p0 - a0, p1 - a1, p2 - a2, n0, n1, n2)
            p0, p1, p2 = p0 - h * n0, p1 - h * n1, p2 - h * n2
            if _dot3(n0, n1, n2, d0, d1, d2) > 0:  # face the side the primary ray came from
                n0, n1, n2 = -n0, -n1, -n2
            if epsilon:
                g0 = np.float32(p0) + eps32 * np.float32(n0)
                g1 = np.float32(p1) + eps32 * np.float32(n1)
                g2 = np.float32(p2) + eps32 * np.float32(n2)
            else:
                mag = max(max(abs(p0), abs(p1), abs(p2)), scale)
                delta = _STEP * max(mag, _TINY32)
                g0 = np.float32(p0 + delta * n0)
                g1 = np.float32(p1 + delta * n1)
                g2 = np.float32(p2 + delta * n2)
            for li in range(n_lights):
                x, y, z = lpos[li, 0], lpos[li, 1], lpos[li, 2]
                # shading terms from the surface point itself; the ray from the offset origin
                s0, s1, s2 = x - p0, y - p1, z - p2
                dist2 = _dot3(s0, s1, s2, s0, s1, s2)
                cos = _dot3(s0, s1, s2, n0, n1, n2) / np.sqrt(dist2 if dist2 > 0 else 1.0)
                w0, w1, w2 = x - np.float64(g0), y - np.float64(g1), z - np.float64(g2)
                dist = np.sqrt(_dot3(w0, w1, w2, w0, w1, w2))
                if cos > 0 and dist > 0 and dist2 > 0:
                    k = li * n + c * _CHUNK + cnt[li]
                    cnt[li] += 1
                    s_org[k, 0], s_org[k, 1], s_org[k, 2] = g0, g1, g2
                    s_dir[k, 0] = np.float32(w0 / dist)
                    s_dir[k, 1] = np.float32(w1 / dist)
                    s_dir[k, 2] = np.float32(w2 / dist)
                    s_tmax[k] = np.float32(dist * SHADOW_TMAX_SCALE)
                    s_cos[k] = cos
                    s_d2[k] = dist2
                    s_ri[k] = i
        for li in range(n_lights):
            counts[li, c] = cnt[li]


@nb.njit(error_model="numpy", cache=True)
def _shadow_compact(counts, n, s_org, s_dir, s_tmax, s_cos, s_d2, s_ri,
                    org, dirs, tmax, cos, dist2, ray_index, light_index):
    """Copy the (light, chunk) blocks of ``_shadow_slots`` one after the other into the result:
    light by light, the slots' order within a light. On one thread: a second parallel region would
    cost more than it saves (on a busy machine a region waits until every worker is scheduled,
    and the copy is a few dozen bytes per ray)."""
    n_lights, n_chunks = counts.shape
    dst = 0
    for li in range(n_lights):
        for c in range(n_chunks):
            src = li * n + c * _CHUNK
            for j in range(counts[li, c]):
                for a in range(3):
                    org[dst, a] = s_org[src + j, a]
                    dirs[dst, a] = s_dir[src + j, a]
                tmax[dst] = s_tmax[src + j]
                cos[dst] = s_cos[src + j]
                dist2[dst] = s_d2[src + j]
                ray_index[dst] = s_ri[src + j]
                light_index[dst] = li
                dst += 1


@nb.njit(error_model="numpy", cache=True)
def _runs(ray_index, light_index, n, n_lights, tw, key):
    """Starts of the maximal non-decreasing runs of the rays' pixel positions (plus their number
    at the end), and the first shadow ray whose ray or light index is out of range (-1: none).
    The positions, ``_tile_pos`` of each ray index (``tw`` 0: the index), go into ``key``."""
    k = ray_index.shape[0]
    starts = [0]
    bad = -1
    for s in range(k):
        i = ray_index[s]
        if bad < 0 and not (0 <= i < n and 0 <= light_index[s] < n_lights):
            bad = s
        key[s] = _tile_pos(i, tw) if 0 <= i < n else i
        if s > 0 and key[s] < key[s - 1]:
            starts.append(s)
    starts.append(k)
    return np.array(starts, np.int64), bad


@nb.njit(parallel=True, error_model="numpy", fastmath=False, cache=True)
def _shade_kernel(prim, albedo, ambient, intensity, ray_index, light_index, cos, dist2, occluded,
                  runs, key, tw, chunk, nt, out):
    """Radiance (N, 3) float32 into ``out``, pixels ``chunk`` at a time, in parallel.

    ``runs`` are the starts of the non-decreasing runs of the pixel positions ``key`` (``_runs``;
    positions in the tile order of a ``tw`` wide image, or ray indices): one per light for
    ``shadow_rays``' order. A chunk is a range of positions; it finds its shadow rays in every
    run by bisection and adds them, run after run, to its float64 accumulators, which hold the
    ambient term first: per pixel, the order in which np.add.at added them, so the sums are
    the same.
    """
    n = prim.shape[0]
    n_alb = albedo.shape[0]
    n_chunks = (n + chunk - 1) // chunk
    per = (n_chunks + nt - 1) // nt
    for q in nb.prange(per * nt):
        c = (q % per) * nt + q // per
        if c >= n_chunks:
            continue
        lo, hi = c * chunk, min(n, (c + 1) * chunk)
        acc = np.zeros((hi - lo, 3), np.float64)
        for pos in range(lo, hi):
            f = prim[_tile_pixel(pos, tw)]
            if f >= 0:
                for a in range(3):
                    acc[pos - lo, a] = np.float64(albedo[f, a]) * np.float64(ambient[a])
        for r in range(runs.shape[0] - 1):
            seg = key[runs[r]:runs[r + 1]]
            s0 = runs[r] + np.searchsorted(seg, lo)
            s1 = runs[r] + np.searchsorted(seg, hi)
            for s in range(s0, s1):
                i = ray_index[s]
                pos = key[s]
                f = prim[i]
                if f < 0:  # (a shadow ray of a miss: numpy's negative index, as np.add.at did)
                    f += n_alb
                w = cos[s] / (np.pi * dist2[s])
                lit = 0.0 if occluded[s] else 1.0
                for a in range(3):
                    acc[pos - lo, a] += intensity[light_index[s], a] * w * lit * np.float64(albedo[f, a])
        for pos in range(lo, hi):
            i = _tile_pixel(pos, tw)
            for a in range(3):
                out[i, a] = np.float32(acc[pos - lo, a])


def shadow_rays(scene: Scene, rays: RayBatch, hits: Hits, offset: str = "scale-aware") -> ShadowRays:
    """Shadow rays from every primary hit to every light that faces it.

    Hit points are o + t d in float64 projected onto the hit triangle's plane (independent of
    each renderer's barycentric convention); the normal is the geometric one, flipped to the side
    the primary ray came from, and the origin is offset to that side (see the module docstring).
    A light behind the surface gets no ray (it contributes 0). The origins are those of
    ``offset_origins(p, n, offset, scale=max |vertex coordinate|)``.

    Order (``ShadowRays``): light by light; within a light the 4×4-tile order of the image when
    ``rays`` are one (``tile_width``), else ray order. Same rays for every renderer either way;
    the tile order keeps a packet tracer's 16 consecutive shadow rays as close together as its
    camera-ray tiles (ray order lined them up along a row, and packets of them visited more
    nodes), and shading gives the same image in either order.

    Compiled: a parallel pass (``_shadow_slots``) computes every hit's rays into per-chunk
    scratch slots and counts them; ``_shadow_compact`` copies the blocks into place in (light,
    chunk) order, which is the array formulation's order (light by light, the chosen order
    within a light).
    """
    if offset not in OFFSET_METHODS:
        raise ValueError(f"offset method: expected one of {OFFSET_METHODS}, got {offset!r}")
    n = len(hits)
    if len(rays) != n:
        raise ValueError(f"shadow_rays: {len(rays)} rays but {n} hits; pass the hits of these rays")
    lpos = np.array([lt.position for lt in scene.lights], np.float64).reshape(-1, 3)
    n_lights = len(lpos)
    # Scratch and results are numpy arrays: numpy asks for huge pages for large blocks, and the
    # page faults of the same blocks allocated inside the kernel cost more than the kernel itself.
    slots = n_lights * n
    scratch = (np.empty((slots, 3), np.float32), np.empty((slots, 3), np.float32), np.empty(slots, np.float32),
               np.empty(slots, np.float64), np.empty(slots, np.float64), np.empty(slots, np.int64))
    counts = np.zeros((n_lights, (n + _CHUNK - 1) // _CHUNK), np.int64)
    frames = (_tri_frames(scene.vertices, scene.faces) if 16 * scene.n_triangles <= n
              else np.zeros((0, 7), np.float64))
    tw = tile_width(rays)
    _shadow_slots(rays.origins, rays.directions, hits.t, hits.prim, scene.vertices, scene.faces, frames,
                  lpos, offset == "epsilon", nb.get_num_threads(), tw, *scratch, counts)
    k = int(counts.sum())
    org, dirs = np.empty((k, 3), np.float32), np.empty((k, 3), np.float32)
    tmax, cos, dist2 = np.empty(k, np.float32), np.empty(k, np.float64), np.empty(k, np.float64)
    ray_index, light_index = np.empty(k, np.int64), np.empty(k, np.int64)
    _shadow_compact(counts, n, *scratch, org, dirs, tmax, cos, dist2, ray_index, light_index)
    batch = RayBatch(org, dirs, np.zeros(len(tmax), np.float32), tmax)
    return ShadowRays(batch, ray_index, light_index, cos, dist2, tw)


def shade(scene: Scene, hits: Hits, shadows: ShadowRays, occluded: np.ndarray) -> np.ndarray:
    """(N, 3) float32 linear radiance per primary ray (see the module docstring for the model).

    hits : the primary hits (N rays); shadows : their shadow rays (any order); occluded : (K,)
    bool, ``renderer.occluded(shadows.batch)``. Per pixel, the ambient term comes first and the
    light terms are added in shadow-ray order, in float64, rounded to float32 once at the end.
    """
    n = len(hits)
    k = len(shadows)
    occ = np.ascontiguousarray(occluded, bool).reshape(-1)
    if len(occ) != k:
        raise ValueError(f"shade: occluded has {len(occ)} entries for {k} shadow rays")
    ray_index = np.ascontiguousarray(shadows.ray_index, np.int64)
    light_index = np.ascontiguousarray(shadows.light_index, np.int64)
    intensity = np.array([lt.intensity for lt in scene.lights], np.float64).reshape(-1, 3)
    tw = int(shadows.tiles)
    if tw and not _whole_tiles(tw, n):
        raise ValueError(f"shade: shadow rays in the tile order of a {tw} pixel wide image, but {n} "
                         f"hits are not an image of whole {TILE}x{TILE} tiles that wide")
    key = np.empty(len(ray_index), np.int64)
    runs, bad = _runs(ray_index, light_index, n, len(intensity), tw, key)
    if bad >= 0:
        raise ValueError(f"shade: shadow ray {bad} refers to primary ray {ray_index[bad]} and light "
                         f"{light_index[bad]}, outside {n} rays and {len(intensity)} lights")
    chunk = _CHUNK if len(runs) - 1 <= _MAX_RUNS else max(n, 1)
    out = np.empty((n, 3), np.float32)
    _shade_kernel(hits.prim, scene.albedo, scene.ambient, intensity, ray_index, light_index,
                  np.ascontiguousarray(shadows.cos_theta, np.float64),
                  np.ascontiguousarray(shadows.dist2, np.float64), occ, runs, key, tw, chunk,
                  nb.get_num_threads(), out)
    return out


@dataclass(frozen=True)
class Render:
    """Everything one pass of the pipeline produced.

    timings : seconds (time.perf_counter) of the pass's phases: ``intersect_s`` and
    ``occluded_s`` (the renderer), ``shadow_rays_s`` and ``shade_s`` (this pipeline).
    """

    image: np.ndarray  # (H, W, 3) float32 linear radiance
    primary: RayBatch
    hits: Hits
    shadows: ShadowRays
    occluded: np.ndarray
    timings: dict = field(default_factory=dict)


def render(scene: Scene, renderer: Renderer, offset: str = "scale-aware") -> Render:
    """Render ``scene`` with an already built ``renderer`` through the shared pipeline.

    ``Render.timings`` has each phase's wall seconds (time.perf_counter): the renderer's
    ``intersect_s`` and ``occluded_s``, the pipeline's ``shadow_rays_s`` and ``shade_s`` (their
    sum is the pipeline's cost of the pass). Camera rays are made before the clock starts.
    """
    cam = scene.camera
    primary = primary_rays(cam)
    t0 = time.perf_counter()
    hits = renderer.intersect(primary)
    t1 = time.perf_counter()
    shadows = shadow_rays(scene, primary, hits, offset)
    t2 = time.perf_counter()
    occ = renderer.occluded(shadows.batch) if len(shadows) else np.zeros(0, bool)
    t3 = time.perf_counter()
    radiance = shade(scene, hits, shadows, occ)
    t4 = time.perf_counter()
    timings = {"intersect_s": t1 - t0, "shadow_rays_s": t2 - t1, "occluded_s": t3 - t2, "shade_s": t4 - t3}
    return Render(radiance.reshape(cam.height, cam.width, 3), primary, hits, shadows, np.asarray(occ, bool),
                  timings)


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
