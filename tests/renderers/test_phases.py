"""The contract's phases: ``intersect`` equals ``fetch_hits(intersect_prepared(prepare(rays)))``
bit for bit for every renderer, and prepared batches of two slots coexist.

Renderers without phases (numpy in, numpy out) pass through the defaults, so the test also
checks that the defaults change nothing.
"""
from __future__ import annotations

import numpy as np
import pytest

from harness import pipeline
from harness.contract import RayBatch
from scenes import library
from tests.conformance.checks import assert_hits_bitwise_equal
from tests.conftest import available_renderer_class, renderer_names


@pytest.fixture(scope="module")
def scene():
    return library.build_scene(name="blob", generator="blob", triangles=2000, seed=3, width=24, height=16)


def _rays(scene):
    primary = pipeline.primary_rays(scene.camera)
    rng = np.random.default_rng(7)
    other = RayBatch.make(rng.normal(size=(300, 3)) * 0.1, rng.normal(size=(300, 3)),
                          tmin=rng.uniform(0, 0.05, 300), tmax=rng.uniform(0.2, 3.0, 300))
    return primary, other


@pytest.mark.parametrize("name", renderer_names())
def test_phases_match_intersect_and_occluded(name, scene):
    r = available_renderer_class(name)()
    try:
        r.build(scene)
        primary, other = _rays(scene)
        want_hits, want_occ = r.intersect(primary), r.occluded(other)
        # Both slots prepared before either is traced: a renderer must not reuse one's memory for the other.
        p_primary, p_other = r.prepare(primary, "primary"), r.prepare(other, "shadow")
        got_occ = r.fetch_occluded(r.occluded_prepared(p_other))
        got_hits = r.fetch_hits(r.intersect_prepared(p_primary))
        assert_hits_bitwise_equal(want_hits, got_hits)
        assert got_occ.dtype == bool and np.array_equal(want_occ, got_occ)
        # And again on the same prepared rays: the traversal leaves them intact.
        assert_hits_bitwise_equal(want_hits, r.fetch_hits(r.intersect_prepared(p_primary)))
    finally:
        r.close()


def test_has_phases_tells_numpy_renderers_apart():
    from harness.contract import Renderer

    class Plain(Renderer):
        name = "plain"

    class Resident(Renderer):
        name = "resident"

        def prepare(self, rays, slot="rays"):
            return rays

    assert not Plain.has_phases() and Resident.has_phases()
