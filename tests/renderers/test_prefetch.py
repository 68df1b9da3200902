"""``renderers._prefetch``: the prefetch intrinsic emits LLVM's prefetch, through the array's
strides, and changes nothing; ``tile_row`` names only whole rows of a tile inside the batch,
for every tile index a packet loop hands it (past the image's last tile, partial tiles at its
right edge)."""
from __future__ import annotations

import numba as nb
import numpy as np

from renderers._prefetch import prefetch, prefetch_tile, tile_row


@nb.njit(cache=False)
def _touch_all(a2, a1):
    s = np.float32(0.0)
    for i in range(a2.shape[0]):
        prefetch(a2, (i, 0))
        prefetch(a1, i)
        s += a2[i, 0] + a1[i]
    return s


def test_prefetch_emits_llvm_prefetch_and_leaves_values_alone():
    base = np.arange(60, dtype=np.float32).reshape(20, 3)
    strided = base[::2]  # a non-contiguous 2-d view: the address goes through the strides
    one = np.arange(10, dtype=np.float32)[::-1]
    before = (strided.copy(), one.copy())
    assert _touch_all(strided, one) == np.float32(strided[:, 0].sum() + one.sum())
    assert np.array_equal(strided, before[0]) and np.array_equal(one, before[1])
    ir = next(iter(_touch_all.inspect_llvm().values()))
    assert "llvm.prefetch" in ir


def test_tile_rows_are_whole_runs_inside_the_batch():
    """Against a direct enumeration: every row ``tile_row`` names is a run of 4 rays in the same
    image row and inside the batch, and every such run of every tile is named."""
    tile_row_py = tile_row.py_func
    for width, height in ((10, 7), (8, 8), (3, 5), (12, 1)):
        n = width * height
        tiles_x = (width + 3) // 4
        tiles = tiles_x * ((height + 3) // 4)
        for q in range(tiles + 8):  # the packet loops ask up to AHEAD tiles past the end
            for row in range(4):
                r0 = (q // tiles_x) * 4 + row
                c0 = (q % tiles_x) * 4
                whole = c0 + 4 <= width and r0 < height
                got = tile_row_py(q, row, n, width, tiles_x)
                assert got == (r0 * width + c0 if whole else -1), (width, height, q, row)


def test_prefetch_tile_compiles_and_changes_nothing():
    width, height = 10, 7
    n = width * height
    rng = np.random.default_rng(0)
    arrays = (rng.random((n, 3), dtype=np.float32), rng.random((n, 3), dtype=np.float32),
              np.zeros(n, np.float32), np.full(n, np.inf, np.float32))
    copies = [a.copy() for a in arrays]
    _tiles(*arrays, width, 40)
    for a, c in zip(arrays, copies):
        assert np.array_equal(a, c)


@nb.njit(cache=False)
def _tiles(o, d, tmin, tmax, width, n_tiles):
    tiles_x = (width + 3) // 4
    for q in range(n_tiles):
        prefetch_tile(q, o.shape[0], width, tiles_x, o, d, tmin, tmax)
