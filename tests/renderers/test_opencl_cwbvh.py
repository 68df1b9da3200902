"""opencl-cwbvh specifics: the compressed nodes bound what they must (every slot's dequantised box
holds every triangle below it, in exact arithmetic; every triangle and node is reached once), and
the traversal of those nodes returns bvh-cpu's hits bit for bit, closest and any hit, in both
modes, on the bunny (a blob stand-in without the meshes folder) and on the conformance suite's
degenerate rays. The contract rules are the conformance suite's."""
from __future__ import annotations

import numpy as np
import pytest

from harness.contract import RayBatch
from harness.errors import UserError
from harness.pipeline import primary_rays, shadow_rays
from harness.testing.checks import hard_rays
from renderers._bvh import build_bvh, collapse_wide
from renderers._cwbvh import (MAX_LEAF, compress_wide, dequantised_boxes, interior_children, leaf_ranges,
                              slot_kinds)
from renderers.bvh_cpu import BvhCpu
from renderers.opencl_cwbvh import MAX_STACK, stack_size_for
from scenes.library import from_spec
from tests.conformance import scenes_for_checks as S
from tests.conformance.checks import assert_hits_bitwise_equal
from tests.conftest import available_renderer_class


@pytest.fixture(scope="module")
def scene():
    path = S.real_mesh_path()
    return from_spec(str(path)) if path is not None else from_spec("blob:20000")


def _subtree_bounds(cw, vertices, faces):
    """(K, 6) float64 box of every node's triangles, leaves up (nodes are numbered breadth-first,
    so every child comes after its parent)."""
    tri = vertices.astype(np.float64)[faces]
    first, count = leaf_ranges(cw.nodes)
    kids = interior_children(cw.nodes)
    out = np.empty((cw.n_nodes, 6))
    for k in range(cw.n_nodes - 1, -1, -1):
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for s in range(8):
            if count[k, s]:
                pts = tri[cw.tri_index[first[k, s]:first[k, s] + count[k, s]]].reshape(-1, 3)
                lo, hi = np.minimum(lo, pts.min(axis=0)), np.maximum(hi, pts.max(axis=0))
            elif kids[k, s] >= 0:
                lo, hi = np.minimum(lo, out[kids[k, s], :3]), np.maximum(hi, out[kids[k, s], 3:])
        out[k] = np.concatenate([lo, hi])
    return out


def test_dequantised_boxes_hold_every_triangle_below_them():
    sc = from_spec("blob:3000")
    bvh = build_bvh(sc.vertices, sc.faces)
    cw = compress_wide(collapse_wide(bvh, 8), bvh.tri_index)
    assert np.array_equal(np.sort(cw.tri_index), np.arange(sc.n_triangles))
    kids = interior_children(cw.nodes)
    assert np.array_equal(np.sort(kids[kids >= 0]), np.arange(1, cw.n_nodes))  # every node once, root aside
    assert cw.nodes.itemsize == 80 and cw.nbytes == 80 * cw.n_nodes + 4 * sc.n_triangles
    boxes = dequantised_boxes(cw.nodes)
    sub = _subtree_bounds(cw, sc.vertices, sc.faces)
    kinds = slot_kinds(cw.nodes)
    first, count = leaf_ranges(cw.nodes)
    tri = sc.vertices.astype(np.float64)[sc.faces]
    checked = 0
    for k in range(cw.n_nodes):
        for s in range(8):
            if kinds[k, s] == 1:
                need = sub[kids[k, s]]
            elif kinds[k, s] == 2:
                pts = tri[cw.tri_index[first[k, s]:first[k, s] + count[k, s]]].reshape(-1, 3)
                need = np.concatenate([pts.min(axis=0), pts.max(axis=0)])
            else:
                continue
            assert np.all(boxes[k, :3, s] <= need[:3]) and np.all(boxes[k, 3:, s] >= need[3:]), (k, s)
            checked += 1
    assert checked == cw.used_slots == cw.n_nodes - 1 + cw.n_leaves


def test_compression_refuses_what_its_nodes_cannot_hold():
    sc = from_spec("blob:2000")
    bvh = build_bvh(sc.vertices, sc.faces, max_leaf=64, traversal_cost=40.0)  # leaves past 16
    with pytest.raises(ValueError, match=f"at most {MAX_LEAF}"):
        compress_wide(collapse_wide(bvh, 8), bvh.tri_index)
    with pytest.raises(ValueError, match="expected 8"):
        compress_wide(collapse_wide(build_bvh(sc.vertices, sc.faces), 4), bvh.tri_index)


def _random_rays(scene, n=3000, seed=12345):
    rng = np.random.default_rng(seed)
    lo, hi = scene.vertices.min(axis=0), scene.vertices.max(axis=0)
    d = rng.normal(size=(n, 3))
    d[rng.random((n, 3)) < 0.1] = 0.0  # zero components: the kernel's parallel-slab stand-in
    return RayBatch.make(rng.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo), (n, 3)), d,
                         tmin=rng.uniform(0, 0.05, n), tmax=rng.choice([np.inf, 0.3], n))


@pytest.mark.parametrize("robust", [False, True], ids=["fast", "robust"])
def test_hits_equal_bvh_cpu_bit_for_bit(scene, robust):
    cls = available_renderer_class("opencl-cwbvh")
    gpu, cpu = cls(robust=robust), BvhCpu(robust=robust)
    gpu.build(scene)
    cpu.build(scene)
    cam = primary_rays(scene.camera.with_resolution(96, 64))  # tiles: sides multiples of 8 and 4
    for label, rays in (("camera", cam), ("random", _random_rays(scene))):
        assert_hits_bitwise_equal(gpu.intersect(rays), cpu.intersect(rays), f"opencl-cwbvh vs bvh-cpu, {label}")
        counted = gpu.intersect(rays, counters=True)
        assert np.array_equal(counted.boxes, 8 * counted.nodes)
        moving = np.any(rays.directions != 0, axis=1)  # a zero direction misses before the root
        assert np.all(counted.nodes[moving] >= 1) and np.all(counted.nodes[~moving] == 0)
        assert np.array_equal(gpu.occluded(rays), cpu.occluded(rays))
    sh = shadow_rays(scene, cam, cpu.intersect(cam)).batch
    assert np.array_equal(gpu.occluded(sh), cpu.occluded(sh))


@pytest.mark.parametrize("robust", [False, True], ids=["fast", "robust"])
def test_degenerate_rays_equal_bvh_cpu(robust):
    cls = available_renderer_class("opencl-cwbvh")
    rays = hard_rays()
    for sc in (S.grid_cube(4), S.stairs()):
        gpu, cpu = cls(robust=robust), BvhCpu(robust=robust)
        gpu.build(sc)
        cpu.build(sc)
        assert_hits_bitwise_equal(gpu.intersect(rays), cpu.intersect(rays), f"hard rays on {sc.name}")
        assert np.array_equal(gpu.occluded(rays), cpu.occluded(rays))


def test_too_deep_a_tree_is_a_user_error():
    assert stack_size_for(MAX_STACK - 2) == MAX_STACK
    with pytest.raises(UserError, match="levels deep"):
        stack_size_for(MAX_STACK - 1)
