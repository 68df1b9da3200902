"""Triangle packing in passes: the helper the packers of ``_numba_tri``, ``_watertight`` and
``_opencl`` share (numpy only, so the OpenCL renderers need not import numba for it)."""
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
