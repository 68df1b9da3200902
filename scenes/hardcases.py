"""Hard cases: small scenes plus ray sets aimed at the known failure modes of float ray tracing.

Each case is a ``HardCase``: a named ``Scene``, the rays to shoot at it (``CaseRays``, plain
float32 arrays: ``scenes/`` may not import ``harness``, so the harness wraps them as
``RayBatch(*case.rays)``), and what is known about the answer *in closed form* (``expect``).
Ground truth for everything else is the float64 ``oracle`` renderer, run by the harness
(``harness.run.hardcases``) — this module never imports a renderer.

``expect`` keys (all (N,) arrays over the case's rays, present only where they say something):

- ``must_hit`` bool: the ray must hit (it starts inside a closed mesh, or aims at the interior of
  a covered region). A miss here is a leak, whatever the oracle says.
- ``must_miss`` bool: the ray must miss (parallel above a plane; a t-window before the first hit).
- ``t_exact`` float64: the exact hit distance of the float32 ray against the float32 geometry
  (computed in float64 from planes that the geometry represents exactly), NaN where unknown.
- ``t_ideal`` float64 (case 6): closest-hit t of the *unrounded* (float64) rays against the
  unrounded mesh, inf = miss: what float32 storage loses, as opposed to arithmetic error.
- ``shadow_blocked`` bool (``kind == "shadow"`` only): for each primary ray, whether the segment
  from its exact hit point to the scene's light is blocked (closed form). The harness shoots the
  primary rays, builds shadow rays with ``harness.pipeline.shadow_rays`` under each offset
  method and compares ``occluded`` with this.

Choices and reasons:

- Geometry whose exact answer is known: axis-aligned planes and cubes with dyadic vertex
  coordinates (exact in float32), so "the ray from the centre to vertex (1, 0.5, -1) hits at
  t = 1" is exact, not approximately true.
- Rays that must hit start *inside* closed meshes: a ray aimed at a vertex from outside may
  legitimately graze past a convex corner after rounding, one from inside never can.
- Zero direction components come in both signs (+0.0 and -0.0): ``1 / -0.0 = -inf`` flips the
  slab order, and ``(lo - o) * inf`` with ``o`` exactly on the slab is ``0 * inf = NaN``.
- Everything is seeded (``np.random.default_rng(seed)``): a case builds bit-identically.
- Ray counts stay in the thousands and meshes under ~10k triangles, so every renderer (the
  brute-force ones included) runs the whole suite in seconds.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np

from scenes.defaults import default_camera, default_lights, exposure_intensity
from scenes.model import PointLight, Scene

F32 = np.float32


class CaseRays(NamedTuple):
    """A ray set as float32 C-contiguous arrays; ``harness.contract.RayBatch(*rays)`` wraps it.

    origins, directions : (N, 3) float32; tmin, tmax : (N,) float32.
    """

    origins: np.ndarray
    directions: np.ndarray
    tmin: np.ndarray
    tmax: np.ndarray

    def __len__(self) -> int:  # type: ignore[override]
        return int(self.origins.shape[0])


@dataclass(frozen=True)
class HardCase:
    """One hard case (see the module docstring for ``expect``).

    group : the issue's case number (1-8); kind : "rays" (intersect the rays) or "shadow"
    (shoot the rays, then shadow rays from their hits through the shared pipeline).
    """

    name: str
    scene: Scene
    rays: CaseRays
    expect: dict = field(default_factory=dict)
    description: str = ""
    group: int = 0
    kind: str = "rays"


def _rays(o, d, tmin=0.0, tmax=np.inf) -> CaseRays:
    o = np.ascontiguousarray(np.asarray(o, F32).reshape(-1, 3))
    d = np.ascontiguousarray(np.asarray(d, F32).reshape(-1, 3))
    n = len(o)
    lo = np.ascontiguousarray(np.broadcast_to(np.asarray(tmin, F32), (n,)))
    hi = np.ascontiguousarray(np.broadcast_to(np.asarray(tmax, F32), (n,)))
    return CaseRays(o, d, lo, hi)


def _cat(*parts: CaseRays) -> CaseRays:
    return CaseRays(*(np.ascontiguousarray(np.concatenate([p[k] for p in parts])) for k in range(4)))


def _scene(name: str, v: np.ndarray, f: np.ndarray, lights=None) -> Scene:
    """The case's Scene. Camera and light are placed from the float32 vertices; float64 ``v`` goes
    to the Scene as is, which rounds it and counts the triangles rounding degenerates."""
    v = np.asarray(v)
    v32 = v.astype(F32)
    cam = default_camera(v32, 128, 128)
    return Scene(name, v if v.dtype.itemsize > 4 else v32, np.asarray(f, np.int32), np.full(3, 0.8, F32), cam,
                 lights if lights is not None else default_lights(v32, cam))


# --------------------------------------------------------------------------- meshes


def _weld(tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(m, 3, 3) float64 corner positions -> shared vertices + faces (exact-coordinate weld)."""
    flat = tris.reshape(-1, 3)
    uniq, inv = np.unique(flat, axis=0, return_inverse=True)
    return uniq, inv.reshape(-1, 3).astype(np.int32)


def grid_cube(n: int = 4, half: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Closed axis-aligned cube [-half, half]^3, each face an n x n grid of quads (2 triangles).

    With ``half`` a power of two and n a power of two every vertex is exact in float32, and
    neighbouring faces share their boundary vertices (welded), so the mesh is watertight.
    """
    s = np.linspace(-half, half, n + 1)
    tris = []
    for axis in range(3):
        a, b = [k for k in range(3) if k != axis]
        for side in (-half, half):
            for i in range(n):
                for j in range(n):
                    q = np.zeros((4, 3))
                    for c, (di, dj) in enumerate(((0, 0), (1, 0), (1, 1), (0, 1))):
                        q[c, axis] = side
                        q[c, a] = s[i + di]
                        q[c, b] = s[j + dj]
                    tris += [q[[0, 1, 2]], q[[0, 2, 3]]]
    return _weld(np.array(tris))


def icosphere(level: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere (float64 vertices on the sphere, int32 faces), 20 * 4**level triangles, closed."""
    t = (1.0 + math.sqrt(5.0)) / 2.0
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    verts = [np.array(p, float) / np.linalg.norm(p) for p in v]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
             (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5),
             (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    for _ in range(level):
        cache: dict[tuple[int, int], int] = {}

        def mid(a: int, b: int) -> int:
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        new = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new
    return np.array(verts), np.array(faces, np.int32)


def needle_bipyramid(n: int = 2048, radius: float = 1.0, height: float = 1.0):
    """Closed double cone: a ring of n vertices in z = 0 joined to apexes (0, 0, ±height).

    Each apex is the centre of a fan of n needle triangles (base 2 pi r / n, height ~ sqrt(2)).
    """
    ang = 2.0 * np.pi * np.arange(n) / n
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(n)], axis=1)
    v = np.concatenate([ring, [[0.0, 0.0, height], [0.0, 0.0, -height]]])
    i = np.arange(n)
    j = (i + 1) % n
    top = np.stack([np.full(n, n), i, j], axis=1)
    bot = np.stack([np.full(n, n + 1), j, i], axis=1)
    return v, np.concatenate([top, bot]).astype(np.int32)


def _quad(lo, hi, axis: int, at: float) -> np.ndarray:
    """Two triangles (2, 3, 3) spanning [lo, hi] in the two axes other than ``axis``, at ``at``."""
    a, b = [k for k in range(3) if k != axis]
    q = np.zeros((4, 3))
    q[:, axis] = at
    q[:, a] = [lo[0], hi[0], hi[0], lo[0]]
    q[:, b] = [lo[1], lo[1], hi[1], hi[1]]
    return np.array([q[[0, 1, 2]], q[[0, 2, 3]]])


def _grid_quad(lo, hi, n: int, axis: int, at: float) -> np.ndarray:
    """(2 n^2, 3, 3) triangles tiling [lo, hi] (other two axes) with an n x n grid, at ``at``."""
    xs = np.linspace(lo[0], hi[0], n + 1)
    ys = np.linspace(lo[1], hi[1], n + 1)
    out = [_quad((xs[i], ys[j]), (xs[i + 1], ys[j + 1]), axis, at) for i in range(n) for j in range(n)]
    return np.concatenate(out)


def _edge_midpoints(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    return 0.5 * (v[e[:, 0]] + v[e[:, 1]])


def ideal_closest_t(o: np.ndarray, d: np.ndarray, v: np.ndarray, f: np.ndarray, chunk: int = 128) -> np.ndarray:
    """(N,) float64 closest-hit t of float64 rays against a float64 mesh (Möller–Trumbore, inf = miss).

    Used only for ideal answers before float32 rounding; edges are inclusive (a ray exactly on
    an edge hits), which is irrelevant for random rays at float64 resolution.
    """
    p0, e1, e2 = v[f[:, 0]], v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    (px0, py0, pz0), (ax, ay, az), (bx, by, bz) = p0.T, e1.T, e2.T
    out = np.full(len(o), np.inf)
    for s in range(0, len(o), chunk):
        ox, oy, oz = (o[s:s + chunk, k, None] for k in range(3))
        dx, dy, dz = (d[s:s + chunk, k, None] for k in range(3))
        # Component-wise on (rays, triangles) arrays: several times faster than np.cross here.
        qx, qy, qz = dy * bz - dz * by, dz * bx - dx * bz, dx * by - dy * bx
        det = ax * qx + ay * qy + az * qz
        tx, ty, tz = ox - px0, oy - py0, oz - pz0
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            u = (tx * qx + ty * qy + tz * qz) * inv
            rx, ry, rz = ty * az - tz * ay, tz * ax - tx * az, tx * ay - ty * ax
            w = (dx * rx + dy * ry + dz * rz) * inv
            t = (bx * rx + by * ry + bz * rz) * inv
        ok = (det != 0) & (u >= 0) & (w >= 0) & (u + w <= 1) & (t >= 0)
        out[s:s + chunk] = np.where(ok, t, np.inf).min(axis=1)
    return out


def _cube_exit_t(o: np.ndarray, d: np.ndarray, half: float) -> np.ndarray:
    """Exact (float64) t where rays from inside the cube [-half, half]^3 leave it."""
    o = o.astype(np.float64)
    d = d.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d != 0, (np.copysign(half, d) - o) / d, np.inf)
    return t.min(axis=1)


def _signed_zero_variants(d: np.ndarray) -> np.ndarray:
    """Every ray direction once with +0.0 and once with -0.0 in all its zero components."""
    neg = d.copy()
    neg[neg == 0] = -0.0
    pos = d.copy()
    pos[pos == 0] = 0.0
    return np.concatenate([pos, neg])


# --------------------------------------------------------------------------- case 1: watertightness


def edges_cube(n: int = 4, random_rays: int = 4000, seed: int = 0) -> HardCase:
    v, f = grid_cube(n, 1.0)
    targets = np.concatenate([v, _edge_midpoints(v, f)])
    # Exact rays: from the centre straight at every vertex / edge midpoint (direction = target,
    # exact in float32), t = 1 exactly.
    o1 = np.zeros_like(targets)
    rng = np.random.default_rng(seed)
    o2 = rng.uniform(-0.9, 0.9, (random_rays, 3)).astype(F32)
    tg = targets[rng.integers(0, len(targets), random_rays)]
    d2 = (tg.astype(F32) - o2).astype(F32)  # rounded: passes within an ULP of the vertex or edge
    rays = _cat(_rays(o1, targets), _rays(o2, d2))
    t_exact = _cube_exit_t(rays.origins, rays.directions, 1.0)
    return HardCase("edges_cube", _scene("edges_cube", v, f), rays,
                    {"must_hit": np.ones(len(rays), bool), "t_exact": t_exact},
                    "Rays from inside a closed grid cube at its shared vertices and edge midpoints "
                    "(first the exact ones from the centre, t = 1): any miss is a leak.", 1)


def edges_sphere(level: int = 3, random_rays: int = 4000, seed: int = 1) -> HardCase:
    v, f = icosphere(level)
    v32 = v.astype(F32)
    targets = np.concatenate([v32, _edge_midpoints(v32.astype(np.float64), f).astype(F32)])
    rng = np.random.default_rng(seed)
    o = (rng.uniform(-1, 1, (random_rays, 3)) * 0.5).astype(F32)
    d = (targets[rng.integers(0, len(targets), random_rays)] - o).astype(F32)
    rays = _rays(o, d)
    return HardCase("edges_sphere", _scene("edges_sphere", v32, f), rays,
                    {"must_hit": np.ones(len(rays), bool)},
                    "Rays from inside a closed icosphere at its vertices and edge midpoints (not "
                    "axis-aligned, so edges are not exact): any miss is a leak.", 1)


def needle_fan(n: int = 2048, random_rays: int = 4000, seed: int = 2) -> HardCase:
    v, f = needle_bipyramid(n)
    v32 = v.astype(F32)
    rng = np.random.default_rng(seed)
    o = np.stack([rng.uniform(-0.05, 0.05, random_rays), rng.uniform(-0.05, 0.05, random_rays),
                  rng.uniform(-0.3, 0.3, random_rays)], axis=1).astype(F32)
    # Targets: the two fan centres (apexes), ring vertices, and points on the shared needle edges.
    which = rng.integers(0, 3, random_rays)
    apex = np.where(rng.random(random_rays)[:, None] < 0.5, v32[n], v32[n + 1]).astype(np.float64)
    ring = v32[rng.integers(0, n, random_rays)].astype(np.float64)
    s = rng.uniform(0.0, 1.0, random_rays)[:, None]
    on_edge = apex + s * (ring - apex)
    tg = np.where((which == 0)[:, None], apex, np.where((which == 1)[:, None], ring, on_edge))
    d = (tg.astype(F32) - o).astype(F32)
    rays = _rays(o, d)
    return HardCase("needle_fan", _scene("needle_fan", v32, f), rays,
                    {"must_hit": np.ones(len(rays), bool)},
                    f"Closed double cone whose apexes are fans of {n} needle triangles; rays from "
                    "inside at the apexes, ring vertices and shared needle edges: any miss is a leak.", 1)


# --------------------------------------------------------------------------- case 2: axis-aligned


def axis_aligned(n: int = 4) -> HardCase:
    v, f = grid_cube(n, 1.0)
    g = np.array([-0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75])  # 0 = median split, ±0.5 = grid lines
    parts, must, texact = [], [], []
    # (a) From outside, along every ±axis, at distance 3 from the centre: t = 2 exactly.
    for axis in range(3):
        a, b = [k for k in range(3) if k != axis]
        for sign in (-1.0, 1.0):
            ga, gb = np.meshgrid(g, g, indexing="ij")
            o = np.zeros((ga.size, 3))
            o[:, axis] = -3.0 * sign
            o[:, a] = ga.ravel()
            o[:, b] = gb.ravel()
            d = np.zeros_like(o)
            d[:, axis] = sign
            d = _signed_zero_variants(d)
            o = np.concatenate([o, o])
            parts.append(_rays(o, d))
            must.append(np.ones(len(o), bool))
            texact.append(np.full(len(o), 2.0))
    # (b) From the exact centre (on every median split plane) along ±axes: t = 1 exactly.
    d = _signed_zero_variants(np.concatenate([np.eye(3), -np.eye(3)]))
    parts.append(_rays(np.zeros_like(d), d))
    must.append(np.ones(len(d), bool))
    texact.append(np.ones(len(d)))
    # (c) Origins exactly on a bounding-box slab (y = 1, the top face plane) moving with a zero y
    # component: the slab test computes (1 - 1) * inf = NaN. In the plane of the top face, so the
    # hit/miss answer is the oracle's (grazing along a face), but no output may be NaN.
    xs, zs = np.meshgrid(g, g, indexing="ij")
    o = np.stack([xs.ravel(), np.ones(xs.size), zs.ravel()], axis=1)
    for dvec in ((1, 0, 0), (-1, 0, 0), (0, 0, 1), (1, 0, 1)):
        d = _signed_zero_variants(np.tile(np.array(dvec, float), (len(o), 1)))
        parts.append(_rays(np.concatenate([o, o]), d))
        must.append(np.zeros(len(d), bool))
        texact.append(np.full(len(d), np.nan))
    # (d) Same NaN trap from outside the box: origin on the slab planes y = 1 / z = 1 (edge line).
    o = np.array([[-3, 1, 0.25], [-3, 1, 1], [-3, -1, -1], [-3, 0, 1]], float)
    d = _signed_zero_variants(np.tile([1.0, 0.0, 0.0], (len(o), 1)))
    parts.append(_rays(np.concatenate([o, o]), d))
    must.append(np.zeros(len(d), bool))
    texact.append(np.full(len(d), np.nan))
    rays = _cat(*parts)
    return HardCase("axis_aligned", _scene("axis_aligned", v, f), rays,
                    {"must_hit": np.concatenate(must), "t_exact": np.concatenate(texact)},
                    "Axis-aligned rays with +0.0 and -0.0 components at a grid cube, from outside "
                    "(t = 2), from the centre on every split plane (t = 1), and from origins exactly "
                    "on bounding slabs (the 0 * inf = NaN trap).", 2)


# --------------------------------------------------------------------------- case 3: grazing


def grazing(segments: int = 8, length: float = 10.0, width: float = 0.01, rays_per_angle: int = 200,
            seed: int = 3) -> HardCase:
    # A strip of skinny triangles (aspect width / (length / segments)) in z = 0.
    xs = np.linspace(0.0, length, segments + 1)
    tris = []
    for i in range(segments):
        tris += list(_quad((xs[i], 0.0), (xs[i + 1], width), 2, 0.0))
    v, f = _weld(np.array(tris))
    rng = np.random.default_rng(seed)
    angles = np.geomspace(0.01, 1.0, 9)  # degrees above the plane
    parts, must = [], []
    for deg in angles:
        th = math.radians(deg)
        k = rays_per_angle
        tx = rng.uniform(0.05 * length, 0.95 * length, k)
        ty = rng.uniform(0.2 * width, 0.8 * width, k)
        az = rng.choice([0.0, 0.5 * np.pi, 0.25 * np.pi, np.pi], k)  # along the length, across, diagonal
        d = np.stack([np.cos(th) * np.cos(az), np.cos(th) * np.sin(az), -np.sin(th) * np.ones(k)], axis=1)
        target = np.stack([tx, ty, np.zeros(k)], axis=1)
        o = target - 1.0 * d  # one unit before the target
        parts.append(_rays(o, d))
        must.append(np.ones(k, bool))
    # Rays in the plane of the triangles (z = 0 exactly, zero z component): oracle decides.
    k = rays_per_angle
    o = np.stack([rng.uniform(-1, length + 1, k), rng.uniform(-0.5, 0.5, k) * width + 0.5 * width,
                  np.zeros(k)], axis=1)
    az = rng.uniform(0, 2 * np.pi, k)
    d = np.stack([np.cos(az), np.sin(az), np.zeros(k)], axis=1)
    d[k // 2:, 2] = -0.0
    parts.append(_rays(o, d))
    must.append(np.zeros(k, bool))
    rays = _cat(*parts)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_exact = -rays.origins[:, 2].astype(np.float64) / rays.directions[:, 2].astype(np.float64)
    t_exact = np.where(np.concatenate(must), t_exact, np.nan)
    return HardCase("grazing", _scene("grazing", v, f), rays,
                    {"must_hit": np.concatenate(must), "t_exact": t_exact},
                    f"Rays at 0.01-1 deg to a strip of skinny triangles (aspect "
                    f"{width / (length / segments):.0e}), aimed at its interior (must hit, t from "
                    "the plane), plus rays lying in the triangles' plane.", 3)


# --------------------------------------------------------------------------- case 4: planes, flat, duplicates


def split_plane(n: int = 4) -> HardCase:
    # Two tiny triangles pin the bounds to [-1, 1]^3, so the spatial-median splits are 0 and ±0.5:
    # the grid quads lie exactly in those planes.
    corners = np.array([[[-1, -1, -1], [-0.99, -1, -1], [-1, -0.99, -1]],
                        [[1, 1, 1], [0.99, 1, 1], [1, 0.99, 1]]], float)
    tris = np.concatenate([corners, _grid_quad((-0.75, -0.75), (0.75, 0.75), n, 2, 0.0),
                           _grid_quad((-0.75, -0.75), (0.75, 0.75), n, 0, 0.0),
                           _grid_quad((-0.75, -0.75), (0.75, 0.75), n, 0, 0.5)])
    v, f = _weld(tris)
    g = np.array([-0.6, -0.375, -0.2, 0.1, 0.25, 0.3, 0.6])  # avoids the x = 0 and x = 0.5 planes
    xs, ys = np.meshgrid(g, g, indexing="ij")
    m = xs.size
    # Down -z onto the z = 0 quads from z = 2: t = 2.
    o1 = np.stack([xs.ravel(), ys.ravel(), np.full(m, 2.0)], axis=1)
    d1 = _signed_zero_variants(np.tile([0.0, 0.0, -1.0], (m, 1)))
    # Along +x from x = -2 onto the x = 0 quads (z != 0): t = 2.
    o2 = np.stack([np.full(m, -2.0), xs.ravel(), ys.ravel()], axis=1)
    d2 = _signed_zero_variants(np.tile([1.0, 0.0, 0.0], (m, 1)))
    # Lying in the split planes themselves (z = 0 moving in x; x = 0 moving in z): oracle decides.
    o3 = np.stack([np.full(m, -2.0), ys.ravel(), np.zeros(m)], axis=1)
    o4 = np.stack([np.zeros(m), xs.ravel(), np.full(m, -2.0)], axis=1)
    d3 = _signed_zero_variants(np.tile([1.0, 0.0, 0.0], (m, 1)))
    d4 = _signed_zero_variants(np.tile([0.0, 0.0, 1.0], (m, 1)))
    rays = _cat(_rays(np.concatenate([o1, o1]), d1), _rays(np.concatenate([o2, o2]), d2),
                _rays(np.concatenate([o3, o3]), d3), _rays(np.concatenate([o4, o4]), d4))
    k = 2 * m
    must = np.concatenate([np.ones(2 * k, bool), np.zeros(2 * k, bool)])
    t_exact = np.concatenate([np.full(2 * k, 2.0), np.full(2 * k, np.nan)])
    return HardCase("split_plane", _scene("split_plane", v, f), rays, {"must_hit": must, "t_exact": t_exact},
                    "Triangles lying exactly in the spatial-median split planes (z = 0, x = 0, "
                    "x = 0.5); axis-aligned rays onto them (t = 2) and rays lying in them.", 4)


def flat(n: int = 16, random_rays: int = 2000, seed: int = 4) -> HardCase:
    v, f = _weld(_grid_quad((0.0, 0.0), (1.0, 1.0), n, 2, 0.0))
    rng = np.random.default_rng(seed)
    # Perpendicular rays at every grid vertex and edge midpoint (shared edges in a plane), t = 1.
    targets = np.concatenate([v, _edge_midpoints(v, f)])
    targets = targets[(targets[:, 0] > 0) & (targets[:, 0] < 1) & (targets[:, 1] > 0) & (targets[:, 1] < 1)]
    o1 = targets + [0.0, 0.0, 1.0]
    d1 = _signed_zero_variants(np.tile([0.0, 0.0, -1.0], (len(o1), 1)))
    o1 = np.concatenate([o1, o1])
    # Oblique rays from random directions above at random interior targets.
    tg = np.stack([rng.uniform(0.01, 0.99, random_rays), rng.uniform(0.01, 0.99, random_rays),
                   np.zeros(random_rays)], axis=1)
    dirs = rng.normal(size=(random_rays, 3))
    dirs[:, 2] = -np.abs(dirs[:, 2]) - 0.05
    o2 = tg - dirs
    # Parallel rays just above the plane (zero z component): must miss.
    k = 200
    o3 = np.stack([rng.uniform(-1, 2, k), rng.uniform(0, 1, k), np.full(k, 1e-7)], axis=1)
    az = rng.uniform(0, 2 * np.pi, k)
    d3 = np.stack([np.cos(az), np.sin(az), np.where(np.arange(k) % 2 == 0, 0.0, -0.0)], axis=1)
    # Rays lying in the plane (z = 0 exactly): oracle decides.
    o4 = o3.copy()
    o4[:, 2] = 0.0
    rays = _cat(_rays(o1, d1), _rays(o2, dirs), _rays(o3, d3), _rays(o4, d3))
    n1, n2 = len(o1), random_rays
    must_hit = np.concatenate([np.ones(n1 + n2, bool), np.zeros(2 * k, bool)])
    must_miss = np.concatenate([np.zeros(n1 + n2, bool), np.ones(k, bool), np.zeros(k, bool)])
    with np.errstate(divide="ignore", invalid="ignore"):
        t_exact = -rays.origins[:, 2].astype(np.float64) / rays.directions[:, 2].astype(np.float64)
    t_exact = np.where(must_hit, t_exact, np.nan)
    return HardCase("flat", _scene("flat", v, f), rays,
                    {"must_hit": must_hit, "must_miss": must_miss, "t_exact": t_exact},
                    "A flat scene (all triangles in z = 0, zero-thickness bounds): rays at its shared "
                    "vertices and edges, oblique rays, parallel rays 1e-7 above it (must miss) and "
                    "rays in its plane.", 4)


def duplicates(copies: int = 32, random_rays: int = 2000, seed: int = 5) -> HardCase:
    rng = np.random.default_rng(seed)
    base = _quad((0.0, 0.0), (1.0, 1.0), 2, 0.0)
    parts = [base] * copies  # exact duplicates (same vertices, separate faces)
    for _ in range(copies):  # overlapping coplanar copies, shifted in the plane
        sh = rng.uniform(-0.3, 0.3, 2)
        parts.append(_quad((sh[0], sh[1]), (1 + sh[0], 1 + sh[1]), 2, 0.0))
    for _ in range(copies):  # near-coplanar copies just below (never the closest hit from above)
        parts.append(_quad((0.0, 0.0), (1.0, 1.0), 2, -rng.uniform(1e-6, 1e-3)))
    tris = np.concatenate(parts)
    v = tris.reshape(-1, 3)
    f = np.arange(len(v), dtype=np.int32).reshape(-1, 3)  # unwelded: duplicates are separate triangles
    tg = np.stack([rng.uniform(0.05, 0.95, random_rays), rng.uniform(0.05, 0.95, random_rays),
                   np.zeros(random_rays)], axis=1)
    dirs = rng.normal(size=(random_rays, 3))
    dirs[:, 2] = -np.abs(dirs[:, 2]) - 0.1
    rays = _rays(tg - dirs, dirs)
    t_exact = -rays.origins[:, 2].astype(np.float64) / rays.directions[:, 2].astype(np.float64)
    return HardCase("duplicates", _scene("duplicates", v, f), rays,
                    {"must_hit": np.ones(random_rays, bool), "t_exact": t_exact},
                    f"{copies} exact duplicates of a quad, {copies} overlapping coplanar shifted "
                    f"copies and {copies} near-coplanar copies below; rays from above (t from the "
                    "plane; which duplicate wins is a tie).", 4)


# --------------------------------------------------------------------------- case 5: degenerate


def degenerate(random_rays: int = 2000, seed: int = 6) -> HardCase:
    rng = np.random.default_rng(seed)
    # The background is far larger than anything the rays can reach, so every ray must hit.
    background = _quad((-100.0, -100.0), (100.0, 100.0), 2, -1.0)
    bad = []
    for i in range(16):
        c = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8), 0.0])
        bad.append([c, c, c])  # zero area: three equal vertices
        phi = rng.uniform(0, 2 * np.pi)
        dirv = np.array([np.cos(phi), np.sin(phi), 0.0])
        bad.append([c, c + dirv * 0.3, c + dirv * 0.7])  # collinear in float64, ~1e-8 area in float32
        q = np.round(c * 64) / 64  # dyadic: exactly collinear (zero area) in float32 too
        step = np.array([[0.25, 0, 0], [0, 0.25, 0], [0.25, 0.25, 0], [0.25, -0.125, 0]])[i % 4]
        bad.append([q, q + step, q + 3 * step])
        bad.append([c, c + dirv * 0.5, c + dirv * 0.5])  # two equal vertices
        e = np.array([1.0, 0.0, 0.0]) * 0.5
        bad.append([c, c + e, c + 0.5 * e + [0.0, 0.5e-7, 0.0]])  # sliver, aspect 1e-7
        bad.append([c, c + [0.0, 0.5, 0.0], c + [0.3e-7, 0.25, 1e-7]])  # sliver, tilted
    tris = np.concatenate([background, np.array(bad)])
    v = tris.reshape(-1, 3)
    f = np.arange(len(v), dtype=np.int32).reshape(-1, 3)
    bad = np.array(bad)
    # Rays straight down at the degenerate triangles' vertices and centroids, plus random rays.
    pts = np.concatenate([bad.reshape(-1, 3), bad.mean(axis=1)])
    o1 = pts + [0.0, 0.0, 1.0]
    d1 = _signed_zero_variants(np.tile([0.0, 0.0, -1.0], (len(o1), 1)))
    o1 = np.concatenate([o1, o1])
    tg = np.stack([rng.uniform(-1.2, 1.2, random_rays), rng.uniform(-1.2, 1.2, random_rays),
                   np.zeros(random_rays)], axis=1)
    dirs = rng.normal(size=(random_rays, 3)) * [0.3, 0.3, 1.0]
    dirs[:, 2] = -np.abs(dirs[:, 2]) - 0.2
    rays = _cat(_rays(o1, d1), _rays(tg - dirs, dirs))
    return HardCase("degenerate", _scene("degenerate", v, f), rays, {"must_hit": np.ones(len(rays), bool)},
                    "Zero-area, exactly collinear, nearly collinear (float32-rounded), repeated-vertex "
                    "and 1e-7-aspect sliver triangles above a "
                    "background quad; rays at their vertices and centroids (must hit: the background "
                    "is behind them).", 5)


# --------------------------------------------------------------------------- case 6: precision loss


def transformed_sphere(translate: float = 0.0, scale: float = 1.0, level: int = 3, n_rays: int = 2000,
                       seed: int = 7) -> HardCase:
    """The same unit icosphere scaled by ``scale`` and moved to (1, 1, 1) * ``translate``.

    Built in float64, then stored float32: at 1e7 the vertices round to whole units (the mesh is
    visibly destroyed), which is exactly the float32 precision loss being measured. The oracle
    intersects the same float32 mesh, so t errors are the renderer's arithmetic, not the storage.
    """
    v, f = icosphere(level)
    c = np.full(3, float(translate))
    rng = np.random.default_rng(seed)
    k = n_rays // 2
    # From inside: the origin within half the radius of the centre, random directions.
    o_in = c + scale * 0.5 * rng.uniform(-1, 1, (k, 3))
    d_in = rng.normal(size=(k, 3))
    # From outside: three radii out, aimed at points inside the sphere.
    dirs = rng.normal(size=(n_rays - k, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    o_out = c + 3.0 * scale * dirs
    d_out = (c + 0.7 * scale * rng.uniform(-1, 1, (n_rays - k, 3))) - o_out
    rays = _cat(_rays(o_in, d_in), _rays(o_out, d_out))
    # The answer before float32 storage: the unrounded rays against the unrounded mesh, so the
    # growth of (renderer t - ideal t) with translation is the float32 precision loss itself.
    t_ideal = ideal_closest_t(np.concatenate([o_in, o_out]), np.concatenate([d_in, d_out]), v * scale + c, f)
    # A closed mesh is still closed after rounding, but at 1e7 the rounded centre need not be
    # inside the collapsed mesh: claim "must hit" only while the sphere keeps its shape.
    keeps_shape = scale / max(abs(translate), 1e-30) > 1e-6
    must = np.concatenate([np.full(k, keeps_shape), np.zeros(n_rays - k, bool)])
    name = f"sphere_t{translate:.0e}_s{scale:.0e}".replace("+", "")
    return HardCase(name, _scene(name, v * scale + c, f), rays, {"must_hit": must, "t_ideal": t_ideal},
                    f"Unit icosphere scaled by {scale:g} and translated by {translate:g}: half the "
                    "rays from inside (must hit while the mesh keeps its shape), half from outside.", 6)


# --------------------------------------------------------------------------- case 7: shadow acne


SHADOW_GAP = 0.2  # plate height above the floor, in scene units (times ``scale``)
SHADOW_LIGHT_Z = 1.0


def shadow(translate: float = 0.0, scale: float = 1.0, n: int = 48, seed: int = 8) -> HardCase:
    """Floor [-1, 1]^2 (8 x 8 grid) at z = 0, a plate [-0.5, 0.5]^2 at z = 0.2, light at z = 1.

    Scaled by ``scale`` and moved by (1, 1, 1) * ``translate``. Primary rays start between floor
    and plate and go straight down; their hits are the floor points (x, y, 0). The shadow ray
    from (x, y) is blocked by the plate exactly when |x|, |y| < 0.5 / (1 - gap / light_z) (closed
    form); points within 3 % of that boundary are left out so rounding cannot decide it.

    Acne (false block) comes from a shadow origin left below the floor; a leak (false pass) from
    an offset so large that the origin jumps over the plate (a fixed 1e-4 at scale 1e-4).
    """
    c = np.full(3, float(translate))
    tris = np.concatenate([_grid_quad((-1.0, -1.0), (1.0, 1.0), 8, 2, 0.0),
                           _quad((-0.5, -0.5), (0.5, 0.5), 2, SHADOW_GAP)])
    v = (tris.reshape(-1, 3) * scale + c)
    v32, f = _weld(v)
    f = f.astype(np.int32)
    light_pos = c + scale * np.array([0.0, 0.0, SHADOW_LIGHT_Z])
    light = PointLight(light_pos, exposure_intensity(light_pos, c))
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.95, 0.95, (n * n, 2))
    edge = 0.5 / (1.0 - SHADOW_GAP / SHADOW_LIGHT_Z)
    keep = np.all(np.abs(np.abs(xy) - edge) > 0.03, axis=1)
    xy = xy[keep]
    blocked = np.all(np.abs(xy) < edge, axis=1)
    o = np.concatenate([xy, np.full((len(xy), 1), 0.5 * SHADOW_GAP)], axis=1) * scale + c
    d = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    rays = _rays(o, d)
    name = f"shadow_t{translate:.0e}_s{scale:.0e}".replace("+", "")
    scene = _scene(name, v32.astype(F32), f, lights=(light,))
    return HardCase(name, scene, rays, {"must_hit": np.ones(len(xy), bool), "shadow_blocked": blocked},
                    f"Shadow rays from a floor under a plate (gap {SHADOW_GAP * scale:g}), scene scale "
                    f"{scale:g}, translated by {translate:g}: acne and leak rates per offset method.",
                    7, kind="shadow")


# --------------------------------------------------------------------------- case 8: inside, windows


def inside_windows(n_grid: int = 8, random_rays: int = 2000, seed: int = 9) -> HardCase:
    """Quads at z = 1, 2, 3, 4 inside a closed cube [-8, 8]^3; rays along +z from z = 0.

    t windows select which quad is hit: [0, inf] -> 1, [1.5, inf] -> 2, [2.5, 3.5] -> 3,
    [4.5, inf] -> 8 (the enclosing cube), [0, 0.5] and [1.001, 1.999] -> miss. Random rays from
    random points inside the cube must hit.
    """
    cv, cf = grid_cube(2, 8.0)
    quads = np.concatenate([_quad((-1.0, -1.0), (1.0, 1.0), 2, z) for z in (1.0, 2.0, 3.0, 4.0)])
    tris = np.concatenate([cv[cf], quads])
    v, f = _weld(tris)
    g = (np.arange(n_grid) + 0.5) / n_grid * 1.8 - 0.9
    xs, ys = np.meshgrid(g, g, indexing="ij")
    o = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    d = _signed_zero_variants(np.tile([0.0, 0.0, 1.0], (len(o), 1)))
    o = np.concatenate([o, o])
    windows = [((0.0, np.inf), 1.0), ((1.5, np.inf), 2.0), ((2.5, 3.5), 3.0), ((4.5, np.inf), 8.0),
               ((0.0, 0.5), None), ((1.001, 1.999), None)]
    parts, must_hit, must_miss, texact = [], [], [], []
    for (lo, hi), t in windows:
        parts.append(_rays(o, d, lo, hi))
        must_hit.append(np.full(len(o), t is not None))
        must_miss.append(np.full(len(o), t is None))
        texact.append(np.full(len(o), np.nan if t is None else t))
    rng = np.random.default_rng(seed)
    o2 = rng.uniform(-7, 7, (random_rays, 3))
    d2 = rng.normal(size=(random_rays, 3))
    parts.append(_rays(o2, d2))
    must_hit.append(np.ones(random_rays, bool))
    must_miss.append(np.zeros(random_rays, bool))
    texact.append(np.full(random_rays, np.nan))
    rays = _cat(*parts)
    return HardCase("inside_windows", _scene("inside_windows", v, f), rays,
                    {"must_hit": np.concatenate(must_hit), "must_miss": np.concatenate(must_miss),
                     "t_exact": np.concatenate(texact)},
                    "Rays starting inside the scene bounds and inside a closed cube; tmin/tmax windows "
                    "that exclude the nearest hits (exact t of the quad each window selects).", 8)


# --------------------------------------------------------------------------- registry


HARD_CASES: dict[str, Callable[..., HardCase]] = {
    "edges_cube": edges_cube,
    "edges_sphere": edges_sphere,
    "needle_fan": needle_fan,
    "axis_aligned": axis_aligned,
    "grazing": grazing,
    "split_plane": split_plane,
    "flat": flat,
    "duplicates": duplicates,
    "degenerate": degenerate,
    "sphere_t0_s1": functools.partial(transformed_sphere, 0.0, 1.0),
    "sphere_t1e3": functools.partial(transformed_sphere, 1e3, 1.0),
    "sphere_t1e5": functools.partial(transformed_sphere, 1e5, 1.0),
    "sphere_t1e7": functools.partial(transformed_sphere, 1e7, 1.0),
    "sphere_s1e-6": functools.partial(transformed_sphere, 0.0, 1e-6),
    "sphere_s1e6": functools.partial(transformed_sphere, 0.0, 1e6),
    "shadow_unit": functools.partial(shadow, 0.0, 1.0),
    "shadow_t1e3": functools.partial(shadow, 1e3, 1.0),
    "shadow_t5e3": functools.partial(shadow, 5e3, 1.0),
    "shadow_t1e4": functools.partial(shadow, 1e4, 1.0),
    "shadow_s1e-4": functools.partial(shadow, 0.0, 1e-4),
    "shadow_s1e3": functools.partial(shadow, 0.0, 1e3),
    "inside_windows": inside_windows,
}


@functools.lru_cache(maxsize=None)
def get_case(name: str) -> HardCase:
    """The hard case ``name`` with default parameters (cached: cases are deterministic)."""
    if name not in HARD_CASES:
        raise KeyError(f"hard case {name!r} is not defined (known: {', '.join(HARD_CASES)})")
    case = HARD_CASES[name]()
    return case if case.name == name else _renamed(case, name)


def _renamed(case: HardCase, name: str) -> HardCase:
    import dataclasses

    return dataclasses.replace(case, name=name, scene=case.scene.replace(name=name))


def rays_for(scene_or_case: str) -> CaseRays:
    """The ray set of a hard case, by case name or generator spec ``"hardcase:NAME"``."""
    name = scene_or_case.split(":", 1)[1] if scene_or_case.startswith("hardcase:") else scene_or_case
    return get_case(name).rays


def scene_for(scene_or_case: str) -> Scene:
    """The scene of a hard case, by case name or generator spec ``"hardcase:NAME"``."""
    name = scene_or_case.split(":", 1)[1] if scene_or_case.startswith("hardcase:") else scene_or_case
    return get_case(name).scene
