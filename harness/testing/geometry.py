"""Geometry helpers of the conformance checks: the rays they trace and where a hit lies.

Rays: ``soup_rays`` (the invariance checks' seeded batch), ``probe_rays`` (segments from hits
to a sphere around the scene, so that many pass through the object), ``hard_rays`` (zero and
-0.0 components, zero length, origins on vertices and in face planes), ``near_origin_rays``
(hits within 3 % of the scene's size from the origin). Where a hit lies: ``edge_distance``,
``edge_tolerance`` (the ``edge_tol`` of ``harness.testing.agreement``), ``near_edge`` and
``on_triangle``, in float64 world units, for the oracle comparison to excuse float32 rounding
at edges and to judge a different triangle by geometry.
"""
from __future__ import annotations

import numpy as np

from harness import pipeline
from harness.contract import Hits, RayBatch
from harness.testing import scenes as S
from scenes.model import Scene

EDGE_TOL_REL = 1e-5
BATCH_RAYS = 1500  # rays of the invariance checks: more than the largest batch (1000)
NEAR_FRACTIONS = (1e-4, 1e-3, 3e-3, 1e-2, 2e-2)  # near-origin offsets, fractions of the scene scale


def scene_scale(scene: Scene) -> float:
    lo, hi = scene.bounds()
    return float(np.max(np.abs(np.concatenate([lo, hi]))) + np.max(hi - lo))


def soup_rays(n: int = BATCH_RAYS, seed: int = 7) -> RayBatch:
    """Rays through the soup scene: 80 % aimed at it (mostly hits), 20 % random (many misses),
    a quarter of them with a finite tmax."""
    rng = np.random.default_rng(seed)
    o = rng.uniform(-2.5, 2.5, (n, 3))
    target = rng.uniform(-1, 1, (n, 3))
    d = target - o
    k = n // 5
    d[:k] = rng.normal(size=(k, 3))
    tmax = np.full(n, np.inf)
    q = rng.random(n) < 0.25
    tmax[q] = rng.uniform(0.2, 1.5, q.sum())
    return RayBatch.make(o, d, 0.0, tmax).copy()  # writable, so a mutation can happen and be seen


def probe_rays(scene: Scene, rays: RayBatch, hits: Hits, seed: int = 17) -> RayBatch:
    """Segments from every hit of ``hits`` to a seeded point on a sphere around the scene.

    The origin is the hit point projected onto its triangle's plane and pushed off towards the
    side the ray came from by ``pipeline.offset_origins`` (as shadow-ray origins are); the
    target lies on a sphere of radius 1.5 × the bounds' diagonal around their centre, so about
    half the segments pass through the object. Direction = target - origin, t in [0, 1 - 1e-4].
    """
    idx = np.flatnonzero(hits.prim >= 0)
    o = rays.origins[idx].astype(np.float64)
    d = rays.directions[idx].astype(np.float64)
    p = o + np.asarray(hits.t, np.float64)[idx, None] * d
    n = pipeline.geometric_normals(scene, hits.prim[idx])
    tri = scene.vertices[scene.faces[hits.prim[idx]]].astype(np.float64)
    p -= np.einsum("ij,ij->i", p - tri[:, 0], n)[:, None] * n
    n = np.where((np.einsum("ij,ij->i", n, d) > 0)[:, None], -n, n)
    origin = pipeline.offset_origins(p, n, scale=np.abs(tri).max(axis=(1, 2)) if len(tri) else None)
    lo, hi = (np.asarray(b, np.float64) for b in scene.bounds())
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(len(idx), 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    target = (lo + hi) / 2 + 1.5 * np.linalg.norm(hi - lo) * u
    return RayBatch.make(origin, target - origin.astype(np.float64), 0.0, pipeline.SHADOW_TMAX_SCALE)


def _edge_signed(scene: Scene, p: np.ndarray, prim: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For points ``p`` (K,3) and triangles ``prim``: (signed in-plane distance to the nearest
    edge line, positive inside; distance to the plane; area2 = 2 × area), float64 world units."""
    tri = scene.vertices[scene.faces[prim]].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        nh = n / area2[:, None]
        inside = np.full(len(prim), np.inf)
        for i in range(3):
            a, b = tri[:, i], tri[:, (i + 1) % 3]
            e = b - a
            di = np.einsum("ij,ij->i", np.cross(e, p - a), nh) / np.linalg.norm(e, axis=1)
            inside = np.minimum(inside, np.where(np.isfinite(di), di, 0.0))
        plane = np.abs(np.einsum("ij,ij->i", p - tri[:, 0], nh))
    return np.where(area2 > 0, inside, 0.0), np.where(area2 > 0, plane, 0.0), area2


def _points(rays: RayBatch, t: np.ndarray) -> np.ndarray:
    return rays.origins.astype(np.float64) + np.asarray(t, np.float64)[:, None] * rays.directions.astype(np.float64)


def edge_distance(scene: Scene, rays: RayBatch, t: np.ndarray, prim: np.ndarray) -> np.ndarray:
    """(K,) float64 distance along triangle ``prim`` from the point o + t·d to the nearest edge
    line, in world units; 0 for degenerate triangles (all edge)."""
    if len(prim) == 0:
        return np.zeros(0)
    return np.abs(_edge_signed(scene, _points(rays, t), prim)[0])


def edge_tolerance(scene: Scene, rays: RayBatch, prim: np.ndarray) -> np.ndarray:
    """(K,) the ``edge_tol`` of ``harness.testing.agreement``'s docstring for these rays and triangles."""
    tri = scene.vertices[scene.faces[prim]].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    d = rays.directions.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        cos = np.abs(np.einsum("ij,ij->i", n, d)) / (np.linalg.norm(n, axis=1) * np.linalg.norm(d, axis=1))
    cos = np.where(np.isfinite(cos), cos, 0.0)
    mag = np.max(np.abs(rays.origins.astype(np.float64)), axis=1)
    return EDGE_TOL_REL * (scene_scale(scene) + mag) / np.maximum(cos, 1e-4)


def near_edge(scene: Scene, rays: RayBatch, idx: np.ndarray, t: np.ndarray, prim: np.ndarray) -> np.ndarray:
    """(len(idx),) bool: the hit (t[idx], prim[idx]) of rays[idx] lies within edge_tol of an edge."""
    idx = np.asarray(idx, np.int64)
    if len(idx) == 0:
        return np.zeros(0, bool)
    sub = rays.subset(idx)
    p = np.asarray(prim)[idx]
    ok = (p >= 0) & (p < scene.n_triangles)
    out = np.zeros(len(idx), bool)
    if np.any(ok):
        s2 = sub.subset(np.flatnonzero(ok))
        out[ok] = edge_distance(scene, s2, np.asarray(t)[idx][ok], p[ok]) <= edge_tolerance(scene, s2, p[ok])
    return out


def on_triangle(scene: Scene, rays: RayBatch, idx: np.ndarray, t: np.ndarray, prim: np.ndarray,
                plane_tol: np.ndarray) -> np.ndarray:
    """(len(idx),) bool: the point o + t·d of rays[idx] lies on triangle prim[idx]: inside it or
    within edge_tol of it in its plane, and within ``plane_tol[idx]`` of its plane. A prim
    outside the scene is on nothing; a degenerate triangle is all edge (the point is on it)."""
    idx = np.asarray(idx, np.int64)
    out = np.zeros(len(idx), bool)
    p = np.asarray(prim)[idx]
    ok = (p >= 0) & (p < scene.n_triangles)
    if np.any(ok):
        sel = idx[ok]
        sub = rays.subset(sel)
        inside, plane, area2 = _edge_signed(scene, _points(sub, np.asarray(t)[sel]), p[ok])
        with np.errstate(invalid="ignore"):
            out[ok] = (area2 == 0) | ((inside >= -edge_tolerance(scene, sub, p[ok])) & (plane <= plane_tol[sel]))
    return out


def uv_point(scene: Scene, prim: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    tri = scene.vertices[scene.faces[prim]].astype(np.float64)
    u = np.asarray(u, np.float64)[:, None]
    v = np.asarray(v, np.float64)[:, None]
    return (1.0 - u - v) * tri[:, 0] + u * tri[:, 1] + v * tri[:, 2]


def hard_rays() -> RayBatch:
    """Rays that provoke 0·inf and 0/0: zero and -0.0 components, zero length, starting inside
    the bounds, on a vertex, in a face's plane, tiny and huge directions."""
    comps = (-1.0, -0.0, 0.0, 1.0)
    dirs = np.array([(a, b, c) for a in comps for b in comps for c in comps], np.float64)  # incl. zero-length
    origins = [(0.3, 0.2, 0.1), (0.0, 0.0, 0.0), (4.0, 4.0, 4.0), (4.0, 0.0, 0.0), (4.0, 1.5, 2.5),
               (-4.0, -4.0, 0.5), (9.0, 0.0, 0.0), (0.0, -0.0, 9.0), (1.0, 3.0, 2.0)]
    o = np.repeat(np.asarray(origins), len(dirs), axis=0)
    d = np.tile(dirs, (len(origins), 1))
    extra_o = np.array([(0.3, 0.2, 0.1)] * 4 + [(-9.0, 0.5, 0.5)] * 2)
    extra_d = np.array([(1e-20, 0, 0), (0, 1e15, 0), (1e-20, -1e-20, 1e-20), (-0.0, 0.0, 1e-30),
                        (1, 0, 0), (1, -0.0, 0.0)])
    return RayBatch.make(np.vstack([o, extra_o]), np.vstack([d, extra_d]))


def _surface_samples(scene_kind: str) -> tuple[Scene, np.ndarray, np.ndarray, np.ndarray]:
    """(scene, points (K,3), unit normals (K,3), tangents (K,3)) on faces of the closed cube or
    the open stairs, each at least 0.07 from any edge or diagonal of its triangle."""
    pts, nrm, tan = [], [], []
    if scene_kind == "closed":
        half = 4
        scene = S.grid_cube(half)
        for axis in range(3):
            for side in (-1, 1):
                for i, j in ((-3, 1), (0, -2), (2, 2), (-1, -4)):
                    p = np.zeros(3)
                    p[axis] = side * half
                    p[(axis + 1) % 3] = i + 0.3
                    p[(axis + 2) % 3] = j + 0.6
                    n = np.zeros(3)
                    n[axis] = side
                    t = np.zeros(3)
                    t[(axis + 1) % 3] = 1.0
                    pts.append(p), nrm.append(n), tan.append(t)
    elif scene_kind == "open":
        scene = S.stairs()
        for k in range(6):
            for a, z in ((0.3, 2.8), (0.7, 1.0)):
                pts.append((k + a, k + 1.0, z)), nrm.append((0, 1, 0)), tan.append((1, 0, 0))   # tread
                pts.append((k, k + a, z + 0.1)), nrm.append((-1, 0, 0)), tan.append((0, 0, 1))  # riser
    else:
        raise ValueError(f"scene: expected 'closed' or 'open', got {scene_kind!r}")
    return scene, np.asarray(pts, np.float64), np.asarray(nrm, np.float64), np.asarray(tan, np.float64)


def near_origin_rays(scene_kind: str) -> tuple[Scene, RayBatch]:
    """Rays whose closest hit is near their origin, on the closed cube or the open stairs.

    For every surface sample p with normal n: rays from p ± δ·n (δ = NEAR_FRACTIONS × scene
    scale, all under 3 %) aimed obliquely back at the surface, with tmin 0 and with a small
    positive tmin (1e-6 × scale) below the hit; and rays starting exactly on the surface, towards
    either side, with tmin = 1e-3 × scale, which must skip their own surface and report what
    lies beyond (the far wall, another step, or nothing). A ray starting exactly on a surface with
    tmin = 0 is not among them: whether float32 rounding puts that origin in front of or behind
    the plane decides its answer, so no rule does.
    """
    scene, p, n, tg = _surface_samples(scene_kind)
    scale = scene_scale(scene)
    o, d, lo = [], [], []
    for k, frac in enumerate(NEAR_FRACTIONS):
        slant = 0.5 * (-1) ** k
        for side in (1, -1):
            o.append(p + side * frac * scale * n)
            d.append(-side * n + slant * tg)
            lo.append(np.zeros(len(p)))
            o.append(p + side * frac * scale * n)
            d.append(-side * n - slant * tg)
            lo.append(np.full(len(p), 1e-6 * scale))
    for side in (1, -1):
        o.append(p)
        d.append(side * n + 0.4 * tg)
        lo.append(np.full(len(p), 1e-3 * scale / np.linalg.norm(side * n + 0.4 * tg, axis=1)))
    return scene, RayBatch.make(np.vstack(o), np.vstack(d), np.concatenate(lo).astype(np.float32), np.inf)
