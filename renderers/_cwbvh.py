"""Compressed wide BVH (Ylitie, Karras & Laine, HPG 2017, "Efficient incoherent ray traversal on
GPUs through compressed wide BVHs") made from bvh-cpu's 8-wide tree, for ``opencl-cwbvh``.

``compress_wide(wide, tri_index)`` → ``Cwbvh``: the tree of ``renderers._bvh.collapse_wide(bvh,
8)`` re-laid out and quantised; no second builder, so every structure of raybench built with the
same parameters references the same leaves.

Node layout (80 bytes, ``NODE_DTYPE``; the kernel reads it as five uint4):
- ``p`` : float32 × 3, the node's box corner (lo) and the origin of its child grid;
- ``e`` : uint8 × 3, per axis the biased exponent of the grid step ``2^(e − 127)``;
- ``imask`` : uint8, bit s set when slot s holds an interior child;
- ``child_base`` : uint32, node index of the first interior child: interior children are stored
  contiguously in slot order, so slot s's child is ``child_base + popcount(imask & ((1<<s)−1))``;
- ``tri_base`` : uint32, first entry (in ``tri_index``) of the node's leaf triangles, which are
  stored contiguously, leaf slots in slot order;
- ``meta`` : uint8 × 8, per slot: the leaf's triangle count, 0 for an interior or unused slot.
  A leaf's first triangle is ``tri_base`` plus the counts of the slots before it; the kernel
  gets all eight offsets from two multiplications (``meta_word · 0x01010101`` holds the running
  byte sums, which stay below 256 since a node holds at most 8 · ``MAX_LEAF`` triangles);
- ``q`` : uint8 × 6 × 8, per plane (lo_x, lo_y, lo_z, hi_x, hi_y, hi_z) and slot the child box on
  the parent's grid: ``lo = p + q_lo · 2^(e−127)`` rounded down, ``hi`` rounded up, so the
  dequantised box (in exact arithmetic) contains the child's box. An unused slot is the inverted
  box ``q_lo = 255, q_hi = 0``; its meta and imask bits are 0, so a pass of its test adds nothing.

Choices and reasons
- **Leaf counts, not the paper's triangle mask.** The paper's meta byte holds a 5-bit offset and
  a unary count of at most 3 triangles, so that a node's leaves fit one 24-bit mask. bvh-cpu's
  tree has leaves of up to 16 triangles (its SAH constants); building it with ``max_leaf 3``
  instead multiplies the leaves, and with the collapse leaving the bottom nodes about half full
  the compressed nodes took more bytes than the BVH2 they were meant to shrink (tried on the
  dragon). Splitting big leaves here would be a second builder. So a meta byte is a count (up
  to ``MAX_LEAF``) and the kernel walks the hit leaves one triangle range at a time.
- **Octant slot order** (the paper's section 3.1): slot s is the child that lies most towards
  the corner ``v_s = (±1, ±1, ±1)`` (bit a of s set: −1 on axis a) of the parent's centre, by
  a greedy assignment on ``dot(child centre − parent centre, v_s)`` (the paper solves the
  assignment with an auction algorithm; best pair first over the 64 pairs is simpler and close). A ray whose direction has sign bits ``r`` then
  visits slots in the order of ``s ^ r`` from high to low: slot ``r ^ 7``, the child nearest
  its entry corner, first; no per-node sort.
- **Breadth-first numbering**: a node's interior children are consecutive, which the single
  ``child_base`` needs; the triangles are copied into one run per node for ``tri_base``.
- **Grid step**: the smallest power of two with ``(hi − lo) / step ≤ 255``, exponent at least
  −126 (a flat axis gets the smallest normal step; its planes are then exactly ``p``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from renderers._bvh import WideBvh

WIDTH = 8
MAX_LEAF = 16  # bvh-cpu's default max_leaf; 8 · 16 < 256 keeps the byte sums exact
NODE_BYTES = 80
NODE_DTYPE = np.dtype([("p", "<f4", (3,)), ("e", "u1", (3,)), ("imask", "u1"), ("child_base", "<u4"),
                       ("tri_base", "<u4"), ("meta", "u1", (8,)), ("q", "u1", (6, 8))])
assert NODE_DTYPE.itemsize == NODE_BYTES
MIN_EXP = -126  # biased exponent 1: the smallest normal float32 step
MAX_EXP = 127


@dataclass(frozen=True)
class Cwbvh:
    """The compressed tree (see the module docstring).

    nodes : (K,) ``NODE_DTYPE`` structured array, 80 bytes per node, root first
    tri_index : (M,) int32, triangle ids in the order the nodes' ``tri_base`` / meta offsets index
    max_depth : deepest node (root = 0), as in the wide tree it was made from
    n_leaves : leaf slots (one per leaf of the BVH2)
    used_slots : occupied child slots over all nodes (the mean fill is used_slots / K)
    """

    nodes: np.ndarray
    tri_index: np.ndarray
    max_depth: int
    n_leaves: int
    used_slots: int

    @property
    def n_nodes(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def nbytes(self) -> int:
        """Nodes + the triangle index, as ``FlatBvh.nbytes`` counts them for the BVH2."""
        return int(self.nodes.nbytes + self.tri_index.nbytes)

    def words(self) -> np.ndarray:
        """(K, 20) uint32 view: what the kernel reads as five uint4 per node."""
        return self.nodes.view(np.uint32).reshape(-1, NODE_BYTES // 4)


# --------------------------------------------------------------------------- compression


@nb.njit(cache=True)
def _grid_exponent(lo, hi):
    """Smallest e in [MIN_EXP, MAX_EXP] with (hi − lo) / 2^e ≤ 255 (float64, exact powers)."""
    ext = np.float64(hi) - np.float64(lo)
    if not (ext > 0.0):
        return MIN_EXP
    e = int(np.ceil(np.log2(ext / 255.0)))
    if e < MIN_EXP:
        e = MIN_EXP
    while e > MIN_EXP and ext / 2.0 ** (e - 1) <= 255.0:  # log2 rounded up past a power of two
        e -= 1
    while ext / 2.0 ** e > 255.0:
        e += 1
    return e


@nb.njit(cache=True)
def _slot_order(boxes, w, used, n_used, plo, phi, slot_of):
    """Greedy octant assignment: slot_of[j] = slot of used child j (see the module docstring)."""
    score = np.empty((WIDTH, WIDTH))
    for jj in range(n_used):
        j = used[jj]
        for s in range(WIDTH):
            acc = 0.0
            for a in range(3):
                c = (np.float64(boxes[w, a, j]) + np.float64(boxes[w, 3 + a, j])) * 0.5
                pc = (np.float64(plo[a]) + np.float64(phi[a])) * 0.5
                acc += (c - pc) if ((s >> a) & 1) == 0 else (pc - c)
            score[jj, s] = acc
    taken_child = np.zeros(WIDTH, np.bool_)
    taken_slot = np.zeros(WIDTH, np.bool_)
    for _ in range(n_used):
        best = -np.inf
        bj = -1
        bs = -1
        for jj in range(n_used):
            if taken_child[jj]:
                continue
            for s in range(WIDTH):
                if not taken_slot[s] and score[jj, s] > best:
                    best = score[jj, s]
                    bj = jj
                    bs = s
        taken_child[bj] = True
        taken_slot[bs] = True
        slot_of[bj] = bs


@nb.njit(cache=True)
def _compress(boxes, child, count, tri_in, p, e, imask, cbase, tbase, meta, q, tri_out):
    """Fill the node fields (arrays of ``NODE_DTYPE``'s field shapes) and ``tri_out`` from the
    wide tree; nodes are numbered breadth-first. Returns (nodes written, leaf slots, used slots)."""
    k_nodes = boxes.shape[0]
    queue = np.empty(k_nodes, np.int64)  # queue[new index] = wide node
    queue[0] = 0
    tail = 1
    tpos = 0
    n_leaves = 0
    n_slots = 0
    used = np.empty(WIDTH, np.int64)
    slot_of = np.empty(WIDTH, np.int64)
    at_slot = np.empty(WIDTH, np.int64)
    plo = np.empty(3, np.float32)
    phi = np.empty(3, np.float32)
    k = 0
    while k < tail:
        w = queue[k]
        n_used = 0
        for j in range(WIDTH):
            if count[w, j] > 0 or child[w, j] > 0:  # a leaf, or an interior child (never the root)
                used[n_used] = j
                n_used += 1
        for a in range(3):
            plo[a] = np.inf
            phi[a] = -np.inf
        for jj in range(n_used):
            j = used[jj]
            for a in range(3):
                plo[a] = min(plo[a], boxes[w, a, j])
                phi[a] = max(phi[a], boxes[w, 3 + a, j])
        if n_used == 0:  # the empty scene's root: a grid at the origin, every slot unused
            for a in range(3):
                plo[a] = 0.0
                phi[a] = 0.0
        step = np.empty(3)
        for a in range(3):
            p[k, a] = plo[a]
            ex = _grid_exponent(plo[a], phi[a])
            e[k, a] = np.uint8(ex + 127)
            step[a] = 2.0 ** ex
        _slot_order(boxes, w, used, n_used, plo, phi, slot_of)
        for s in range(WIDTH):
            at_slot[s] = -1
        for jj in range(n_used):
            at_slot[slot_of[jj]] = used[jj]
        im = 0
        cbase[k] = tail
        tbase[k] = tpos
        for s in range(WIDTH):
            j = at_slot[s]
            if j < 0:
                meta[k, s] = 0
                for a in range(3):
                    q[k, a, s] = 255
                    q[k, 3 + a, s] = 0
                continue
            n_slots += 1
            for a in range(3):
                lo = np.floor((np.float64(boxes[w, a, j]) - np.float64(plo[a])) / step[a])
                hi = np.ceil((np.float64(boxes[w, 3 + a, j]) - np.float64(plo[a])) / step[a])
                q[k, a, s] = np.uint8(min(max(lo, 0.0), 255.0))
                q[k, 3 + a, s] = np.uint8(min(max(hi, 0.0), 255.0))
            if count[w, j] > 0:
                n = count[w, j]
                meta[k, s] = np.uint8(n)
                first = child[w, j]
                for i in range(n):
                    tri_out[tpos + i] = tri_in[first + i]
                tpos += n
                n_leaves += 1
            else:
                meta[k, s] = 0
                im |= 1 << s
                queue[tail] = child[w, j]
                tail += 1
        imask[k] = np.uint8(im)
        k += 1
    return k, n_leaves, n_slots


def compress_wide(wide: WideBvh, tri_index: np.ndarray) -> Cwbvh:
    """The compressed tree of ``wide`` (``collapse_wide(bvh, 8)``) over ``bvh.tri_index``.

    ValueError when the tree is not 8 wide or a leaf holds more than ``MAX_LEAF`` triangles."""
    if wide.width != WIDTH:
        raise ValueError(f"compress_wide: the tree is {wide.width} wide, expected {WIDTH}")
    biggest = int(wide.count.max()) if wide.count.size else 0
    if biggest > MAX_LEAF:
        raise ValueError(f"compress_wide: a leaf holds {biggest} triangles, at most {MAX_LEAF} fit the "
                         f"kernel's byte sums; build the BVH with max_leaf <= {MAX_LEAF}")
    k = wide.n_nodes
    nodes = np.zeros(k, NODE_DTYPE)
    p = np.zeros((k, 3), np.float32)
    e = np.zeros((k, 3), np.uint8)
    imask = np.zeros(k, np.uint8)
    cbase = np.zeros(k, np.uint32)
    tbase = np.zeros(k, np.uint32)
    meta = np.zeros((k, WIDTH), np.uint8)
    q = np.zeros((k, 6, WIDTH), np.uint8)
    tri_index = np.ascontiguousarray(tri_index, np.int32)
    tri_out = np.empty_like(tri_index)
    written, n_leaves, n_slots = _compress(wide.boxes, wide.child, wide.count, tri_index, p, e, imask,
                                           cbase, tbase, meta, q, tri_out)
    if written != k:
        raise AssertionError(f"compress_wide: {written} of {k} wide nodes reached from the root")
    for name, arr in (("p", p), ("e", e), ("imask", imask), ("child_base", cbase), ("tri_base", tbase),
                      ("meta", meta), ("q", q)):
        nodes[name] = arr
    return Cwbvh(nodes, tri_out, int(wide.max_depth), int(n_leaves), int(n_slots))


# --------------------------------------------------------------------------- decoding (tests, reports)


def grid_steps(nodes: np.ndarray) -> np.ndarray:
    """(K, 3) float64 grid steps ``2^(e − 127)``."""
    return np.ldexp(1.0, nodes["e"].astype(np.int64) - 127)


def dequantised_boxes(nodes: np.ndarray) -> np.ndarray:
    """(K, 6, 8) float64 child boxes in exact arithmetic, rows lo_x, lo_y, lo_z, hi_x, hi_y, hi_z:
    what the kernel's box test bounds (its float32 rounding is covered by its own margin)."""
    step = grid_steps(nodes)
    p = nodes["p"].astype(np.float64)
    q = nodes["q"].astype(np.float64)
    out = np.empty(q.shape)
    for a in range(3):
        out[:, a] = p[:, a, None] + q[:, a] * step[:, a, None]
        out[:, 3 + a] = p[:, a, None] + q[:, 3 + a] * step[:, a, None]
    return out


def slot_kinds(nodes: np.ndarray) -> np.ndarray:
    """(K, 8) int8 per slot: 1 interior, 2 leaf, 0 unused."""
    interior = ((nodes["imask"][:, None] >> np.arange(WIDTH)) & 1).astype(bool)
    leaf = nodes["meta"] != 0
    return np.where(interior, 1, np.where(leaf, 2, 0)).astype(np.int8)


def leaf_ranges(nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first, count) (K, 8) int64 of every leaf slot's entries in ``tri_index`` (0, 0 elsewhere)."""
    count = nodes["meta"].astype(np.int64)
    before = np.cumsum(count, axis=1) - count
    first = np.where(count > 0, nodes["tri_base"].astype(np.int64)[:, None] + before, 0)
    return first, count


def interior_children(nodes: np.ndarray) -> np.ndarray:
    """(K, 8) int64 node index of every interior slot's child (−1 elsewhere)."""
    im = nodes["imask"].astype(np.int64)
    out = np.full((len(nodes), WIDTH), -1, np.int64)
    for s in range(WIDTH):
        rank = np.array([bin(int(x) & ((1 << s) - 1)).count("1") for x in im], np.int64)
        has = ((im >> s) & 1) == 1
        out[has, s] = nodes["child_base"].astype(np.int64)[has] + rank[has]
    return out
