"""Small scenes with known answers for the conformance checks (``harness.testing.checks``).

Built directly from ``scenes.model.Scene`` so the suite does not depend on the generators it is
partly meant to validate; the Cornell box and the blob come from ``scenes.library`` when it
exists (they are the scenes the issues name) and from the local stand-ins below otherwise.
Every function is deterministic and cached: the oracle's reference hits are cached per scene.
"""
from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from scenes.model import Camera, PointLight, Scene

# The real-mesh check's folder: $RAYBENCH_MESHES, else ``../shared/meshes`` beside a source
# checkout (an installed package has no such folder, and the check then skips with the path).
REPO = Path(__file__).resolve().parents[2]
MESHES = Path(os.environ["RAYBENCH_MESHES"]) if os.environ.get("RAYBENCH_MESHES") else REPO.parent / "shared" / "meshes"


def _scene(name, vertices, faces, camera, albedo=(0.7, 0.7, 0.7), lights=None) -> Scene:
    v = np.asarray(vertices, np.float32)
    if lights is None:
        lo, hi = v.min(axis=0), v.max(axis=0)
        top = (lo + hi) / 2 + np.array([0.3, 1.0, 0.6]) * (hi - lo).max()
        lights = (PointLight(top, 4.0 * float((hi - lo).max()) ** 2),)
    return Scene(name, v, np.asarray(faces, np.int32), albedo, camera, lights)


def _quad(v0, v1, v2, v3):
    """A planar quad as 4 vertices and the 2 triangles (v0 v1 v2), (v0 v2 v3)."""
    return [v0, v1, v2, v3], [(0, 1, 2), (0, 2, 3)]


def _mesh_from_quads(quads):
    verts, faces = [], []
    for q in quads:
        vs, fs = _quad(*q)
        base = len(verts)
        verts.extend(vs)
        faces.extend([(a + base, b + base, c + base) for a, b, c in fs])
    return np.asarray(verts, np.float64), np.asarray(faces, np.int32)


@functools.lru_cache(maxsize=None)
def stairs(steps: int = 6) -> Scene:
    """A staircase along +x: step k has its tread at y = k + 1 over x in [k, k+1], z in [0, 4].

    Analytic answers: a ray straight down (direction (0, -1, 0)) from (x, h, z) with x in
    (k, k+1) hits the tread of step k at t = h - (k + 1).
    """
    quads = []
    for k in range(steps):
        y = float(k + 1)
        quads.append(((k, y, 0), (k, y, 4), (k + 1, y, 4), (k + 1, y, 0)))        # tread
        quads.append(((k, y - 1, 0), (k, y - 1, 4), (k, y, 4), (k, y, 0)))        # riser
    v, f = _mesh_from_quads(quads)
    cam = Camera(eye=(-4.0, steps + 4.0, 9.0), look_at=(steps / 2, steps / 2, 2.0))
    return _scene("stairs", v, f, cam)


@functools.lru_cache(maxsize=None)
def grid_cube(half: int = 4) -> Scene:
    """Closed cube [-half, half]^3, every face a grid of unit quads split along alternating
    diagonals; all vertices have integer coordinates, so rays aimed at vertices, edges and
    diagonal midpoints can be written exactly in float32."""
    n = 2 * half
    verts: dict[tuple, int] = {}
    faces = []

    def vid(p):
        p = tuple(int(c) for c in p)
        if p not in verts:
            verts[p] = len(verts)
        return verts[p]

    for axis in range(3):
        for side in (-half, half):
            a1, a2 = (axis + 1) % 3, (axis + 2) % 3
            for i in range(n):
                for j in range(n):
                    def pt(di, dj):
                        p = [0, 0, 0]
                        p[axis] = side
                        p[a1] = -half + i + di
                        p[a2] = -half + j + dj
                        return vid(p)
                    q = [pt(0, 0), pt(1, 0), pt(1, 1), pt(0, 1)]
                    if side < 0:
                        q = q[::-1]
                    if (i + j) % 2 == 0:
                        faces += [(q[0], q[1], q[2]), (q[0], q[2], q[3])]
                    else:
                        faces += [(q[0], q[1], q[3]), (q[1], q[2], q[3])]
    v = np.zeros((len(verts), 3))
    for p, i in verts.items():
        v[i] = p
    cam = Camera(eye=(2.5 * half, 1.8 * half, 3.0 * half), look_at=(0, 0, 0))
    return _scene("grid-cube", v, np.asarray(faces, np.int32), cam)


def icosphere(subdiv: int = 2, radius: float = 1.0, bumps: float = 0.0, seed: int = 0) -> tuple:
    """(vertices (n,3) float64, faces (m,3) int32) of a closed icosphere, 20·4^subdiv triangles,
    radially displaced by ``bumps`` (a few seeded low-frequency waves) when non-zero."""
    g = (1.0 + 5 ** 0.5) / 2
    v = [(-1, g, 0), (1, g, 0), (-1, -g, 0), (1, -g, 0), (0, -1, g), (0, 1, g), (0, -1, -g), (0, 1, -g),
         (g, 0, -1), (g, 0, 1), (-g, 0, -1), (-g, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
         (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5),
         (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    verts = [np.array(p, float) / np.linalg.norm(p) for p in v]
    faces = list(f)
    for _ in range(subdiv):
        cache: dict = {}

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                p = verts[a] + verts[b]
                verts.append(p / np.linalg.norm(p))
                cache[key] = len(verts) - 1
            return cache[key]
        nf = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            nf += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = nf
    p = np.asarray(verts)
    if bumps:
        rng = np.random.default_rng(seed)
        r = np.ones(len(p))
        for _ in range(6):
            k = rng.normal(size=3) * 3.0
            r += bumps * np.sin(p @ k + rng.uniform(0, 2 * np.pi)) / 6
        p = p * r[:, None]
    return p * radius, np.asarray(faces, np.int32)


@functools.lru_cache(maxsize=None)
def soup(n: int = 400, seed: int = 12345) -> Scene:
    """Random small triangles in [-1, 1]^3 (seeded): overlaps, all orientations."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(-1, 1, (n, 1, 3))
    v = (c + rng.normal(0, 0.15, (n, 3, 3))).reshape(-1, 3)
    return _scene("soup", v, np.arange(3 * n, dtype=np.int32).reshape(-1, 3),
                  Camera(eye=(0.3, 0.4, 4.0), look_at=(0, 0, 0)))


@functools.lru_cache(maxsize=None)
def layers(k: int = 4) -> Scene:
    """``k`` parallel squares z = 1, 2, ..., k over x, y in [-2, 2]: a ray along +z from z = 0
    hits layer j at t = j, so a [tmin, tmax] window selects a known layer."""
    quads = [((-2, -2, z), (2, -2, z), (2, 2, z), (-2, 2, z)) for z in range(1, k + 1)]
    v, f = _mesh_from_quads(quads)
    return _scene("layers", v, f, Camera(eye=(0.5, 0.3, -3.0), look_at=(0, 0, 1)))


def _library():
    try:
        from scenes import library
    except ImportError:
        return None
    return library if hasattr(library, "build_scene") else None


@functools.lru_cache(maxsize=None)
def cornell() -> Scene:
    """The paper's Cornell box from ``scenes.library``, or a local stand-in (box + 2 blocks)."""
    lib = _library()
    if lib is not None:
        return lib.build_scene(generator="cornell")
    quads = [((0, 0, 0), (0, 0, 5), (5, 0, 5), (5, 0, 0)),       # floor
             ((0, 5, 0), (5, 5, 0), (5, 5, 5), (0, 5, 5)),       # ceiling
             ((0, 0, 0), (5, 0, 0), (5, 5, 0), (0, 5, 0)),       # back
             ((0, 0, 0), (0, 5, 0), (0, 5, 5), (0, 0, 5)),       # left
             ((5, 0, 0), (5, 0, 5), (5, 5, 5), (5, 5, 0))]       # right
    for (x0, z0, s, h) in ((1.0, 2.6, 1.4, 1.4), (2.7, 0.8, 1.5, 3.0)):
        x1, z1 = x0 + s, z0 + s
        quads += [((x0, h, z0), (x0, h, z1), (x1, h, z1), (x1, h, z0)),
                  ((x0, 0, z1), (x1, 0, z1), (x1, h, z1), (x0, h, z1)),
                  ((x0, 0, z0), (x0, h, z0), (x1, h, z0), (x1, 0, z0)),
                  ((x0, 0, z0), (x0, 0, z1), (x0, h, z1), (x0, h, z0)),
                  ((x1, 0, z0), (x1, h, z0), (x1, h, z1), (x1, 0, z1))]
    v, f = _mesh_from_quads(quads)
    return _scene("cornell-local", v, f, Camera(eye=(2.5, 2.5, 13.0), look_at=(2.5, 2.5, 0.0), fov_deg=40),
                  lights=(PointLight((2.5, 4.99, 2.5), 20.0),))


@functools.lru_cache(maxsize=None)
def blob() -> Scene:
    """A ~5k-triangle displaced sphere: ``scenes.library`` "blob", else a local icosphere."""
    lib = _library()
    if lib is not None and "blob" in getattr(lib, "GENERATORS", {}):
        return lib.build_scene(generator="blob", triangles=5000)
    v, f = icosphere(subdiv=4, bumps=0.3, seed=7)  # 5120 triangles
    return _scene("blob-local", v, f, Camera(eye=(0.4, 0.7, 3.6), look_at=(0, 0, 0)))


def real_mesh_path() -> Path | None:
    p = MESHES / "bunny.ply"
    return p if p.exists() else None


@functools.lru_cache(maxsize=None)
def bunny() -> Scene:
    """``../shared/meshes/bunny.ply`` (69k triangles) with its default camera."""
    from scenes.loaders import load_mesh

    return load_mesh(real_mesh_path())
