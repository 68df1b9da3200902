"""KD-tree builder internals: the parallel build (size cut, subtrees stitched in) gives exactly the
serial tree, the output is a well-formed flat layout, and the small in-place sort used per node
agrees with numpy's."""
from __future__ import annotations

import numba as nb
import numpy as np
import pytest

import renderers._kdtree as kdtree
from renderers._kdtree import LEAF, build_kdtree
from scenes.generators import blob, cornell, mount, soup


def _serial_and_parallel(monkeypatch, scene, threads, **kw):
    monkeypatch.setattr(kdtree, "PARALLEL_MIN_TRIANGLES", 10**9)
    serial = build_kdtree(scene.vertices, scene.faces, **kw)
    monkeypatch.setattr(kdtree, "PARALLEL_MIN_TRIANGLES", 0)
    monkeypatch.setattr(kdtree, "_build_threads", lambda: threads)
    parallel = build_kdtree(scene.vertices, scene.faces, **kw)
    return serial, parallel


@pytest.mark.parametrize("make", [lambda: blob(20000), lambda: mount(), lambda: cornell(),
                                  lambda: soup(2000)], ids=["blob", "mount", "cornell", "soup"])
@pytest.mark.parametrize("kw", [{"split": "sah"}, {"split": "median"},
                                {"split": "median", "max_depth": 12}, {"split": "sah", "max_depth": 6}],
                         ids=["sah", "median", "median12", "sah6"])
@pytest.mark.parametrize("threads", [2, 5])
def test_parallel_build_is_the_serial_tree(monkeypatch, make, kw, threads):
    serial, parallel = _serial_and_parallel(monkeypatch, make(), threads, **kw)
    np.testing.assert_array_equal(serial.nodes, parallel.nodes)
    np.testing.assert_array_equal(serial.tri_index, parallel.tri_index)
    assert (serial.max_depth, serial.n_leaves, serial.n_empty_leaves, serial.tri_refs) == (
        parallel.max_depth, parallel.n_leaves, parallel.n_empty_leaves, parallel.tri_refs)


def _check_layout(tree, m):
    nodes = tree.nodes
    n = len(nodes)
    assert not np.any(nodes[:, 1] == np.uint32(0xFFFFFFFF)), "placeholder left in the tree"
    seen = np.zeros(n, bool)
    covered = np.zeros(len(tree.tri_index), np.int64)
    stack = [(0, 0)]
    deepest = 0
    while stack:
        i, d = stack.pop()
        assert not seen[i]
        seen[i] = True
        if (nodes[i, 1] & 3) == LEAF:
            start, count = int(nodes[i, 0]), int(nodes[i, 1] >> 2)
            ids = tree.tri_index[start:start + count]
            assert np.all(np.diff(ids) > 0), "leaf ids not ascending and unique"
            covered[start:start + count] += 1
            deepest = max(deepest, d)
        else:
            above = int(nodes[i, 1] >> 2)
            assert i + 1 < above < n
            stack += [(i + 1, d + 1), (above, d + 1)]
    assert seen.all(), "unreachable nodes"
    assert np.all(covered == 1), "leaf ranges overlap or leave gaps"
    assert deepest == tree.max_depth
    assert np.all((tree.tri_index >= 0) & (tree.tri_index < m))


def test_parallel_tree_is_well_formed_and_references_every_triangle(monkeypatch):
    scene = blob(20000)
    _, tree = _serial_and_parallel(monkeypatch, scene, 3)
    _check_layout(tree, scene.n_triangles)
    # a closed surface: every triangle lies in some leaf
    assert np.array_equal(np.unique(tree.tri_index), np.arange(scene.n_triangles))
    assert tree.n_leaves == int(np.count_nonzero((tree.nodes[:, 1] & 3) == LEAF))


@nb.njit
def _sorted_small(a):
    b = a.copy()
    kdtree._sort_small(b)
    return b


@pytest.mark.parametrize("dtype", [np.uint64, np.int32])
def test_sort_small_matches_numpy(dtype):
    rng = np.random.default_rng(3)
    for n in list(range(0, 40)) + [100, 1000]:
        a = rng.integers(0, 50, n).astype(dtype)  # duplicates too
        np.testing.assert_array_equal(_sorted_small(a), np.sort(a))
