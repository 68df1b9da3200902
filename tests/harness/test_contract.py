"""The renderer contract's data types validate their inputs with messages that name the field."""
from __future__ import annotations

import re

import numpy as np
import pytest

from harness.contract import (Availability, BuildInfo, Capabilities, Hits, Param, RayBatch, Renderer,
                              validate_params)
from harness.errors import UserError


def _rays(n=4):
    return RayBatch.make(np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1)))


def test_raybatch_rejects_float64_origins_naming_the_field():
    with pytest.raises(ValueError, match=re.escape("RayBatch.origins: expected (N, 3) float32 C-contiguous, "
                                                   "got (4, 3) float64")):
        RayBatch(np.zeros((4, 3)), np.zeros((4, 3), np.float32), np.zeros(4, np.float32), np.ones(4, np.float32))


def test_raybatch_rejects_mismatched_lengths_and_shapes():
    with pytest.raises(ValueError, match=re.escape("RayBatch.directions: expected (4, 3) float32 C-contiguous, "
                                                   "got (5, 3) float32")):
        RayBatch(np.zeros((4, 3), np.float32), np.zeros((5, 3), np.float32), np.zeros(4, np.float32),
                 np.ones(4, np.float32))
    # A 1-D expected shape prints as "(4)" today; accept "(4,)" too should it become tuple-like.
    with pytest.raises(ValueError, match=r"RayBatch\.tmax: expected \(4,?\) float32 C-contiguous, got \(4, 1\)"):
        RayBatch(np.zeros((4, 3), np.float32), np.zeros((4, 3), np.float32), np.zeros(4, np.float32),
                 np.ones((4, 1), np.float32))


def test_raybatch_rejects_non_contiguous_arrays():
    o = np.zeros((4, 6), np.float32)[:, ::2]
    with pytest.raises(ValueError, match=r"RayBatch\.origins: .* got \(4, 3\) float32 non-contiguous"):
        RayBatch(o, np.zeros((4, 3), np.float32), np.zeros(4, np.float32), np.ones(4, np.float32))


def test_raybatch_make_broadcasts_and_converts():
    r = RayBatch.make([0, 0, 0], [[0, 0, 1], [1, 0, 0], [0, 1, 0]], tmin=0.5, tmax=[1, 2, 3])
    assert len(r) == 3 and r.origins.shape == (3, 3) and r.origins.dtype == np.float32
    np.testing.assert_array_equal(r.tmin, [0.5] * 3)
    np.testing.assert_array_equal(r.tmax, [1, 2, 3])
    sub = r.subset(np.array([2, 0]))
    np.testing.assert_array_equal(sub.directions, [[0, 1, 0], [0, 0, 1]])
    assert sub.directions.flags.c_contiguous
    assert len(r.subset(r.tmax > 1.5)) == 2


def test_raybatch_copy_is_independent():
    r = _rays()
    c = r.copy()
    c.origins[0, 0] = 5.0
    assert r.origins[0, 0] == 0.0


def test_hits_validation_names_the_field():
    with pytest.raises(ValueError, match=r"Hits\.prim: expected \(3,?\) int32 C-contiguous, got \(3,\) int64"):
        Hits(np.zeros(3, np.float32), np.zeros(3, np.int64), np.zeros(3, np.float32), np.zeros(3, np.float32))
    with pytest.raises(ValueError, match=r"Hits\.t: expected \(N,?\) float32/float64 C-contiguous, got \(3,\) int32"):
        Hits(np.zeros(3, np.int32), np.zeros(3, np.int32), np.zeros(3, np.float32), np.zeros(3, np.float32))
    with pytest.raises(ValueError, match=r"Hits\.tris: expected \(3,?\) int32 C-contiguous, got \(2,\) int32"):
        Hits(np.zeros(3, np.float32), np.zeros(3, np.int32), np.zeros(3, np.float32), np.zeros(3, np.float32),
             tris=np.zeros(2, np.int32))
    with pytest.raises(ValueError, match=r"Hits\.boxes: expected \(3,?\) int32 C-contiguous, got \(3,\) int64"):
        Hits(np.zeros(3, np.float32), np.zeros(3, np.int32), np.zeros(3, np.float32), np.zeros(3, np.float32),
             boxes=np.zeros(3, np.int64))


def test_hits_misses_concat_and_hit_mask():
    m = Hits.misses(3)
    assert np.all(np.isinf(m.t)) and np.all(m.prim == -1) and np.all(m.u == 0) and np.all(m.v == 0)
    assert Hits.misses(2, np.float64).t.dtype == np.float64
    h = Hits(np.array([1.0], np.float32), np.array([7], np.int32), np.array([0.25], np.float32),
             np.array([0.5], np.float32), tris=np.array([3], np.int32))
    both = Hits.concat([m, h])
    np.testing.assert_array_equal(both.prim, [-1, -1, -1, 7])
    np.testing.assert_array_equal(both.hit, [False, False, False, True])
    assert both.tris is None  # a counter missing from one part is missing from the whole
    assert Hits.concat([h, h]).tris.tolist() == [3, 3]
    b = Hits(h.t, h.prim, h.u, h.v, boxes=np.array([5], np.int32))
    assert Hits.concat([b, b]).boxes.tolist() == [5, 5] and Hits.concat([b, h]).boxes is None


@pytest.mark.parametrize("param, value, message", [
    (Param(int, 0, "", minimum=0), -1, "expected int ≥ 0, got -1"),
    (Param(int, 0, "", minimum=0), 1.5, "expected int ≥ 0, got 1.5"),
    (Param(int, 0, "", minimum=0), True, "expected int ≥ 0, got True"),
    (Param(int, 8, "", minimum=1, maximum=15), 16, "expected int in [1, 15], got 16"),
    (Param(float, 0.5, "", maximum=1.0), 2.0, "expected number ≤ 1, got 2.0"),
    (Param(str, "sah", "", choices=("sah", "median")), "middle", "expected one of 'sah', 'median', got 'middle'"),
    (Param(bool, False, ""), "yes", "expected bool, got 'yes'"),
    (Param(int, 0, ""), None, "expected int, got None"),
])
def test_param_validation_messages(param, value, message):
    with pytest.raises(ValueError, match="^" + re.escape(message) + "$"):
        param.validate(value)


def test_param_accepts_and_converts_valid_values():
    assert Param(float, 0.0, "").validate(3) == 3.0 and isinstance(Param(float, 0.0, "").validate(3), float)
    assert Param(int, 0, "").validate(np.int64(4)) == 4
    assert Param(int, None, "", nullable=True, minimum=0).validate(None) is None
    assert Param(int, None, "", nullable=True, minimum=0).describe_expected() == "int ≥ 0 or null"


class _Toy(Renderer):
    name = "toy"
    PARAMS = {"depth": Param(int, 8, "tree depth", minimum=0), "split": Param(str, "sah", "", choices=("sah", "median"))}


def test_renderer_params_fill_defaults_and_name_the_bad_key():
    assert _Toy().params == {"depth": 8, "split": "sah"}
    assert _Toy(depth=3).params["depth"] == 3
    with pytest.raises(UserError, match=re.escape("toy: parameter depth: expected int ≥ 0, got -1")):
        _Toy(depth=-1)
    with pytest.raises(UserError, match=re.escape("toy: unknown parameter 'dept' (known: depth, split).")):
        _Toy(dept=3)
    with pytest.raises(UserError, match=re.escape("x: unknown parameter 'a' (known: none).")):
        validate_params("x", {}, {"a": 1})


def test_capabilities_and_build_info_are_frozen_with_safe_defaults():
    caps = Capabilities()
    assert (caps.robust_watertight, caps.counters, caps.device, caps.float64, caps.exact_tmin) == \
        (False, False, "cpu", False, True)
    with pytest.raises(Exception):
        caps.counters = True
    assert BuildInfo().as_dict()["accel_bytes"] == 0


def test_availability_describe_reads_reason_then_fix():
    assert Availability(True).describe() == "available"
    assert Availability(True, detail="pocl cpu").describe() == "available (pocl cpu)"
    assert Availability(False, "no OpenCL platform found", "install pocl-opencl-icd").describe() == \
        "unavailable: no OpenCL platform found — install pocl-opencl-icd"


def test_user_error_is_one_line():
    assert str(UserError("a\n  b   c")) == "a b c"


def test_raybatch_width_is_a_checked_layout_hint():
    """``width`` says the rays are a row-major image; it must divide the ray count, survives a
    copy and is dropped by ``subset`` (the picked rays form no image)."""
    o = np.zeros((6, 3), np.float32)
    d = np.tile(np.float32([0, 0, 1]), (6, 1))
    t0, t1 = np.zeros(6, np.float32), np.ones(6, np.float32)
    assert RayBatch(o, d, t0, t1).width == 0
    b = RayBatch(o, d, t0, t1, width=3)
    assert b.copy().width == 3 and b.subset(slice(0, 3)).width == 0
    for bad in (4, -1, 2.0, True):
        with pytest.raises(ValueError, match="RayBatch.width: expected 0 or a positive divisor of the ray count 6"):
            RayBatch(o, d, t0, t1, width=bad)
