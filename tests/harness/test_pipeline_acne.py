"""Shadow acne: float32 renderers must not shadow their own surfaces through the shared pipeline.

Regression test: with the hit point taken as o + t·d and Wächter–Binder's per-component offset
(1/65536 near zero), the Cornell box's x = 0 and y = 0 walls self-shadowed under float32
renderers (15-17 % of shadow rays blocked against the oracle's 7.5 %).
"""
import numpy as np
import pytest

from harness import pipeline, registry
from scenes import library


@pytest.mark.parametrize("name", ["naive"])
def test_float32_renderer_has_no_shadow_acne_on_cornell(name):
    scene = library.build_scene(generator="cornell", width=96, height=96)
    outs = {}
    for n in ("oracle", name):
        r = registry.create(n)
        r.build(scene)
        outs[n] = pipeline.render(scene, r)
    ref, out = outs["oracle"], outs[name]
    np.testing.assert_array_equal(out.hits.prim >= 0, ref.hits.prim >= 0)
    extra_blocked = np.mean(out.occluded & ~ref.occluded[: len(out.occluded)]) if len(out.occluded) == len(ref.occluded) else 1.0
    assert extra_blocked < 1e-3, f"{name}: {extra_blocked:.2%} of shadow rays blocked that the oracle lets through (acne)"
    darker = np.mean((out.image.sum(2) < 0.9 * ref.image.sum(2)) & (ref.image.sum(2) > 0))
    assert darker < 1e-3, f"{name}: {darker:.2%} of pixels are >10 % darker than the oracle's"


def test_offset_scales_with_the_triangle_not_the_point():
    # A point at x = 0 on a wall whose other coordinates are ~555: the offset must be far more
    # than float32 noise at 555 (~3e-5), although the point's own x is 0.
    p = np.array([[0.0, 300.0, 300.0]])
    n = np.array([[1.0, 0.0, 0.0]])
    q = pipeline.offset_origins(p, n, scale=np.array([555.0]))
    assert q[0, 0] > 100 * 555 * 2.0 ** -23
    np.testing.assert_array_equal(q[0, 1:], p[0, 1:])
