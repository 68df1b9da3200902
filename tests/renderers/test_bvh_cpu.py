"""bvh-cpu specifics: the builder's invariants (every triangle referenced exactly once, child
boxes inside their parent's, depth-first layout, wide nodes made of the same leaves), and the
traversal's answers: widths 2 / 4 / 8 and packets give the same hits bit for bit on a real mesh,
and each agrees with the oracle. The contract rules themselves are the conformance suite's.
"""
from __future__ import annotations

import dataclasses

import numba as nb
import numpy as np
import pytest

from harness.contract import RayBatch
from harness.pipeline import primary_rays
from renderers._bvh import LEAF_AXIS, build_bvh, collapse_wide
from renderers.bvh_cpu import BvhCpu
from scenes import hardcases
from scenes.library import from_spec
from tests.conformance import checks
from tests.conformance import scenes_for_checks as S
from tests.conformance.checks import assert_hits_bitwise_equal


def mesh():
    """The bunny when the shared meshes are present, else a generated blob of similar size."""
    path = S.real_mesh_path()
    return from_spec(str(path)) if path is not None else from_spec("blob:20000")


@pytest.fixture(scope="module")
def scene():
    return mesh()


@pytest.fixture(scope="module")
def bvh(scene):
    return build_bvh(scene.vertices, scene.faces)


def _leaves(bvh):
    nu = bvh.nodes_u32
    leaf = (nu[:, 7] >> 16) == LEAF_AXIS
    return np.flatnonzero(leaf), nu[leaf, 6].astype(np.int64), (nu[leaf, 7] & 0xFFFF).astype(np.int64)


def _tri_boxes(scene):
    tri = scene.vertices.astype(np.float32)[scene.faces]
    return tri.min(axis=1), tri.max(axis=1)


def test_bvh_references_every_triangle_once(scene, bvh):
    m = scene.n_triangles
    assert np.array_equal(np.sort(bvh.tri_index), np.arange(m))
    _, first, count = _leaves(bvh)
    order = np.argsort(first)
    ends = first[order] + count[order]
    # the leaves' ranges tile [0, m) without gaps or overlaps
    assert first[order][0] == 0 and ends[-1] == m and np.array_equal(first[order][1:], ends[:-1])
    assert (count >= 1).all() and count.max() <= bvh.max_leaf


def test_bvh_child_boxes_inside_parent_boxes(scene, bvh):
    nodes, nu = bvh.nodes, bvh.nodes_u32
    interior = np.flatnonzero((nu[:, 7] >> 16) != LEAF_AXIS)
    for child in (interior + 1, nu[interior, 6].astype(np.int64)):
        assert (nodes[child, :3] >= nodes[interior, :3]).all()
        assert (nodes[child, 3:6] <= nodes[interior, 3:6]).all()
    leaves, first, count = _leaves(bvh)
    lo, hi = _tri_boxes(scene)
    owner = np.repeat(leaves, count)
    tris = np.concatenate([bvh.tri_index[f:f + c] for f, c in zip(first, count)])
    assert (lo[tris] >= nodes[owner, :3]).all() and (hi[tris] <= nodes[owner, 3:6]).all()


def test_bvh_layout_is_depth_first(bvh):
    """Node i's subtree is the contiguous range [i, end): the left child is i + 1 and the second
    child starts right after the left child's subtree (pbrt-v4's ``flattenBVH``)."""
    nu = bvh.nodes_u32
    k = bvh.n_nodes
    end = np.empty(k, np.int64)
    for i in range(k - 1, -1, -1):  # children have larger indices: fill bottom-up
        if (nu[i, 7] >> 16) == LEAF_AXIS:
            end[i] = i + 1
        else:
            second = int(nu[i, 6])
            assert i + 1 < second < k, f"node {i}: second child {second} out of order"
            assert end[i + 1] == second, f"node {i}: left subtree ends at {end[i + 1]}, second child {second}"
            end[i] = end[second]
    assert end[0] == k


@pytest.mark.parametrize("width", [4, 8])
def test_wide_nodes_hold_the_same_leaves_inside_their_boxes(bvh, width):
    wide = collapse_wide(bvh, width)
    used = wide.count > 0
    leaf_ranges = sorted(zip(wide.child[used].tolist(), wide.count[used].tolist()))
    _, first, count = _leaves(bvh)
    assert leaf_ranges == sorted(zip(first.tolist(), count.tolist()))
    interior = (wide.count == 0) & (wide.boxes[:, 0, :] <= wide.boxes[:, 3, :])
    parent, slot = np.nonzero(interior)
    kid = wide.child[parent, slot]
    assert (kid > parent).all()  # depth-first: children after their parent
    for a in range(3):
        assert (wide.boxes[kid, a, :].min(axis=1) >= wide.boxes[parent, a, slot]).all()
        assert (wide.boxes[kid, 3 + a, :].max(axis=1) <= wide.boxes[parent, 3 + a, slot]).all()
    # every wide node except the root is referenced exactly once
    assert np.array_equal(np.sort(kid), np.arange(1, wide.n_nodes))


def test_build_does_not_depend_on_the_thread_count(scene):
    threads = nb.get_num_threads()
    try:
        nb.set_num_threads(1)
        serial = build_bvh(scene.vertices, scene.faces)
    finally:
        nb.set_num_threads(threads)
    parallel = build_bvh(scene.vertices, scene.faces)
    if threads > 1:
        assert np.array_equal(serial.nodes.view(np.uint32), parallel.nodes.view(np.uint32))
        assert np.array_equal(serial.tri_index, parallel.tri_index)


def test_coincident_centroids_split_into_bounded_leaves():
    """Many copies of one triangle: no bin separates them, so equal-count halves keep every leaf
    within max_leaf, and the closest hit is the lowest id among the copies."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    f = np.zeros((300, 3), np.int32) + np.array([0, 1, 2], np.int32)
    bvh = build_bvh(v, f, max_leaf=4)
    _, _, count = _leaves(bvh)
    assert count.max() <= 4 and count.sum() == 300
    rays = RayBatch.make(np.array([[0.2, 0.2, 1.0]]), np.array([[0.0, 0.0, -1.0]]))
    for width in (2, 4, 8):
        r = BvhCpu(width=width, max_leaf=4)
        r.build(_soup_scene(v, f))
        h = r.intersect(rays)
        assert h.prim[0] == 0 and h.t[0] == np.float32(1.0)


def _soup_scene(v, f):
    """A scene of the given triangles (the soup scene's camera and lights)."""
    return dataclasses.replace(S.soup(4), vertices=v, faces=f, albedo=np.full((len(f), 3), 0.5, np.float32))


@pytest.fixture(scope="module")
def camera_rays(scene):
    return primary_rays(scene.camera.with_resolution(160, 120))


@pytest.fixture(scope="module")
def reference(scene, camera_rays):
    r = BvhCpu(width=2, packets=False)
    r.build(scene)
    return r.intersect(camera_rays)


@pytest.mark.parametrize("params", [{"width": 2}, {"width": 4}, {"width": 8}],
                         ids=lambda p: f"width={p['width']}")
def test_widths_and_packets_give_identical_hits(scene, camera_rays, reference, params):
    r = BvhCpu(**params)
    r.build(scene)
    assert_hits_bitwise_equal(r.intersect(camera_rays), reference, f"bvh-cpu {params} vs width 2 single rays")
    linear = RayBatch(camera_rays.origins, camera_rays.directions, camera_rays.tmin, camera_rays.tmax)
    assert_hits_bitwise_equal(r.intersect(linear), reference, f"bvh-cpu {params}, no image width")
    counted = r.intersect(camera_rays, counters=True)
    assert_hits_bitwise_equal(counted, reference, f"bvh-cpu {params}, counters")
    assert np.array_equal(r.occluded(camera_rays), reference.hit)


@pytest.mark.parametrize("width", [2, 4, 8])
def test_box_tests_are_counted_per_ray(scene, camera_rays, width):
    """Hits.boxes: a BVH2 tests the box of each node it visits, a wide BVH the W child boxes of
    each interior node it visits. A ray that misses the whole mesh tests the root's box(es) only:
    1 box and 1 node for the BVH2, W boxes for one wide node, and no triangle."""
    r = BvhCpu(width=width)
    r.build(scene)
    counted = r.intersect(camera_rays, counters=True)
    assert counted.boxes is not None and counted.boxes.dtype == np.int32
    assert np.array_equal(counted.boxes, counted.nodes * (1 if width == 2 else width))
    assert (counted.boxes[counted.hit] >= 2).all() if width == 2 else (counted.boxes >= width).all()
    lo, hi = scene.vertices.min(axis=0), scene.vertices.max(axis=0)
    away = RayBatch.make(np.tile(hi + (hi - lo), (5, 1)), np.tile([1.0, 0.5, 0.25], (5, 1)))
    missed = r.intersect(away, counters=True)
    assert not missed.hit.any()
    assert (missed.boxes == (1 if width == 2 else width)).all() and (missed.nodes == 1).all()
    assert (missed.tris == 0).all()
    assert r.intersect(camera_rays).boxes is None  # counted only when asked


@pytest.mark.parametrize("robust", [False, True], ids=["fast", "robust"])
def test_widths_agree_on_random_rays_and_windows(scene, robust):
    """Incoherent rays from inside and outside the mesh with tmin / tmax cuts and zero direction
    components: all widths, and packets, answer alike."""
    rng = np.random.default_rng(12345)
    lo, hi = scene.vertices.min(axis=0), scene.vertices.max(axis=0)
    n = 3000
    o = rng.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo), (n, 3))
    d = rng.normal(size=(n, 3))
    d[rng.random((n, 3)) < 0.1] = 0.0
    rays = RayBatch.make(o, d, tmin=rng.uniform(0, 0.05, n), tmax=rng.choice([np.inf, 0.3, 1.0], n))
    answers = []
    for width in (2, 4, 8):
        r = BvhCpu(width=width, robust=robust)
        r.build(scene)
        answers.append((width, r.intersect(rays), r.occluded(rays)))
    # The same rays as a 4-pixel-wide image: intersect takes 4×4 packets of unrelated rays.
    tiled = RayBatch(rays.origins, rays.directions, rays.tmin, rays.tmax, width=4)
    packed = BvhCpu(width=2, robust=robust)
    packed.build(scene)
    answers.append(("2 in 4x4 tiles", packed.intersect(tiled), packed.occluded(tiled)))
    for width, h, occ in answers[1:]:
        assert_hits_bitwise_equal(h, answers[0][1], f"width {width} vs 2 (robust={robust})")
        assert np.array_equal(occ, answers[0][2])
    assert np.array_equal(answers[0][2], answers[0][1].hit)


@pytest.mark.parametrize("width", [2, 4, 8])
def test_agrees_with_the_oracle_on_a_real_mesh(width):
    checks.check_matches_oracle_on_real_mesh(BvhCpu(width=width))
    checks.check_matches_oracle_on_stairs(BvhCpu(width=width))


@pytest.mark.parametrize("width", [2, 4, 8])
def test_robust_mode_does_not_leak_on_hard_cases(width):
    """Rays that must hit (the closed-mesh hard cases) all hit in robust mode, at every width."""
    r = BvhCpu(width=width, robust=True)
    for name in ("edges_cube", "edges_sphere", "needle_fan"):
        case = hardcases.get_case(name)
        r.build(case.scene)
        h = r.intersect(RayBatch(*case.rays))
        must = case.expect["must_hit"]
        assert must.any()
        assert h.hit[must].all(), f"{name}: {int((~h.hit[must]).sum())} must-hit rays miss at width {width}"


@pytest.mark.parametrize("which", ["fixture", "cornell"])
def test_occlusion_packets_agree_with_single_rays_on_shadow_rays(which, scene, camera_rays, reference):
    """Shadow rays toward the lights (16 consecutive rays a packet) and the same rays with tmax
    cut short: packets and single rays block exactly the same rays. The Cornell box always has
    shadows (its boxes block the light); the fixture's scene (the bunny, or without the shared
    meshes a blob, which shades itself only by facing away) need not."""
    from harness.pipeline import shadow_rays

    if which == "cornell":
        scene = from_spec("cornell")
        camera_rays = primary_rays(scene.camera.with_resolution(160, 120))
        ref = BvhCpu(width=2, packets=False)
        ref.build(scene)
        reference = ref.intersect(camera_rays)
    sh = shadow_rays(scene, camera_rays, reference).batch
    short = RayBatch(sh.origins, sh.directions, sh.tmin, np.ascontiguousarray(sh.tmax * np.float32(0.5)))
    packet, single = BvhCpu(width=2), BvhCpu(width=2, packets=False)
    packet.build(scene)
    single.build(scene)
    for rays in (sh, short, camera_rays):
        a, b = packet.occluded(rays), single.occluded(rays)
        assert a.dtype == np.bool_ and np.array_equal(a, b), f"{int((a != b).sum())} of {len(rays)} differ"
    if which == "cornell":
        assert packet.occluded(sh).any() and not packet.occluded(sh).all()
