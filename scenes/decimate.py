"""Quadric decimation of a scene to a target triangle count (fast-simplification).

Choices and reasons:

- Quadric error metric edge collapse (Garland & Heckbert, via ``fast_simplification``): keeps
  the shape of scanned meshes at any reduction, so a user's own dragon gives the paper's
  tiny/small/medium/large variants from one file.
- Coincident vertices are merged first (exact float equality): decimation works on shared
  edges, and triangle soups or per-face-vertex files (STL) would otherwise not decimate at all.
- fast-simplification lands near, not on, the requested count; when it misses by more than
  `TOLERANCE` the target is corrected proportionally and the original is decimated again (at
  most `MAX_TRIES` times); if it still misses, that is a `UserError` naming both counts.
- Camera, lights and ambient are kept (the framing does not change visibly). A uniform albedo
  is kept; per-triangle albedo is carried over from the original triangle with the nearest
  centroid.
"""
from __future__ import annotations

import numpy as np

from scenes.errors import UserError
from scenes.model import Scene

TOLERANCE = 0.02
MAX_TRIES = 4


def _merge_vertices(vertices: np.ndarray, faces: np.ndarray):
    uniq, inverse = np.unique(vertices, axis=0, return_inverse=True)
    return uniq, inverse.reshape(-1)[faces]


def decimate(scene: Scene, target: int) -> Scene:
    """A copy of ``scene`` with about ``target`` triangles (within 2 %), same camera and lights.

    target : int, 1 <= target < scene.n_triangles.
    """
    if isinstance(target, bool) or not isinstance(target, (int, np.integer)) or target < 1:
        raise UserError(f"{scene.name}: decimate target must be a positive integer, got {target!r}.")
    target = int(target)
    if target >= scene.n_triangles:
        raise UserError(f"{scene.name}: cannot decimate {scene.n_triangles} triangles up to "
                        f"{target}. Choose a target below {scene.n_triangles} or drop 'decimate'.")
    import fast_simplification

    verts, faces = _merge_vertices(scene.vertices.astype(np.float64), scene.faces)
    ask = target
    for _ in range(MAX_TRIES):
        new_v, new_f = fast_simplification.simplify(verts, faces.astype(np.int32), target_count=ask)
        got = len(new_f)
        if got > 0 and abs(got - target) <= TOLERANCE * target:
            break
        # Correct the request proportionally for what the simplifier actually delivered.
        ask = int(max(1, min(len(faces) - 1, round(ask * target / max(got, 1)))))
    else:
        raise UserError(f"{scene.name}: quadric decimation reached {got} triangles, not {target} "
                        f"(within {TOLERANCE:.0%}). The mesh may be too small or too fragmented; "
                        f"choose another target.")
    albedo = scene.albedo
    if np.all(albedo == albedo[0]):
        new_albedo = albedo[0]
    else:
        from scipy.spatial import cKDTree

        old_c = scene.triangles().astype(np.float64).mean(axis=1)
        new_c = new_v[new_f].mean(axis=1)
        _, nearest = cKDTree(old_c).query(new_c)
        new_albedo = albedo[nearest]
    # The float64 result goes to the Scene, which rounds it and counts what rounding degenerates.
    return scene.replace(name=f"{scene.name}-{got}", vertices=np.asarray(new_v, np.float64),
                         faces=new_f.astype(np.int32), albedo=new_albedo)
