"""kd-cpu specifics: the builder's flat layout and statistics, the traversal's corner cases
(split-plane ties, zero direction components, degenerate scenes, deep stacks) and the case where
the paper's Algorithm 1 returns a hit that is not the closest.

Brute force (``naive``, the same float32 Möller–Trumbore) is the reference: kd-cpu must agree
with it exactly, prim for prim, because both run the very same triangle test.
"""
from __future__ import annotations

import numpy as np
import pytest

from harness.contract import RayBatch
from harness.errors import UserError
from renderers._kdtree import LEAF, FlatKdTree, build_kdtree
from renderers._numba_tri import pack_triangles
from renderers.kd_cpu import KdCpu
from renderers.naive import Naive
from scenes.model import Camera, Scene


def make_scene(vertices, faces, name="test") -> Scene:
    v = np.asarray(vertices, np.float32).reshape(-1, 3)
    return Scene(name=name, vertices=v, faces=np.asarray(faces, np.int32).reshape(-1, 3),
                 albedo=np.full(3, 0.8, np.float32),
                 camera=Camera(eye=[0.0, 0.0, 10.0], look_at=[0.0, 0.0, 0.0]))


def soup(m: int, seed: int = 12345, spread: float = 10.0, size: float = 0.5) -> Scene:
    rng = np.random.default_rng(seed)
    centres = rng.random((m, 1, 3)) * spread
    tri = centres + rng.normal(size=(m, 3, 3)) * size
    return make_scene(tri.reshape(-1, 3), np.arange(3 * m).reshape(-1, 3))


def random_rays(n: int, lo: float, hi: float, seed: int = 7) -> RayBatch:
    rng = np.random.default_rng(seed)
    o = rng.random((n, 3)) * (hi - lo) + lo
    d = rng.normal(size=(n, 3))
    d[::5, 0] = 0.0
    d[::7, 1] = -0.0
    d[::11, 2] = 0.0
    return RayBatch.make(o, d)


def reference(scene: Scene, rays: RayBatch):
    r = Naive()
    r.build(scene)
    return r.intersect(rays), r.occluded(rays)


def kd(scene: Scene, **params) -> KdCpu:
    r = KdCpu(**params)
    r.build(scene)
    return r


def assert_same_hits(scene, rays, renderer, label=""):
    ref, ref_occ = reference(scene, rays)
    hits = renderer.intersect(rays)
    assert not np.isnan(hits.t).any() and not np.isnan(hits.u).any() and not np.isnan(hits.v).any()
    bad = np.flatnonzero(hits.prim != ref.prim)
    assert bad.size == 0, (
        f"{label}: {bad.size} of {len(rays)} rays disagree with brute force (first: ray {bad[0]}, "
        f"kd prim {hits.prim[bad[0]]} t {hits.t[bad[0]]}, brute prim {ref.prim[bad[0]]} t {ref.t[bad[0]]})")
    hit = ref.prim >= 0
    np.testing.assert_array_equal(hits.t[hit], ref.t[hit])
    assert np.all(np.isinf(hits.t[~hit]))
    occ = renderer.occluded(rays)
    np.testing.assert_array_equal(occ, ref_occ)
    return ref


# --------------------------------------------------------------------------- Algorithm 1


def algorithm1_scene() -> Scene:
    """Root box x in [0, 10] (the longest axis), so the median split is x = 5.

    Triangle 0 straddles the plane (referenced by both children); the ray along +x hits it at
    x = 8, beyond the plane. Triangle 1 lies in x = 6, in the far child only, and is hit first.
    """
    t0 = [[0, -3, -1.5], [10, -3, 1.0], [10, 4, 1.0]]
    t1 = [[6, 0, 0], [6, 1.5, 0], [6, 0, 1.5]]
    return make_scene(t0 + t1, [[0, 1, 2], [3, 4, 5]], name="algorithm1")


def algorithm1_traverse(tree: FlatKdTree, packed: np.ndarray, o, d) -> int:
    """The paper's Algorithm 1, literally: recurse into the closer box, and into the farther box
    only if no intersection was found yet. Returns the prim id it reports (-1: none)."""
    inv = np.divide(1.0, d, out=np.full(3, np.inf), where=d != 0)

    def mt(i):
        p0, e1, e2 = packed[i, 0:3], packed[i, 3:6], packed[i, 6:9]
        p = np.cross(d, e2)
        det = e1 @ p
        if det == 0:
            return np.inf
        s = o - p0
        u = (s @ p) / det
        q = np.cross(s, e1)
        v = (d @ q) / det
        t = (e2 @ q) / det
        return t if (0 <= u <= 1 and v >= 0 and u + v <= 1 and t >= 0) else np.inf

    def rec(node, t0, t1):
        info = int(tree.nodes[node, 1])
        if info & 3 == LEAF:
            start, n = int(tree.nodes[node, 0]), info >> 2
            ts = [(mt(int(i)), int(i)) for i in tree.tri_index[start:start + n]]
            ts = [x for x in ts if np.isfinite(x[0])]
            return min(ts)[1] if ts else -1
        axis, s = info & 3, float(tree.split_positions[node])
        below, above = node + 1, info >> 2
        near, far = (below, above) if o[axis] < s else (above, below)
        tp = (s - o[axis]) * inv[axis]
        hit = -1
        if not (tp < t0):  # the ray meets the closer box
            hit = rec(near, t0, min(t1, tp))
        if hit < 0 and 0 < tp <= t1:  # no intersection yet AND the ray meets the farther box
            hit = rec(far, max(t0, tp), t1)
        return hit

    return rec(0, 0.0, np.inf)


def test_kd_returns_closest_hit_where_algorithm1_does_not():
    scene = algorithm1_scene()
    o = np.array([-1.0, 0.5, 0.5])
    d = np.array([1.0, 0.0, 0.0])
    rays = RayBatch.make(o, d)
    ref, _ = reference(scene, rays)
    assert ref.prim[0] == 1 and ref.t[0] == pytest.approx(7.0)

    tree = build_kdtree(scene.vertices, scene.faces, split="median", max_depth=1)
    axis = int(tree.nodes[0, 1]) & 3
    assert axis == 0 and tree.split_positions[0] == 5.0
    # the straddling triangle is in the near (below) child: that is what Algorithm 1 trips on
    below_leaf = tree.tri_index[tree.nodes[1, 0]: tree.nodes[1, 0] + (tree.nodes[1, 1] >> 2)]
    assert 0 in below_leaf and 1 not in below_leaf
    packed = pack_triangles(scene.vertices, scene.faces).astype(np.float64)
    assert algorithm1_traverse(tree, packed, o, d) == 0, "the test no longer exposes Algorithm 1"

    for params in ({"split": "median", "max_depth": 1}, {"split": "median"}, {"split": "sah"}):
        hits = kd(scene, **params).intersect(rays)
        assert hits.prim[0] == 1 and hits.t[0] == ref.t[0], params


# --------------------------------------------------------------------------- traversal corners


def plane_scene() -> Scene:
    """Box x in [0, 10]; median split at x = 5. Triangle 0 touches the plane from above (its edge
    lies in x = 5), triangle 1 from below, triangle 2 lies in the plane x = 5, triangle 3 straddles,
    triangle 4 is a far wall that makes x the longest axis."""
    v = [
        [5, 3, -1], [7, 3, -1], [5, 3, 2],       # 0: in y = 3, x in [5, 7]
        [3, 6, -1], [5, 6, -1], [5, 6, 2],       # 1: in y = 6, x in [3, 5]
        [5, 0, -1], [5, 2, -1], [5, 0, 2],       # 2: in the plane x = 5
        [4, 8, -1], [6, 8, -1], [4, 8, 2],       # 3: straddles x = 5 in y = 8
        [0, -1, -1], [0, 9, -1], [0, -1, 3],     # 4: wall at x = 0
        [10, -1, -1], [10, 9, -1], [10, -1, 3],  # 5: wall at x = 10
    ]
    return make_scene(v, np.arange(18).reshape(-1, 3), name="plane")


def test_kd_split_ties_visit_both_children():
    scene = plane_scene()
    tree = build_kdtree(scene.vertices, scene.faces, split="median", max_depth=3)
    assert int(tree.nodes[0, 1]) & 3 == 0 and tree.split_positions[0] == 5.0
    o, d = [], []
    # rays lying in the split plane (d.x = 0, o.x = 5), travelling +y and -y: they graze triangles
    # 0 and 1 along the edges that lie in the plane
    for z in (-0.5, 0.0, 0.5, 1.0):
        o += [[5, -2, z], [5, 10, z]]
        d += [[0, 1, 0], [0, -1, 0]]
    # origins on the plane, leaving it to either side, and with -0.0 / +0.0 components
    for y in (0.5, 1.0, 3.0, 6.0, 8.0):
        for dx in (1.0, -1.0, 0.0, -0.0):
            o.append([5, y, 0.25])
            d.append([dx, 0.0, -0.0])
    # rays crossing the plane exactly at a triangle lying in it
    o += [[1, 1, 0.5], [9, 1, 0.5], [1, 8, 0.5], [9, 8, 0.5]]
    d += [[1, 0, 0], [-1, 0, 0], [1, 0, 0], [-1, 0, 0]]
    rays = RayBatch.make(np.array(o), np.array(d))
    for params in ({"split": "median", "max_depth": 3}, {"split": "sah"}):
        ref = assert_same_hits(scene, rays, kd(scene, **params), str(params))
    # the in-plane rays do find the triangles touching the plane (the test is not vacuous)
    assert set(ref.prim[:8]) & {0, 1}
    assert ref.prim[-4] == 2 and ref.prim[-3] == 2


def test_kd_zero_direction_components_no_nan():
    scene = soup(300)
    lo, hi = scene.vertices.min(axis=0), scene.vertices.max(axis=0)
    o = []
    d = []
    rng = np.random.default_rng(3)
    # origins exactly on the root box's slabs with zero (and -0.0) components along them
    for k in range(3):
        for bound in (lo, hi):
            for sign in (0.0, -0.0):
                p = rng.random((20, 3)) * (hi - lo) + lo
                p[:, k] = bound[k]
                q = rng.normal(size=(20, 3))
                q[:, k] = sign
                o.append(p)
                d.append(q)
    o.append(rng.random((50, 3)) * (hi - lo) + lo)
    d.append(np.tile([[0.0, -0.0, 1.0]], (50, 1)))
    rays = RayBatch.make(np.concatenate(o), np.concatenate(d))
    for split in ("median", "sah"):
        renderer = kd(scene, split=split)
        assert_same_hits(scene, rays, renderer, split)
        hits = renderer.intersect(rays, counters=True)
        assert not np.isnan(hits.t).any()


def test_kd_agrees_with_brute_force_on_random_soup():
    scene = soup(1500)
    rays = random_rays(5000, -2.0, 12.0)
    shapes = {}
    for params in ({"split": "median"}, {"split": "median", "max_depth": 12, "leaf_size": 0},
                   {"split": "sah"}, {"split": "sah", "intersection_cost": 20.0, "empty_bonus": 0.9}):
        r = KdCpu(**params)
        info = r.build(scene)
        ref = assert_same_hits(scene, rays, r, str(params))
        shapes[str(params)] = (info.nodes, info.leaves, info.max_depth, info.tri_refs)
    assert (ref.prim >= 0).mean() > 0.2  # enough hits for the comparison to mean something
    # Four different trees, all equal to brute force: otherwise the parameters were not applied
    # and the loop compared one tree four times.
    assert len(set(shapes.values())) == 4, shapes


def test_kd_ray_starting_inside_the_scene():
    scene = soup(800)
    rng = np.random.default_rng(11)
    rays = RayBatch.make(rng.random((3000, 3)) * 6 + 2, rng.normal(size=(3000, 3)), tmin=0.0,
                         tmax=rng.random(3000).astype(np.float32) * 5 + 0.1)
    assert_same_hits(scene, rays, kd(scene), "inside")


def test_kd_counters_do_not_change_hits():
    scene = soup(500)
    rays = random_rays(2000, -1.0, 11.0)
    r = kd(scene)
    plain = r.intersect(rays)
    counted = r.intersect(rays, counters=True)
    assert plain.nodes is None and plain.tris is None
    np.testing.assert_array_equal(plain.prim, counted.prim)
    np.testing.assert_array_equal(plain.t, counted.t)
    assert counted.nodes.dtype == np.int32 and counted.tris.dtype == np.int32
    # a ray that enters the root box visits at least the root; brute force tests more
    assert (counted.nodes >= 0).all() and counted.nodes.max() >= 1
    assert counted.tris.mean() < 500


# --------------------------------------------------------------------------- degenerate inputs


@pytest.mark.parametrize("split", ["median", "sah"])
def test_kd_all_triangles_in_one_plane(split):
    rng = np.random.default_rng(5)
    tri = rng.random((200, 3, 3)) * 10
    tri[:, :, 2] = 1.5  # zero-thickness bounding box
    scene = make_scene(tri.reshape(-1, 3), np.arange(600).reshape(-1, 3))
    o = np.column_stack([rng.random((2000, 2)) * 12 - 1, np.full(2000, 5.0)])
    d = np.column_stack([rng.normal(size=(2000, 2)) * 0.2, -np.ones(2000)])
    rays = RayBatch.make(o, d)
    r = kd(scene, split=split)
    ref = assert_same_hits(scene, rays, r, "plane")
    assert ref.hit.mean() > 0.3
    tree = r._tree
    assert tree.lo[2] == tree.hi[2] == np.float32(1.5)


@pytest.mark.parametrize("split", ["median", "sah"])
def test_kd_all_triangles_identical(split):
    tri = np.tile(np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], np.float32), (50, 1, 1))
    scene = make_scene(tri.reshape(-1, 3), np.arange(150).reshape(-1, 3))
    rng = np.random.default_rng(2)
    o = np.column_stack([rng.random((500, 2)) * 1.2 - 0.1, np.full(500, 1.0)])
    rays = RayBatch.make(o, [[0.0, 0.0, -1.0]] * 500)
    ref = assert_same_hits(scene, rays, kd(scene, split=split), "identical")
    assert set(ref.prim[ref.hit]) == {0}  # equal t: lowest prim id


@pytest.mark.parametrize("params", [{"split": "sah"}, {"split": "median"}, {"max_depth": 0}])
def test_kd_one_triangle(params):
    scene = make_scene([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    rays = RayBatch.make([[0.2, 0.2, 1.0], [0.9, 0.9, 1.0], [0.2, 0.2, -1.0]],
                         [[0, 0, -1], [0, 0, -1], [0, 0, -1]])
    hits = kd(scene, **params).intersect(rays)
    assert list(hits.prim) == [0, -1, -1]
    assert hits.t[0] == pytest.approx(1.0)


def test_kd_max_depth_zero_is_one_leaf():
    scene = soup(300)
    r = kd(scene, max_depth=0)
    tree = r._tree
    assert tree.n_nodes == 1 and tree.n_leaves == 1 and tree.max_depth == 0
    assert int(tree.nodes[0, 1]) & 3 == LEAF and int(tree.nodes[0, 1]) >> 2 == 300
    assert_same_hits(scene, random_rays(1000, -1.0, 11.0), r, "max_depth=0")


def test_kd_empty_leaves_only_tree():
    # triangles far from the rays' region: a median tree of depth 6 has many empty leaves, and
    # rays through the empty part must traverse them and miss cleanly
    tri = np.array([[[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], [[10, 10, 10], [10.1, 10, 10], [10, 10.1, 10]]])
    scene = make_scene(tri.reshape(-1, 3), [[0, 1, 2], [3, 4, 5]])
    r = kd(scene, split="median", max_depth=6, leaf_size=0)
    tree = r._tree
    assert tree.n_empty_leaves > 0 and tree.n_leaves - tree.n_empty_leaves >= 2
    rng = np.random.default_rng(8)
    rays = RayBatch.make(rng.random((2000, 3)) * 10, rng.normal(size=(2000, 3)))
    assert_same_hits(scene, rays, r, "empty leaves")


def test_kd_deep_tree_stack_is_sized_from_depth():
    # a tiny triangle in one corner of a unit box, a point-like one in the opposite corner, and
    # leaf_size 0: the median split halves the box 60 times around each, so the tree is 60 levels
    # deep; a fixed 32-entry stack would overflow. The stack is sized from the tree's max depth.
    v = [[0, 0, 0], [1e-9, 0, 0], [0, 1e-9, 0], [1, 1, 1], [1, 1, 1], [1, 1, 1]]
    scene = make_scene(v, [[0, 1, 2], [3, 4, 5]])
    r = kd(scene, split="median", max_depth=60, leaf_size=0)
    assert r._tree.max_depth == 60 and r._tree.n_nodes < 1000
    rng = np.random.default_rng(9)
    o = np.column_stack([rng.random((200, 2)) * 4e-10, np.ones(200)])
    d = np.tile([[0.0, 0.0, -1.0]], (200, 1))
    rays = RayBatch.make(np.concatenate([o, rng.random((500, 3))]),
                         np.concatenate([d, rng.normal(size=(500, 3))]))
    ref = assert_same_hits(scene, rays, r, "deep")
    assert ref.hit[:200].mean() > 0.3


# --------------------------------------------------------------------------- build and layout


def walk(tree: FlatKdTree):
    """Check the flat layout's invariants; return (depths of leaves, subtree end of root)."""
    leaf_depths = []

    def rec(i, depth):
        assert 0 <= i < tree.n_nodes
        info = int(tree.nodes[i, 1])
        if info & 3 == LEAF:
            start, n = int(tree.nodes[i, 0]), info >> 2
            assert 0 <= start and start + n <= len(tree.tri_index)
            leaf_depths.append(depth)
            return i + 1  # depth-first: the next free slot
        above = info >> 2
        end_below = rec(i + 1, depth + 1)  # below child = i + 1
        assert above == end_below, f"node {i}: above child {above}, below subtree ends at {end_below}"
        return rec(above, depth + 1)

    end = rec(0, 0)
    return leaf_depths, end


@pytest.mark.parametrize("split", ["median", "sah"])
def test_kd_layout_invariants_and_stats(split):
    scene = soup(2000)
    tree = build_kdtree(scene.vertices, scene.faces, split=split)
    assert tree.nodes.dtype == np.uint32 and tree.nodes.shape[1] == 2 and tree.nodes.flags.c_contiguous
    assert tree.tri_index.dtype == np.int32 and tree.lo.dtype == tree.hi.dtype == np.float32
    depths, end = walk(tree)
    assert end == tree.n_nodes  # every node reachable, none left over
    assert tree.n_leaves == len(depths) and tree.n_nodes == 2 * tree.n_leaves - 1
    assert tree.max_depth == max(depths)
    counts = [int(tree.nodes[i, 1]) >> 2 for i in range(tree.n_nodes) if int(tree.nodes[i, 1]) & 3 == LEAF]
    assert sum(counts) == tree.tri_refs == len(tree.tri_index)
    assert tree.n_empty_leaves == sum(c == 0 for c in counts)
    assert tree.mean_leaf_tris == pytest.approx(tree.tri_refs / tree.n_leaves)
    assert tree.nbytes == tree.nodes.nbytes + tree.tri_index.nbytes
    assert set(np.unique(tree.tri_index)) == set(range(scene.n_triangles))
    # split positions of interior nodes lie inside the root box
    interior = (tree.nodes[:, 1] & 3) != LEAF
    s = tree.split_positions[interior]
    axes = (tree.nodes[interior, 1] & 3).astype(int)
    assert np.all(s >= tree.lo[axes]) and np.all(s <= tree.hi[axes])

    info = kd(scene, split=split).build(scene)
    assert info.nodes == tree.n_nodes and info.leaves == tree.n_leaves
    assert info.tri_refs == tree.tri_refs and info.accel_bytes == tree.nbytes
    assert info.max_depth == tree.max_depth and info.empty_leaves == tree.n_empty_leaves
    assert info.extra["duplication"] == pytest.approx(tree.tri_refs / scene.n_triangles)


def test_kd_build_is_idempotent():
    scene = soup(1000)
    for split in ("median", "sah"):
        a = build_kdtree(scene.vertices, scene.faces, split=split)
        b = build_kdtree(scene.vertices, scene.faces, split=split)
        np.testing.assert_array_equal(a.nodes, b.nodes)
        np.testing.assert_array_equal(a.tri_index, b.tri_index)
        r = KdCpu(split=split)
        rays = random_rays(1000, -1.0, 11.0)
        r.build(scene)
        h1 = r.intersect(rays)
        r.build(scene)
        h2 = r.intersect(rays)
        np.testing.assert_array_equal(h1.prim, h2.prim)
        np.testing.assert_array_equal(h1.t, h2.t)


def test_kd_default_max_depth_follows_pbrt_for_sah_and_paper_for_median():
    scene = soup(1024)
    assert kd(scene).build(scene).extra["max_depth_limit"] == round(8 + 1.3 * 10)
    assert kd(scene, split="median").build(scene).extra["max_depth_limit"] == 8


def test_kd_perfect_splits_cut_references():
    # one long diagonal triangle in a box of many small ones: clipping its bounds to each child
    # keeps it out of the children its bounding box overlaps but the triangle itself does not
    rng = np.random.default_rng(4)
    small = rng.random((400, 1, 3)) * 10 + rng.normal(size=(400, 3, 3)) * 0.05
    diag = np.array([[[0, 0, 0], [10, 10, 10], [10, 10.2, 10]]])
    scene = make_scene(np.concatenate([diag, small]).reshape(-1, 3), np.arange(1203).reshape(-1, 3))
    tree = build_kdtree(scene.vertices, scene.faces, split="median", max_depth=9, leaf_size=0)
    leaves_with_diag = np.isin(tree.tri_index, [0]).sum()
    assert leaves_with_diag < 2 ** 9 // 8  # its box would overlap every leaf
    assert_same_hits(scene, random_rays(2000, 0.0, 10.0), kd(scene, split="median", max_depth=9, leaf_size=0))


def test_kd_rejects_bad_input():
    with pytest.raises(UserError, match="unknown split"):
        build_kdtree(np.zeros((3, 3)), [[0, 1, 2]], split="middle")
    with pytest.raises(UserError, match="NaN"):
        build_kdtree(np.array([[0, 0, 0], [1, 0, np.nan], [0, 1, 0]]), [[0, 1, 2]])
    with pytest.raises(UserError, match="split"):
        KdCpu(split="spatial")


def test_kd_parallel_subtree_build_equals_serial(monkeypatch):
    import renderers._kdtree as kdtree

    scene = soup(3000)
    for split in ("median", "sah"):
        monkeypatch.setattr(kdtree, "PARALLEL_MIN_TRIANGLES", 10**9)
        serial = build_kdtree(scene.vertices, scene.faces, split=split)
        monkeypatch.setattr(kdtree, "PARALLEL_MIN_TRIANGLES", 0)
        monkeypatch.setattr(kdtree, "_build_threads", lambda: 3)  # 3 threads: the top tree is cut into ~12 subtree tasks
        parallel = build_kdtree(scene.vertices, scene.faces, split=split)
        np.testing.assert_array_equal(serial.nodes, parallel.nodes)
        np.testing.assert_array_equal(serial.tri_index, parallel.tri_index)
        assert (serial.max_depth, serial.n_leaves, serial.n_empty_leaves) == (
            parallel.max_depth, parallel.n_leaves, parallel.n_empty_leaves)
