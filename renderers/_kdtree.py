"""KD-tree builder for raybench: spatial-median (the paper's) and SAH splits, built straight into
one flat array layout shared by ``kd-cpu`` (numba) and ``opencl-kd`` (uploaded as-is).

Layout (``FlatKdTree``), pbrt-style 8-byte nodes in depth-first order, root = node 0:
    interior: nodes[i, 0] = float32 bit pattern of the split position
              nodes[i, 1] = axis (0, 1, 2) | (above_child_index << 2); below child = i + 1
    leaf    : nodes[i, 1] = 3 | (n_prims << 2); nodes[i, 0] = first entry in ``tri_index``
"below" holds the triangles with coordinates < split on ``axis``, "above" those >= split;
a triangle straddling the plane is referenced by both.

(This early version ships the median builder only; the SAH builder follows.)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.errors import UserError

LEAF = 3


@dataclass(frozen=True)
class FlatKdTree:
    """A built KD-tree in the flat layout above.

    nodes : (n_nodes, 2) uint32, see the module docstring
    tri_index : (n_refs,) int32 triangle ids; each leaf's range is contiguous
    lo, hi : (3,) float32 root bounds (traversal clips the ray to them first)
    max_depth : int, depth of the deepest leaf (root = 0); sizes traversal stacks
    n_leaves, n_empty_leaves : int
    mean_leaf_tris : float, tri_refs / n_leaves
    tri_refs : int, len(tri_index) (duplication factor = tri_refs / n_triangles)
    nbytes : int, nodes.nbytes + tri_index.nbytes
    """

    nodes: np.ndarray
    tri_index: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    max_depth: int
    n_leaves: int
    n_empty_leaves: int
    mean_leaf_tris: float
    tri_refs: int
    nbytes: int

    @property
    def n_nodes(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def split_positions(self) -> np.ndarray:
        """(n_nodes,) float32 view of column 0 (meaningful for interior nodes only)."""
        return np.ascontiguousarray(self.nodes[:, 0]).view(np.float32)


def default_max_depth(n_triangles: int, split: str) -> int:
    """pbrt/Mitsuba's round(8 + 1.3 log2 N) for SAH; the paper's optimum 8 for median."""
    if split == "median":
        return 8
    return int(round(8 + 1.3 * math.log2(max(n_triangles, 1))))


def build_kdtree(
    vertices: np.ndarray,
    faces: np.ndarray,
    split: str = "sah",
    max_depth: int | None = None,
    leaf_size: int = 1,
    traversal_cost: float = 1.0,
    intersection_cost: float = 1.5,
    empty_bonus: float = 0.5,
) -> FlatKdTree:
    """Build a KD-tree over the triangles ``vertices[faces]``.

    vertices : (n, 3) float32 world units; faces : (m, 3) int32
    split : "median" (spatial median of the node's longest axis, the paper's) or "sah"
    max_depth : deepest allowed leaf (root = 0); None picks ``default_max_depth``
    leaf_size : a node with <= this many triangles becomes a leaf
    traversal_cost, intersection_cost, empty_bonus : SAH cost model (ignored by "median")
    """
    if split not in ("median", "sah"):
        raise UserError(f"kd tree: unknown split {split!r} (known: median, sah). Pick one of them.")
    vertices = np.asarray(vertices, np.float32)
    faces = np.asarray(faces, np.int32)
    m = len(faces)
    depth_limit = default_max_depth(m, split) if max_depth is None else int(max_depth)
    tri = vertices[faces].astype(np.float64) if m else np.zeros((0, 3, 3))
    tlo = tri.min(axis=1) if m else np.zeros((0, 3))
    thi = tri.max(axis=1) if m else np.zeros((0, 3))
    lo = tlo.min(axis=0).astype(np.float32) if m else np.zeros(3, np.float32)
    hi = thi.max(axis=0).astype(np.float32) if m else np.zeros(3, np.float32)
    nodes: list[tuple[int, int]] = []
    refs: list[np.ndarray] = []
    n_refs = 0
    deepest = 0
    n_leaves = n_empty = 0

    def rec(ids, blo, bhi, depth):
        nonlocal n_refs, deepest, n_leaves, n_empty
        ext = bhi - blo
        axis = int(np.argmax(ext))
        if depth >= depth_limit or len(ids) <= leaf_size or ext[axis] <= 0:
            nodes.append((n_refs, LEAF | (len(ids) << 2)))
            refs.append(np.sort(ids))
            n_refs += len(ids)
            deepest = max(deepest, depth)
            n_leaves += 1
            n_empty += len(ids) == 0
            return
        s = np.float32(0.5 * (float(blo[axis]) + float(bhi[axis])))
        me = len(nodes)
        nodes.append((0, 0))
        below = ids[tlo[ids, axis] < s]
        above = ids[thi[ids, axis] >= s]
        bh = bhi.copy()
        bh[axis] = s
        rec(below, blo, bh, depth + 1)
        al = blo.copy()
        al[axis] = s
        nodes[me] = (int(np.float32(s).view(np.uint32)), axis | (len(nodes) << 2))
        rec(above, al, bhi, depth + 1)

    rec(np.arange(m, dtype=np.int32), lo.astype(np.float64), hi.astype(np.float64), 0)
    nodes_arr = np.array(nodes, dtype=np.uint32).reshape(-1, 2)
    tri_index = np.concatenate(refs).astype(np.int32) if refs else np.zeros(0, np.int32)
    return FlatKdTree(
        nodes=nodes_arr, tri_index=tri_index, lo=lo, hi=hi, max_depth=deepest,
        n_leaves=n_leaves, n_empty_leaves=n_empty,
        mean_leaf_tris=float(len(tri_index)) / max(n_leaves, 1),
        tri_refs=int(len(tri_index)), nbytes=int(nodes_arr.nbytes + tri_index.nbytes),
    )
