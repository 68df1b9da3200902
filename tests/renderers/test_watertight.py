"""Tests for renderers/_watertight.py: the float32 Woop-Benthin-Wald test leaks nowhere on the
watertightness hard cases, never returns NaN, and agrees with the float64 oracle."""
from __future__ import annotations

import numpy as np
import pytest

from harness.contract import RayBatch
from renderers import _watertight as wt
from renderers.naive import Naive
from scenes import hardcases as hc


def _run(case):
    """Every ray against every triangle with the watertight test: naive's robust mode."""
    renderer = Naive(robust=True)
    renderer.build(case.scene)
    hits = renderer.intersect(RayBatch(*case.rays))
    return hits.t, hits.prim, hits.u, hits.v


@pytest.mark.parametrize("name", ["edges_cube", "edges_sphere", "needle_fan", "axis_aligned", "flat",
                                  "split_plane", "inside_windows"])
def test_watertight_has_no_leaks_on_closed_form_cases(name):
    case = hc.get_case(name)
    t, p, u, v = _run(case)
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(v)) and not np.any(np.isnan(t))
    must = case.expect["must_hit"]
    leaks = np.flatnonzero(must & (p < 0))
    assert len(leaks) == 0, f"{name}: {len(leaks)} leaks (first: ray {leaks[:1]})"
    if "must_miss" in case.expect:
        assert not np.any(case.expect["must_miss"] & (p >= 0))
    if "t_exact" in case.expect:
        k = ~np.isnan(case.expect["t_exact"]) & (p >= 0)
        np.testing.assert_allclose(t[k], case.expect["t_exact"][k], rtol=1e-5)


def test_barycentrics_follow_the_contract_convention():
    # point = (1-u-v) p0 + u p1 + v p2
    tri = np.array([[0, 0, 0, 1, 0, 0, 0, 1, 0]], np.float32)
    f32 = np.float32
    hit, t, u, v = _single(f32(0.25), f32(0.5), f32(1.0), f32(0.0), f32(0.0), f32(-1.0), tri)
    assert hit and t == 1.0
    assert u == pytest.approx(0.25) and v == pytest.approx(0.5)


def test_zero_direction_and_in_plane_rays_miss_without_nan():
    tri = np.array([[0, 0, 0, 1, 0, 0, 0, 1, 0]], np.float32)
    f32 = np.float32
    assert _single(f32(0.2), f32(0.2), f32(1), f32(0), f32(0), f32(0), tri)[0] is False
    hit, t, u, v = _single(f32(-1), f32(0.2), f32(0), f32(1), f32(-0.0), f32(0.0), tri)
    assert hit is False and t == np.inf and u == 0 and v == 0


def _single(ox, oy, oz, dx, dy, dz, tri):
    hit, t, u, v = _wt_one(ox, oy, oz, dx, dy, dz, np.float32(0), np.float32(np.inf), tri)
    return bool(hit), t, u, v


import numba as nb  # noqa: E402


@nb.njit
def _wt_one(ox, oy, oz, dx, dy, dz, lo, hi, tri):
    return wt.watertight(ox, oy, oz, dx, dy, dz, lo, hi, tri, 0)
