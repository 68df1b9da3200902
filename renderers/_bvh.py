"""BVH builder for raybench: a binned SAH build (numba, O(N log N), subtrees in parallel), flattened
into pbrt-v4's 32-byte depth-first node layout (BVH2), and collapsed into wide nodes (4 or 8
children, boxes structure-of-arrays) for ``bvh-cpu``.

Stages (pbrt-v4 ``buildRecursive`` → ``flattenBVH``, written anew; ``build_*`` makes the linked
build tree, ``flatten_*`` / ``collapse_*`` the traversal arrays):

``build_bvh(vertices, faces, bins, max_leaf, traversal_cost)`` → ``FlatBvh``

Choices and reasons
- **Binned SAH** (Wald 2007, "On fast construction of SAH-based bounding volume hierarchies";
  pbrt-v4's ``BVHAggregate`` with its 12 buckets): a node's triangles are binned by centroid on
  the axis where the centroid box is widest, ``bins`` (12–32) equal-width bins, and the split
  goes between two bins. Cost model (pbrt-v4's): a leaf costs ``n`` (one unit per triangle test),
  a split costs ``traversal_cost + (n_L·A_L + n_R·A_R) / A`` (A: surface areas of the child and
  node boxes; pbrt-v4's traversal cost is 1/2, bvh-cpu's default and its reason are in
  ``renderers/bvh_cpu.py``). A node becomes a leaf when it holds at most
  ``max_leaf`` triangles and the leaf is no dearer than the best split, or when it holds one.
  Only the widest axis is binned, as in pbrt-v4; binning all three would triple the binning
  work (not tried here).
- **O(N log N)**: each node costs three linear passes over its triangles (centroid box, binning,
  in-place partition); child boxes come out of the binning sweep, so no pass computes them.
  Triangles are kept as contiguous records (box and id) that the partition swaps in place, as
  pbrt-v4 does with its ``BVHPrimitive`` array: every pass streams memory instead of gathering
  through an index array.
- **Coincident centroids** (every centroid in one point, e.g. many copies of one triangle): no
  bin boundary separates them, so the node is split into equal halves by count while it holds
  more than ``max_leaf`` triangles (pbrt-v4 makes one leaf of any size; large leaves make a
  worst case of every such ray).
- **Parallel over subtrees**: a serial top phase splits nodes until each pending node holds at
  most ``N / (16·threads)`` triangles, then the pending subtrees are built in a numba
  ``prange``, dealt round-robin biggest first. Each subtree writes its nodes into its own
  preallocated range (a subtree of n triangles has at most 2n − 1 nodes), so no thread waits
  for another and the result does not depend on the thread count (the flattening renumbers
  nodes depth-first anyway).
- **Flattening** (pbrt-v4 ``LinearBVHNode``): 32-byte nodes in depth-first order, the left
  child is the next node, an interior node stores its second child's index and its split axis
  (for near-child-first ordering by ray direction sign), a leaf its first triangle and count.
  Leaves' ranges index ``tri_index``, which lists every triangle exactly once (no splitting of
  references: a BVH partitions objects, not space).
- **Wide nodes** (``collapse_wide``; Wald et al. 2008, "Getting rid of packets"; Embree's BVH4/8):
  starting from one BVH2 node, the child with the largest surface area is replaced by its two
  children until there are ``width`` children or only leaves. Child boxes are stored
  structure-of-arrays (``boxes[node, row, slot]``, rows lo_x, lo_y, lo_z, hi_x, hi_y, hi_z), so
  one node test is one branch-free loop over ``width`` slots reading each row contiguously; an
  unused slot holds the empty box (lo = +inf, hi = −inf), which the sign-selected slab test
  always misses, so the loop needs no mask.

Arrays of ``FlatBvh`` (numpy, C-contiguous):
- ``nodes`` : (K, 8) float32, pbrt's 32 bytes per node: [lo_x, lo_y, lo_z, hi_x, hi_y, hi_z,
  word6, word7]; its uint32 view ``nodes_u32`` gives word6 = first triangle (leaf) or second
  child (interior), word7 = n_tris | axis << 16 (n_tris = 0 for interior nodes; a leaf's axis
  field is 3).
- ``tri_index`` : (M,) int32, triangle ids in leaf order.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

LEAF_AXIS = 3
# Build defaults shared by bvh-cpu and opencl-bvh (one builder, one tree); the reasons for
# them are in renderers/bvh_cpu.py ("SAH constants").
DEFAULT_BINS = 16
DEFAULT_MAX_LEAF = 16
DEFAULT_TRAVERSAL_COST = 4.0
MAX_LEAF_TRIS = 0xFFFF  # n_tris lives in the low 16 bits of word7
_F32_INF = np.float32(np.inf)


@dataclass(frozen=True)
class FlatBvh:
    """The flattened BVH2 (see the module docstring for the layout) and build facts."""

    nodes: np.ndarray          # (K, 8) float32
    tri_index: np.ndarray      # (M,) int32
    max_depth: int             # deepest leaf (root = 0)
    n_leaves: int
    sah_cost: float            # SAH cost of the tree, relative to a root box ray query
    bins: int
    max_leaf: int
    traversal_cost: float

    @property
    def nodes_u32(self) -> np.ndarray:
        return self.nodes.view(np.uint32)

    @property
    def n_nodes(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def nbytes(self) -> int:
        """Nodes + the triangle index: what traversal reads besides the triangles."""
        return int(self.nodes.nbytes + self.tri_index.nbytes)

    @property
    def mean_leaf_tris(self) -> float:
        return len(self.tri_index) / self.n_leaves if self.n_leaves else 0.0


@dataclass(frozen=True)
class WideBvh:
    """A BVH collapsed to ``width`` children per node (see the module docstring).

    boxes : (K, 6, width) float32, child boxes SoA: rows lo_x, lo_y, lo_z, hi_x, hi_y, hi_z
    child : (K, width) int32, per slot: the child's wide node index (count 0), its first entry in
        ``tri_index`` (count > 0), or 0 for an unused slot (count 0 too, and an empty box)
    count : (K, width) int32, triangles of a leaf slot, 0 otherwise
    """

    boxes: np.ndarray
    child: np.ndarray
    count: np.ndarray
    width: int
    max_depth: int

    @property
    def n_nodes(self) -> int:
        return int(self.boxes.shape[0])

    @property
    def nbytes(self) -> int:
        return int(self.boxes.nbytes + self.child.nbytes + self.count.nbytes)


# --------------------------------------------------------------------------- build


@nb.njit(parallel=True, cache=True)
def _triangle_records(v, f, rec, ids):
    """rec[i] = triangle i's box (lo_x, lo_y, lo_z, hi_x, hi_y, hi_z) in float32; ids[i] = i."""
    for i in nb.prange(f.shape[0]):
        for a in range(3):
            p0 = v[f[i, 0], a]
            p1 = v[f[i, 1], a]
            p2 = v[f[i, 2], a]
            rec[i, a] = min(p0, min(p1, p2))
            rec[i, 3 + a] = max(p0, max(p1, p2))
        ids[i] = i


@nb.njit(inline="always", cache=True)
def _half_area(lx, ly, lz, hx, hy, hz):
    dx = np.float64(hx) - np.float64(lx)
    dy = np.float64(hy) - np.float64(ly)
    dz = np.float64(hz) - np.float64(lz)
    return dx * dy + dy * dz + dz * dx


@nb.njit(inline="always", cache=True)
def _swap(rec, ids, i, j):
    for a in range(6):
        tmp = rec[i, a]
        rec[i, a] = rec[j, a]
        rec[j, a] = tmp
    t = ids[i]
    ids[i] = ids[j]
    ids[j] = t


@nb.njit(inline="always", cache=True)
def _range_box(rec, begin, end, box):
    for a in range(3):
        box[a] = _F32_INF
        box[3 + a] = -_F32_INF
    for i in range(begin, end):
        for a in range(3):
            if rec[i, a] < box[a]:
                box[a] = rec[i, a]
            if rec[i, 3 + a] > box[3 + a]:
                box[3 + a] = rec[i, 3 + a]


@nb.njit(cache=True)
def _build_range(rec, ids, root, begin0, end0, depth0, next_node, node_box, left, right, start,
                 count, axis_of, nbins, max_leaf, trav_cost, task_limit, tasks, n_tasks):
    """Build the subtree of node ``root`` over records [begin0, end0) (``node_box[root]`` set).

    New nodes take indices from ``next_node`` upwards. A node of more than ``task_limit``
    triangles (``task_limit`` > 0, the top phase) is split; one of at most ``task_limit`` is
    appended to ``tasks`` (rows node, begin, end, depth) instead of being built. Returns
    (next free node index, deepest leaf depth, n_tasks)."""
    stack = np.empty((128, 4), np.int64)
    bcnt = np.empty(nbins, np.int64)
    bbox = np.empty((nbins, 6), np.float32)
    rbox = np.empty((nbins, 6), np.float32)  # suffix unions: rbox[b] = union of bins b..nbins-1
    cbox = np.empty(6, np.float32)
    lbox = np.empty(6, np.float32)
    best_l = np.empty(6, np.float32)
    best_r = np.empty(6, np.float32)
    max_depth = 0
    sp = 0
    stack[0, 0] = root
    stack[0, 1] = begin0
    stack[0, 2] = end0
    stack[0, 3] = depth0
    sp = 1
    while sp > 0:
        sp -= 1
        node = stack[sp, 0]
        begin = stack[sp, 1]
        end = stack[sp, 2]
        depth = stack[sp, 3]
        n = end - begin
        if task_limit > 0 and n <= task_limit:
            tasks[n_tasks, 0] = node
            tasks[n_tasks, 1] = begin
            tasks[n_tasks, 2] = end
            tasks[n_tasks, 3] = depth
            n_tasks += 1
            continue
        mid = -1
        if n > 1:
            # centroid box (centroids doubled: lo + hi, which bins the same)
            for a in range(3):
                cbox[a] = _F32_INF
                cbox[3 + a] = -_F32_INF
            for i in range(begin, end):
                for a in range(3):
                    c = rec[i, a] + rec[i, 3 + a]
                    if c < cbox[a]:
                        cbox[a] = c
                    if c > cbox[3 + a]:
                        cbox[3 + a] = c
            ax = 0
            ext = cbox[3] - cbox[0]
            for a in range(1, 3):
                if cbox[3 + a] - cbox[a] > ext:
                    ext = cbox[3 + a] - cbox[a]
                    ax = a
            if not (ext > np.float32(0.0)):
                if n > max_leaf:
                    mid = begin + n // 2  # coincident centroids: equal halves by count
                    _range_box(rec, begin, mid, best_l)
                    _range_box(rec, mid, end, best_r)
            else:
                cmin = np.float64(cbox[ax])
                scale = nbins / (np.float64(cbox[3 + ax]) - cmin)
                for b in range(nbins):
                    bcnt[b] = 0
                    for a in range(3):
                        bbox[b, a] = _F32_INF
                        bbox[b, 3 + a] = -_F32_INF
                for i in range(begin, end):
                    b = np.int64((np.float64(rec[i, ax] + rec[i, 3 + ax]) - cmin) * scale)
                    if b >= nbins:
                        b = nbins - 1
                    bcnt[b] += 1
                    for a in range(3):
                        if rec[i, a] < bbox[b, a]:
                            bbox[b, a] = rec[i, a]
                        if rec[i, 3 + a] > bbox[b, 3 + a]:
                            bbox[b, 3 + a] = rec[i, 3 + a]
                for a in range(6):
                    rbox[nbins - 1, a] = bbox[nbins - 1, a]
                for b in range(nbins - 2, -1, -1):
                    for a in range(3):
                        rbox[b, a] = min(rbox[b + 1, a], bbox[b, a])
                        rbox[b, 3 + a] = max(rbox[b + 1, 3 + a], bbox[b, 3 + a])
                for a in range(3):
                    lbox[a] = _F32_INF
                    lbox[3 + a] = -_F32_INF
                area = _half_area(node_box[node, 0], node_box[node, 1], node_box[node, 2],
                                  node_box[node, 3], node_box[node, 4], node_box[node, 5])
                best_cost = np.inf
                best_b = -1
                n_left = 0
                for b in range(nbins - 1):  # split between bin b and bin b + 1
                    n_left += bcnt[b]
                    for a in range(3):
                        lbox[a] = min(lbox[a], bbox[b, a])
                        lbox[3 + a] = max(lbox[3 + a], bbox[b, 3 + a])
                    n_right = n - n_left
                    if n_left == 0 or n_right == 0:
                        continue
                    cost = (n_left * _half_area(lbox[0], lbox[1], lbox[2], lbox[3], lbox[4], lbox[5])
                            + n_right * _half_area(rbox[b + 1, 0], rbox[b + 1, 1], rbox[b + 1, 2],
                                                   rbox[b + 1, 3], rbox[b + 1, 4], rbox[b + 1, 5]))
                    if cost < best_cost:
                        best_cost = cost
                        best_b = b
                        for a in range(6):
                            best_l[a] = lbox[a]
                            best_r[a] = rbox[b + 1, a]
                split_cost = trav_cost + best_cost / area if area > 0.0 else np.inf
                if best_b >= 0 and (n > max_leaf or split_cost < n):
                    # partition in place: records of bins <= best_b first
                    i = begin
                    j = end - 1
                    while i <= j:
                        b = np.int64((np.float64(rec[i, ax] + rec[i, 3 + ax]) - cmin) * scale)
                        if b >= nbins:
                            b = nbins - 1
                        if b <= best_b:
                            i += 1
                        else:
                            _swap(rec, ids, i, j)
                            j -= 1
                    mid = i
                elif best_b < 0 and n > max_leaf:
                    # unreachable while ext > 0 (the extreme centroids land in bins 0 and
                    # nbins - 1); kept so that no oversized node can become a leaf
                    mid = begin + n // 2
                    _range_box(rec, begin, mid, best_l)
                    _range_box(rec, mid, end, best_r)
        if mid < 0:
            left[node] = -1
            right[node] = -1
            start[node] = begin
            count[node] = n
            axis_of[node] = LEAF_AXIS
            if depth > max_depth:
                max_depth = depth
            continue
        lc = next_node
        rc = next_node + 1
        next_node += 2
        left[node] = lc
        right[node] = rc
        start[node] = begin
        count[node] = 0
        axis_of[node] = ax
        for a in range(6):
            node_box[lc, a] = best_l[a]
            node_box[rc, a] = best_r[a]
        if sp + 2 > stack.shape[0]:
            grown = np.empty((2 * stack.shape[0], 4), np.int64)
            grown[:sp] = stack[:sp]
            stack = grown
        # right first, so the left subtree is built (and numbered) first
        stack[sp, 0] = rc
        stack[sp, 1] = mid
        stack[sp, 2] = end
        stack[sp, 3] = depth + 1
        stack[sp + 1, 0] = lc
        stack[sp + 1, 1] = begin
        stack[sp + 1, 2] = mid
        stack[sp + 1, 3] = depth + 1
        sp += 2
    return next_node, max_depth, n_tasks


@nb.njit(parallel=True, cache=True)
def _build_tasks(rec, ids, tasks, bases, order, nt, node_box, left, right, start, count, axis_of,
                 nbins, max_leaf, trav_cost):
    """Build every pending subtree (``tasks`` rows node, begin, end, depth) in parallel; task
    ``order[k]`` writes its new nodes from ``bases[order[k]]`` on. Tasks are dealt round-robin
    in the order given (biggest first), because prange hands each thread one contiguous block."""
    n = order.shape[0]
    per = (n + nt - 1) // nt
    for i in nb.prange(per * nt):
        k = (i % per) * nt + i // per
        if k >= n:
            continue
        t = order[k]
        _build_range(rec, ids, tasks[t, 0], tasks[t, 1], tasks[t, 2], tasks[t, 3], bases[t],
                     node_box, left, right, start, count, axis_of, nbins, max_leaf, trav_cost, 0,
                     tasks, 0)


@nb.njit(cache=True)
def _flatten(node_box, left, right, start, count, axis_of, out, trav_cost):
    """Depth-first layout of the linked build tree rooted at node 0 into ``out`` (K, 8) float32
    (uint32 words 6, 7 written through a view by the caller's layout). Returns (n_nodes,
    n_leaves, max_depth, sah_cost)."""
    ou = out.view(np.uint32)
    stack = np.empty((256, 3), np.int64)  # build node, flat index of the parent (or -1), depth
    stack[0, 0] = 0
    stack[0, 1] = -1
    stack[0, 2] = 0
    sp = 1
    k = 0
    n_leaves = 0
    max_depth = 0
    cost = 0.0
    root_area = _half_area(node_box[0, 0], node_box[0, 1], node_box[0, 2],
                           node_box[0, 3], node_box[0, 4], node_box[0, 5])
    while sp > 0:
        sp -= 1
        b = stack[sp, 0]
        parent = stack[sp, 1]
        depth = stack[sp, 2]
        if parent >= 0:
            ou[parent, 6] = np.uint32(k)
        for a in range(6):
            out[k, a] = node_box[b, a]
        area = _half_area(node_box[b, 0], node_box[b, 1], node_box[b, 2],
                          node_box[b, 3], node_box[b, 4], node_box[b, 5])
        rel = area / root_area if root_area > 0.0 else 1.0
        if left[b] < 0:
            ou[k, 6] = np.uint32(start[b])
            ou[k, 7] = np.uint32(count[b]) | (np.uint32(LEAF_AXIS) << np.uint32(16))
            n_leaves += 1
            cost += rel * count[b]
            if depth > max_depth:
                max_depth = depth
        else:
            ou[k, 7] = np.uint32(axis_of[b]) << np.uint32(16)
            cost += rel * trav_cost
            if sp + 2 > stack.shape[0]:
                grown = np.empty((2 * stack.shape[0], 3), np.int64)
                grown[:sp] = stack[:sp]
                stack = grown
            stack[sp, 0] = right[b]
            stack[sp, 1] = k
            stack[sp, 2] = depth + 1
            stack[sp + 1, 0] = left[b]
            stack[sp + 1, 1] = -1
            stack[sp + 1, 2] = depth + 1
            sp += 2
        k += 1
    return k, n_leaves, max_depth, cost


def sparse_empty(shape, dtype) -> np.ndarray:
    """An uninitialised array whose untouched pages take no memory, in small pages.

    The subtrees built in parallel each write their nodes from the start of a range sized for
    the worst case (2n - 1 nodes for n triangles) and use a fraction of it. numpy asks the kernel
    for transparent huge pages on large arrays, and a 2 MiB page is resident as soon as one byte
    of it is written, so every subtree's partly used range cost whole huge pages in each of the
    node arrays: most of the build's peak memory. An anonymous mapping advised MADV_NOHUGEPAGE
    keeps 4 KiB pages (np.empty where the platform has no such advice)."""
    import mmap

    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape)) * dtype.itemsize
    advice = getattr(mmap, "MADV_NOHUGEPAGE", None)
    if nbytes < (1 << 21) or advice is None:
        return np.empty(shape, dtype)
    buf = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    buf.madvise(advice)
    return np.frombuffer(buf, dtype).reshape(shape)


def _build_threads() -> int:
    return max(1, nb.get_num_threads())


def build_bvh(vertices: np.ndarray, faces: np.ndarray, bins: int = DEFAULT_BINS,
              max_leaf: int = DEFAULT_MAX_LEAF, traversal_cost: float = DEFAULT_TRAVERSAL_COST) -> FlatBvh:
    """Binned SAH BVH of the triangles ``faces`` (M, 3) int over ``vertices`` (V, 3), flattened.

    bins : 2..64 bins per node (the renderer allows 12..32); max_leaf : 1..65535, the largest
    leaf the SAH may choose; traversal_cost : cost of a node step relative to a triangle test."""
    if not (2 <= bins <= 64):
        raise ValueError(f"build_bvh: bins must be in [2, 64], got {bins}")
    if not (1 <= max_leaf <= MAX_LEAF_TRIS):
        raise ValueError(f"build_bvh: max_leaf must be in [1, {MAX_LEAF_TRIS}], got {max_leaf}")
    v = np.ascontiguousarray(vertices, np.float32)
    f = np.ascontiguousarray(faces, np.int32)
    m = len(f)
    if m == 0:
        # one empty leaf with the empty box: every ray misses it
        nodes = np.zeros((1, 8), np.float32)
        nodes[0, :3] = np.inf
        nodes[0, 3:6] = -np.inf
        nodes.view(np.uint32)[0, 7] = LEAF_AXIS << 16
        return FlatBvh(nodes, np.zeros(0, np.int32), 0, 1, 0.0, bins, max_leaf, traversal_cost)
    rec = np.empty((m, 6), np.float32)
    ids = np.empty(m, np.int32)
    _triangle_records(v, f, rec, ids)
    cap = 2 * m - 1
    node_box = sparse_empty((cap, 6), np.float32)
    left = sparse_empty(cap, np.int32)
    right = sparse_empty(cap, np.int32)
    start = sparse_empty(cap, np.int32)
    count = sparse_empty(cap, np.int32)
    axis_of = sparse_empty(cap, np.int8)
    node_box[0, :3] = rec[:, :3].min(axis=0)
    node_box[0, 3:] = rec[:, 3:].max(axis=0)
    nt = _build_threads()
    task_limit = max(1024, m // (16 * nt)) if nt > 1 else m
    # one row per pending subtree; a chain of lopsided top splits can leave many small ones, so
    # room for m (np.empty does not touch the pages it will not use)
    tasks = sparse_empty((m + 1, 4), np.int64)
    next_node, _, n_tasks = _build_range(
        rec, ids, 0, 0, m, 0, 1, node_box, left, right, start, count, axis_of, bins, max_leaf,
        traversal_cost, task_limit if nt > 1 else 0, tasks, 0)
    if n_tasks:
        tasks = tasks[:n_tasks]
        sizes = tasks[:, 2] - tasks[:, 1]
        bases = next_node + np.concatenate([[0], np.cumsum(2 * sizes - 2)[:-1]]).astype(np.int64)
        order = np.argsort(-sizes, kind="stable").astype(np.int64)
        _build_tasks(rec, ids, tasks, bases, order, nt, node_box, left, right, start, count, axis_of,
                     bins, max_leaf, traversal_cost)
    out = np.empty((cap, 8), np.float32)
    k, n_leaves, depth, cost = _flatten(node_box, left, right, start, count, axis_of, out, traversal_cost)
    nodes = np.ascontiguousarray(out[:k])
    return FlatBvh(nodes, ids, int(depth), int(n_leaves), float(cost), bins, max_leaf, float(traversal_cost))


# --------------------------------------------------------------------------- wide nodes


@nb.njit(cache=True)
def _collapse(nodes, width, boxes, child, count):
    """Collapse the flat BVH2 ``nodes`` into wide nodes (see ``collapse_wide``). Returns
    (n_wide_nodes, max_depth in wide levels)."""
    nu = nodes.view(np.uint32)
    # each wide node is made from one BVH2 node; pending: (bvh2 node, wide parent, slot, depth)
    stack = np.empty((256, 4), np.int64)
    stack[0, 0] = 0
    stack[0, 1] = -1
    stack[0, 2] = 0
    stack[0, 3] = 0
    sp = 1
    kw = 0
    max_depth = 0
    members = np.empty(width, np.int64)
    while sp > 0:
        sp -= 1
        src = stack[sp, 0]
        parent = stack[sp, 1]
        slot = stack[sp, 2]
        depth = stack[sp, 3]
        w = kw
        kw += 1
        if parent >= 0:
            child[parent, slot] = w
        if depth > max_depth:
            max_depth = depth
        members[0] = src
        nm = 1
        while nm < width:
            # open the interior member with the largest surface area
            pick = -1
            best = -1.0
            for j in range(nm):
                c = members[j]
                if (nu[c, 7] >> np.uint32(16)) != np.uint32(LEAF_AXIS):
                    area = _half_area(nodes[c, 0], nodes[c, 1], nodes[c, 2], nodes[c, 3], nodes[c, 4], nodes[c, 5])
                    if area > best:
                        best = area
                        pick = j
            if pick < 0:
                break
            c = members[pick]
            # keep the left/right order of the opened node in place (depth-first, near-far stable)
            for j in range(nm - 1, pick, -1):
                members[j + 1] = members[j]
            members[pick] = c + 1
            members[pick + 1] = np.int64(nu[c, 6])
            nm += 1
        for j in range(width):
            if j < nm:
                c = members[j]
                for a in range(6):
                    boxes[w, a, j] = nodes[c, a]
                if (nu[c, 7] >> np.uint32(16)) == np.uint32(LEAF_AXIS):
                    child[w, j] = np.int32(nu[c, 6])
                    count[w, j] = np.int32(nu[c, 7] & np.uint32(0xFFFF))
                else:
                    count[w, j] = 0
            else:
                for a in range(3):
                    boxes[w, a, j] = _F32_INF
                    boxes[w, 3 + a, j] = -_F32_INF
                child[w, j] = 0
                count[w, j] = 0
        # interior members become wide nodes, depth-first: push in reverse so slot 0 comes next
        for j in range(nm - 1, -1, -1):
            c = members[j]
            if (nu[c, 7] >> np.uint32(16)) != np.uint32(LEAF_AXIS):
                if sp + 1 > stack.shape[0]:
                    grown = np.empty((2 * stack.shape[0], 4), np.int64)
                    grown[:sp] = stack[:sp]
                    stack = grown
                stack[sp, 0] = c
                stack[sp, 1] = w
                stack[sp, 2] = j
                stack[sp, 3] = depth + 1
                sp += 1
    return kw, max_depth


def collapse_wide(bvh: FlatBvh, width: int) -> WideBvh:
    """Wide nodes of ``width`` (4 or 8) children made from ``bvh``'s nodes (module docstring).

    The root wide node is made from the BVH2 root, so a one-leaf tree gives one wide node with
    one used slot. Wide nodes are numbered depth-first too."""
    if width not in (4, 8):
        raise ValueError(f"collapse_wide: width must be 4 or 8, got {width}")
    k = bvh.n_nodes
    cap = max(1, k)
    boxes = np.empty((cap, 6, width), np.float32)
    child = np.empty((cap, width), np.int32)
    count = np.empty((cap, width), np.int32)
    kw, depth = _collapse(bvh.nodes, width, boxes, child, count)
    return WideBvh(np.ascontiguousarray(boxes[:kw]), np.ascontiguousarray(child[:kw]),
                   np.ascontiguousarray(count[:kw]), width, int(depth))


def stack_size(max_depth: int, width: int) -> int:
    """Traversal stack entries: a visit pops one entry and pushes at most ``width`` (math: the
    stack holds at most (width − 1) · depth + 1 entries); +2 of slack."""
    return (width - 1) * (max_depth + 1) + 2


def box_tests(nodes_visited: np.ndarray, width: int) -> np.ndarray:
    """Box tests per ray (``Hits.boxes``) from the nodes a traversal of this layout visited: a
    BVH2 node's own box is tested when it is visited (leaves included, bvh-cpu's and opencl-bvh's
    count), a wide node's ``width`` child boxes in one loop when it is visited (interior nodes
    only: leaves are stack entries, not nodes). Exact, so no kernel counts boxes apart."""
    return nodes_visited.copy() if width == 2 else nodes_visited * np.int32(width)
