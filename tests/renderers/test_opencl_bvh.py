"""opencl-bvh specifics: it traverses bvh-cpu's tree with bvh-cpu's arithmetic, so its hits,
counters and occlusion answers equal bvh-cpu's at width 2 bit for bit (on PoCL here, an IEEE
float32 device), in both modes; a tree deeper than the kernel's stack is refused before any
launch. The contract rules are the conformance suite's."""
from __future__ import annotations

import numpy as np
import pytest

from harness.contract import RayBatch
from harness.errors import UserError
from harness.pipeline import primary_rays, shadow_rays
from renderers.bvh_cpu import BvhCpu
from renderers.opencl_bvh import MAX_STACK, stack_size_for
from scenes.library import from_spec
from tests.conformance import scenes_for_checks as S
from tests.conformance.checks import assert_hits_bitwise_equal
from tests.conftest import available_renderer_class


@pytest.fixture(scope="module")
def scene():
    path = S.real_mesh_path()
    return from_spec(str(path)) if path is not None else from_spec("blob:20000")


@pytest.mark.parametrize("robust", [False, True], ids=["fast", "robust"])
def test_hits_equal_bvh_cpu_width_2_bit_for_bit(scene, robust):
    cls = available_renderer_class("opencl-bvh")
    gpu, cpu = cls(robust=robust), BvhCpu(width=2, robust=robust)
    gpu.build(scene)
    cpu.build(scene)
    cam = primary_rays(scene.camera.with_resolution(96, 64))  # tiles: sides multiples of 8 and 4
    rng = np.random.default_rng(12345)
    lo, hi = scene.vertices.min(axis=0), scene.vertices.max(axis=0)
    n = 2000
    d = rng.normal(size=(n, 3))
    d[rng.random((n, 3)) < 0.1] = 0.0
    rand = RayBatch.make(rng.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo), (n, 3)), d,
                         tmin=rng.uniform(0, 0.05, n), tmax=rng.choice([np.inf, 0.3], n))
    for label, rays in (("camera", cam), ("random", rand)):
        assert_hits_bitwise_equal(gpu.intersect(rays), cpu.intersect(rays), f"opencl-bvh vs bvh-cpu, {label}")
        a, b = gpu.intersect(rays, counters=True), cpu.intersect(rays, counters=True)
        assert np.array_equal(a.nodes, b.nodes) and np.array_equal(a.tris, b.tris)
        assert np.array_equal(a.boxes, b.boxes)
        assert np.array_equal(gpu.occluded(rays), cpu.occluded(rays))
    sh = shadow_rays(scene, cam, cpu.intersect(cam)).batch
    assert np.array_equal(gpu.occluded(sh), cpu.occluded(sh))


def test_too_deep_a_tree_is_a_user_error():
    assert stack_size_for(MAX_STACK - 2) == MAX_STACK
    with pytest.raises(UserError, match="levels deep"):
        stack_size_for(MAX_STACK - 1)
