"""Ray sets: rays made to find where a structure or a triangle test is fast but wrong.

    rays_for(scene, kind, count, seed) -> RayBatch

Camera rays of a real mesh almost never pass exactly through an edge or a vertex, so on them
every renderer agrees with the float64 oracle and speed against error has nothing to plot. A
suite's ``rays.sets`` adds these sets beside the camera's rays; each is traced by every renderer
and compared with the suite's reference, as its own cells (``ray_set`` column).

Kinds (every set is deterministic: the same scene, kind, count and seed give the same rays
bit for bit, from ``numpy.random.default_rng([seed, kind index])``):

- ``vertices``: from the camera's eye towards mesh vertices (those some triangle uses, drawn
  uniformly, without replacement while there are enough), unit directions. The ray meets the
  vertex itself (up to the float32 rounding of its direction), where a fan of triangles meets
  at one point: every one of them sees the ray on its boundary, where a float32 edge test
  (Möller–Trumbore's barycentrics, computed per triangle with their own rounding) can reject
  it in all of them, and the ray passes through the surface (a false miss).
- ``edges``: from the eye through a point drawn uniformly on a triangle edge (the point
  computed in float64, then the direction rounded once). Edges shared by exactly two triangles
  are preferred (drawn from them alone when the mesh has any): a ray through a shared edge of a
  closed surface must hit one of its two triangles, and a test that is not watertight rejects
  it in both about as often as it accepts it in both (a crack, or a double hit).
- ``grazing``: towards a point drawn uniformly on the surface (area-weighted), arriving at an
  angle of 10^-4 to 10^-1.5 rad (log-uniform) above the triangle's plane, from a direction
  drawn uniformly in that plane; the origin is where the ray enters the scene's bounding box
  (enlarged by 1 %). At grazing incidence the triangle test's determinant is tiny, so float32
  t and barycentrics are ill-conditioned, and the ray runs nearly parallel to the surface
  through many nodes and leaves: the costliest and least accurate rays a structure meets.
- ``random``: the incoherent workload of a diffuse bounce: from a point drawn uniformly on the
  surface (area-weighted), on the side the triangle's winding faces (outward on consistently
  oriented meshes), into the cosine-weighted hemisphere around its normal. The origin is moved
  off the surface by the scale-aware offset of the shadow rays
  (``harness.pipeline.offset_origins``: 256 float32 ULPs of the triangle's coordinates), so
  self-intersection is the renderer's error, not the set's. Neighbouring rays share neither
  origin nor direction: packets and caches do not help, which is where structures differ most.
- ``ao``: ambient-occlusion rays, the short incoherent queries of a renderer's occlusion pass:
  made as ``random`` (area-weighted surface points, front side, cosine-weighted hemisphere,
  scale-aware offset origins; its own random stream, so other points), with ``tmax`` =
  ``AO_TMAX_FRACTION`` (5 %) of the scene's extent (its bounding box's diagonal). Most rays end
  at tmax near where they start, so a structure is timed on how fast it culls what lies beyond
  tmax, not on long flights through the scene. A hit within tmax is an occluded ray: the
  harness traces the set with ``intersect`` like every set, so its hit mismatch is the
  occlusion mismatch and its t error that of the closest occluder. 5 % was chosen as a local
  radius (about a tenth of a mesh's width) that still meets neighbouring geometry in creases;
  a radius of the whole scene would make the set ``random`` again.

Choices and reasons: directions are unit (like camera rays), so t is a world distance and every
renderer's tolerances see the rays they were written for; unnormalised directions (t = 1 at the
vertex) were rejected for that reason. Degenerate (zero-area) triangles are never drawn: they
have no plane to graze or normal to bounce from.
"""
from __future__ import annotations

import numpy as np

from harness.contract import RayBatch
from scenes.model import Scene

KINDS = ("vertices", "edges", "grazing", "random", "ao")
AO_TMAX_FRACTION = 0.05  # ao rays end at this fraction of the scene box's diagonal
GRAZING_LOG10_RAD = (-4.0, -1.5)  # elevation above the triangle's plane, log-uniform
BOX_MARGIN = 0.01  # the grazing rays start on the scene box enlarged by this fraction of its size


def _rng(kind: str, seed: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), KINDS.index(kind)])


def _unit(d: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return d / np.where(n > 0, n, 1.0)


def _batch(origins: np.ndarray, directions: np.ndarray, tmax: float = np.inf) -> RayBatch:
    n = len(origins)
    return RayBatch(np.ascontiguousarray(origins, np.float32),
                    np.ascontiguousarray(_unit(np.asarray(directions, np.float64)), np.float32),
                    np.zeros(n, np.float32), np.full(n, tmax, np.float32))


def _draw(rng: np.random.Generator, n: int, count: int) -> np.ndarray:
    """``count`` indices into ``range(n)``: distinct while n allows, else with repetition."""
    return rng.choice(n, size=count, replace=count > n)


def _from_eye(scene: Scene, points: np.ndarray) -> RayBatch:
    eye = np.asarray(scene.camera.eye, np.float64)
    origins = np.broadcast_to(eye, points.shape)
    return _batch(origins, points - eye[None, :])


def _areas_normals(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    tri = scene.vertices[scene.faces].astype(np.float64)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(cross, axis=1)
    return 0.5 * length, cross / np.where(length > 0, length, 1.0)[:, None]


def _surface_points(scene: Scene, rng: np.random.Generator, count: int):
    """Area-weighted points on the surface: (triangle index (K,), points (K, 3) float64,
    unit normals (K, 3) float64 by winding)."""
    area, normal = _areas_normals(scene)
    total = area.sum()
    if not total > 0:
        raise ValueError(f"{scene.name}: every triangle is degenerate; no surface to draw rays from")
    prim = rng.choice(len(area), size=count, p=area / total)
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    b0, b1, b2 = 1.0 - s, s * (1.0 - r2), s * r2  # uniform on the triangle
    tri = scene.vertices[scene.faces[prim]].astype(np.float64)
    p = b0[:, None] * tri[:, 0] + b1[:, None] * tri[:, 1] + b2[:, None] * tri[:, 2]
    return prim, p, normal[prim]


def _tangent_frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing each unit normal of ``n`` (K, 3) to an orthonormal frame
    (Duff et al. 2017, "Building an Orthonormal Basis, Revisited")."""
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t1 = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=1)
    t2 = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return t1, t2


def _face_sides(scene: Scene) -> np.ndarray:
    """(F,) int8: +1 where the eye is on the side a triangle's winding faces, -1 on the other,
    0 for a degenerate triangle or one whose plane holds the eye. Constant over each triangle,
    since the eye's signed distance to a plane does not depend on the point of the plane."""
    _, normal = _areas_normals(scene)
    eye = np.asarray(scene.camera.eye, np.float64)
    v0 = scene.vertices[scene.faces[:, 0]].astype(np.float64)
    return np.sign(np.einsum("ij,ij->i", normal, eye[None, :] - v0)).astype(np.int8)


def mesh_edges(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique undirected edges (E, 2) int64 (vertex indices, sorted per row), how many
    triangles use each (E,), and for every edge used by exactly two triangles those two (E, 2)
    int64 (-1 elsewhere)."""
    f = np.asarray(scene.faces, np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e.sort(axis=1)
    edges, inverse, uses = np.unique(e, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    face_of = np.tile(np.arange(len(f)), 3)
    order = np.argsort(inverse, kind="stable")
    start = np.concatenate([[0], np.cumsum(uses)[:-1]])
    pair = np.full((len(edges), 2), -1, np.int64)
    two = uses == 2
    pair[two, 0] = face_of[order[start[two]]]
    pair[two, 1] = face_of[order[start[two] + 1]]
    return edges, uses, pair


def vertex_rays(scene: Scene, count: int, seed: int = 0) -> RayBatch:
    """Rays from the eye through ``count`` mesh vertices (see the module docstring)."""
    faces = np.asarray(scene.faces, np.int64)
    used = np.unique(faces)
    edges, uses, _ = mesh_edges(scene)
    side = _face_sides(scene).astype(np.int64)
    n_v = len(scene.vertices)
    lo, hi = np.full(n_v, 2, np.int64), np.full(n_v, -2, np.int64)
    for k in range(3):
        np.minimum.at(lo, faces[:, k], side)
        np.maximum.at(hi, faces[:, k], side)
    closed = np.ones(n_v, bool)
    closed[edges[uses != 2].reshape(-1)] = False
    one_sided = used[closed[used] & (lo[used] == hi[used]) & (lo[used] != 0)]
    pool = one_sided if len(one_sided) else used
    pick = pool[_draw(_rng("vertices", seed), len(pool), count)]
    return _from_eye(scene, scene.vertices[pick].astype(np.float64))


def edge_rays(scene: Scene, count: int, seed: int = 0) -> RayBatch:
    """Rays from the eye through points on triangle edges, shared one-sided ones preferred."""
    rng = _rng("edges", seed)
    edges, uses, pair = mesh_edges(scene)
    a, b = scene.vertices[edges[:, 0]].astype(np.float64), scene.vertices[edges[:, 1]].astype(np.float64)
    keep = np.any(a != b, axis=1)  # a zero-length edge is a vertex, not an edge
    side = _face_sides(scene)
    shared = keep & (uses == 2)
    one_sided = shared.copy()
    one_sided[shared] = (side[pair[shared, 0]] == side[pair[shared, 1]]) & (side[pair[shared, 0]] != 0)
    pool = next((np.flatnonzero(m) for m in (one_sided, shared, keep) if m.any()), None)
    if pool is None:
        raise ValueError(f"{scene.name}: no edge of non-zero length to aim at")
    pick = pool[_draw(rng, len(pool), count)]
    s = rng.random(count)[:, None]
    return _from_eye(scene, a[pick] + s * (b[pick] - a[pick]))


def grazing_rays(scene: Scene, count: int, seed: int = 0) -> RayBatch:
    """Rays nearly tangent to the surface at points drawn on it (see the module docstring)."""
    rng = _rng("grazing", seed)
    _, p, n = _surface_points(scene, rng, count)
    t1, t2 = _tangent_frame(n)
    phi = rng.random(count) * 2.0 * np.pi
    elev = 10.0 ** rng.uniform(*GRAZING_LOG10_RAD, size=count)
    # Arriving from the front side (d · n < 0) at elevation ``elev`` above the plane.
    along = np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2
    d = np.cos(elev)[:, None] * along - np.sin(elev)[:, None] * n
    lo, hi = (np.asarray(x, np.float64) for x in scene.bounds())
    pad = BOX_MARGIN * np.maximum(hi - lo, 1e-30).max()
    lo, hi = lo - pad, hi + pad
    # Distance back along -d from p to the box's boundary: the smallest positive slab exit.
    with np.errstate(divide="ignore", invalid="ignore"):
        back = np.where(-d > 0, (hi - p) / -d, np.where(-d < 0, (lo - p) / -d, np.inf))
    dist = np.min(back, axis=1)
    return _batch(p - dist[:, None] * d, d)


def _hemisphere_rays(scene: Scene, rng: np.random.Generator, count: int) -> tuple[np.ndarray, np.ndarray]:
    """(origins, directions) (K, 3) float64: area-weighted surface points on their winding's
    side, offset scale-aware, into the cosine-weighted hemisphere about the normal."""
    from harness import pipeline

    prim, p, n = _surface_points(scene, rng, count)
    t1, t2 = _tangent_frame(n)
    r1, r2 = rng.random(count), rng.random(count)
    radius, phi = np.sqrt(r1), 2.0 * np.pi * r2  # Malley's method: a disc lifted to the hemisphere
    z = np.sqrt(np.maximum(0.0, 1.0 - r1))
    d = (radius * np.cos(phi))[:, None] * t1 + (radius * np.sin(phi))[:, None] * t2 + z[:, None] * n
    scale = np.abs(scene.vertices[scene.faces[prim]].astype(np.float64)).max(axis=(1, 2))
    return pipeline.offset_origins(p, n, "scale-aware", scale=scale), d


def random_rays(scene: Scene, count: int, seed: int = 0) -> RayBatch:
    """Diffuse-bounce rays: surface points, cosine hemisphere, scale-aware offset origins."""
    return _batch(*_hemisphere_rays(scene, _rng("random", seed), count))


def ao_tmax(scene: Scene) -> float:
    """The ao rays' tmax: ``AO_TMAX_FRACTION`` of the diagonal of the scene's bounding box."""
    lo, hi = (np.asarray(x, np.float64) for x in scene.bounds())
    return float(AO_TMAX_FRACTION * np.linalg.norm(hi - lo))


def ao_rays(scene: Scene, count: int, seed: int = 0) -> RayBatch:
    """Ambient-occlusion rays: the ``random`` construction, ending at ``ao_tmax(scene)``."""
    return _batch(*_hemisphere_rays(scene, _rng("ao", seed), count), tmax=ao_tmax(scene))


_MAKERS = {"vertices": vertex_rays, "edges": edge_rays, "grazing": grazing_rays, "random": random_rays,
           "ao": ao_rays}


def rays_for(scene: Scene, kind: str, count: int, seed: int = 0) -> RayBatch:
    """The ``count`` rays of ray set ``kind`` (one of ``KINDS``) on ``scene``, from ``seed``.

    Returns a RayBatch: origins and unit directions (N, 3) float32, tmin 0, tmax inf (``ao``:
    ``ao_tmax(scene)``), no image layout (``width`` 0)."""
    if kind not in _MAKERS:
        raise ValueError(f"ray set kind: expected one of {', '.join(KINDS)}, got {kind!r}")
    if int(count) < 1:
        raise ValueError(f"ray set {kind}: expected count ≥ 1, got {count!r}")
    return _MAKERS[kind](scene, int(count), int(seed))
