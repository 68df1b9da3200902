"""Triangle packing in passes, for the packers of ``_numba_tri``, ``_watertight`` and ``_opencl``
(numpy only, so the OpenCL renderers need not import numba for it): ``pack_edges`` (a corner
and two edges per triangle) and ``pack_corners`` (three corners), each corner at a multiple of
``stride`` floats: 3 for the CPU kernels' packed rows, 4 for OpenCL's aligned float4 (fourth
lanes zero)."""
from __future__ import annotations

import numpy as np

PACK_CHUNK = 1 << 20  # triangles gathered per pass by the packers


def chunks(faces: np.ndarray, order: np.ndarray | None):
    """(start, faces rows) in passes of PACK_CHUNK: ``faces[order]`` (``faces`` when order is None).

    The packers gather in passes: gathering every corner at once (``vertices[faces]``, then a
    float32 copy of it, then the leaf order's copy) held over a hundred bytes a triangle beside
    the result, most of a large mesh's peak memory."""
    m = len(faces) if order is None else len(order)
    for i in range(0, m, PACK_CHUNK):
        yield i, (faces[i:i + PACK_CHUNK] if order is None else faces[order[i:i + PACK_CHUNK]])


def _rows(faces: np.ndarray, order: np.ndarray | None, stride: int) -> np.ndarray:
    """The output of a packer: (m, 3 * stride) float32, zero where stride leaves lanes unused."""
    m = len(faces) if order is None else len(order)
    return (np.empty if stride == 3 else np.zeros)((m, 3 * stride), np.float32)


def pack_edges(vertices: np.ndarray, faces: np.ndarray, order: np.ndarray | None = None,
               stride: int = 3) -> np.ndarray:
    """Rows [p0, p1 - p0, p2 - p0] of the triangles ``faces[order]`` (every triangle, in order,
    when ``order`` is None), the differences taken in float32."""
    v = np.asarray(vertices, np.float32)
    out = _rows(faces, order, stride)
    for i, f in chunks(faces, order):
        tri, rows = v[f], out[i:i + len(f)].reshape(-1, 3, stride)
        rows[:, 0, :3] = tri[:, 0]
        np.subtract(tri[:, 1], tri[:, 0], out=rows[:, 1, :3])
        np.subtract(tri[:, 2], tri[:, 0], out=rows[:, 2, :3])
    return out


def pack_corners(vertices: np.ndarray, faces: np.ndarray, order: np.ndarray | None = None,
                 stride: int = 3) -> np.ndarray:
    """Rows [p0, p1, p2] of the triangles ``faces[order]`` (every triangle when ``order`` is None)."""
    v = np.asarray(vertices, np.float32)
    faces = np.asarray(faces)
    out = _rows(faces, order, stride)
    for i, f in chunks(faces, order):
        out[i:i + len(f)].reshape(-1, 3, stride)[:, :, :3] = v[f]
    return out
