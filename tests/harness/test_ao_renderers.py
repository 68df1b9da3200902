"""The ``ao`` ray set through every available renderer (CPU, and OpenCL through PoCL here):
closest hits within the short tmax agree with the float64 oracle's, and ``occluded`` on the same
rays, the query an ambient-occlusion pass makes, agrees with both.

The scene is the cornell box, whose corners and blocks put geometry within the ao radius of
many surface points, so the set has occluded and open rays alike.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest

from harness import registry
from harness.run import raysets
from scenes import library
from tests.conftest import renderer_names

NAMES = [n for n in renderer_names() if n != "oracle"]
N_RAYS = 4096
# Rays whose occluder lies within float32 rounding of tmax, or whose path grazes an edge, may
# differ between float32 renderers and the float64 oracle; anything above this is a bug.
MAX_MISMATCH = 0.002


@functools.lru_cache(maxsize=None)
def _scene_and_rays():
    scene = library.build_scene(name="cornell", generator="cornell")
    return scene, raysets.rays_for(scene, "ao", N_RAYS, seed=3)


@functools.lru_cache(maxsize=None)
def _oracle_hits():
    scene, rays = _scene_and_rays()
    o = registry.create("oracle", {})
    o.build(scene)
    return o.intersect(rays)


@pytest.mark.parametrize("name", NAMES)
def test_ao_rays_agree_with_the_oracle_and_occluded_with_intersect(name):
    avail = registry.probe(name)
    if not avail.available:
        pytest.skip(f"{name}: {avail.describe()}")
    scene, rays = _scene_and_rays()
    ref = _oracle_hits()
    ref_occ = ref.prim >= 0
    # both answers present: the set is a test of tmax, not all-hit or all-miss
    assert 0.05 < ref_occ.mean() < 0.95, ref_occ.mean()
    r = registry.create(name, {})
    r.build(scene)
    hits = r.intersect(rays)
    occ = np.asarray(r.occluded(rays), bool)
    hit = hits.prim >= 0
    assert np.all(hits.t[hit] <= rays.tmax[hit]), f"{name}: a hit beyond the ao rays' tmax"
    differ = np.flatnonzero(hit != ref_occ)
    assert len(differ) <= MAX_MISMATCH * len(rays), (
        f"{name}: {len(differ)} of {len(rays)} ao rays hit where the oracle misses or the reverse "
        f"(first: ray {differ[0]})")
    wrong = np.flatnonzero(occ != hit)
    assert len(wrong) <= MAX_MISMATCH * len(rays), (
        f"{name}: occluded() differs from intersect() on {len(wrong)} ao rays (first: ray {wrong[0]})")
