"""Tests for scenes/hardcases.py: each case builds deterministically with its documented
properties, and the float64 oracle meets every closed-form expectation."""
from __future__ import annotations

import numpy as np
import pytest

from scenes import hardcases as hc

CASES = list(hc.HARD_CASES)


@pytest.fixture(scope="module")
def oracle():
    from harness import registry

    if "oracle" not in registry.names() or not registry.probe("oracle").available:
        pytest.skip("oracle renderer not available")
    return registry.create("oracle")


@pytest.mark.parametrize("name", CASES)
def test_case_is_well_formed(name):
    case = hc.get_case(name)
    assert case.name == name and case.scene.name == name
    assert 1 <= case.group <= 8 and case.kind in ("rays", "shadow") and case.description
    o, d, lo, hi = case.rays
    n = len(case.rays)
    assert n > 0
    for arr, shape in ((o, (n, 3)), (d, (n, 3)), (lo, (n,)), (hi, (n,))):
        assert arr.dtype == np.float32 and arr.shape == shape and arr.flags.c_contiguous
    assert np.all(np.isfinite(o)) and np.all(np.isfinite(d)) and np.all(np.any(d != 0, axis=1))
    assert np.all(lo <= hi)
    for key, val in case.expect.items():
        assert len(val) == n, key
    if "must_hit" in case.expect and "must_miss" in case.expect:
        assert not np.any(case.expect["must_hit"] & case.expect["must_miss"])
    assert (case.kind == "shadow") == ("shadow_blocked" in case.expect)


@pytest.mark.parametrize("name", CASES)
def test_case_builds_deterministically(name):
    a = hc.get_case(name)  # cached build
    b = hc.HARD_CASES[name]()  # a fresh one
    for x, y in zip(a.rays, b.rays):
        assert x.tobytes() == y.tobytes()  # bit-identical, -0.0 included
    assert a.scene.vertices.tobytes() == b.scene.vertices.tobytes()
    for key, val in a.expect.items():
        assert np.array_equal(val, b.expect[key], equal_nan=val.dtype.kind == "f"), key
    assert np.array_equal(a.scene.faces, b.scene.faces)


def test_every_issue_group_has_a_case():
    assert {hc.get_case(n).group for n in CASES} == set(range(1, 9))


def test_grid_cube_is_closed_and_exact():
    v, f = hc.grid_cube(4, 1.0)
    assert len(f) == 6 * 4 * 4 * 2
    # closed 2-manifold: every undirected edge is shared by exactly two triangles
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert np.all(counts == 2)
    assert np.array_equal(v.astype(np.float32).astype(np.float64), v)  # exact in float32


@pytest.mark.parametrize("mesh", [hc.icosphere(2), hc.needle_bipyramid(64)])
def test_meshes_are_closed(mesh):
    v, f = mesh
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert np.all(counts == 2)


def test_axis_aligned_has_both_signed_zeros_and_slab_origins():
    case = hc.get_case("axis_aligned")
    d = case.rays.directions
    zero = d == 0
    neg = zero & np.signbit(d)
    assert neg.any() and (zero & ~np.signbit(d)).any()
    # every ray with a zero component exists once with +0.0 and once with -0.0
    assert np.count_nonzero(neg) == np.count_nonzero(zero & ~np.signbit(d))
    # origins exactly on the bounding slab y = 1 (the top face plane), moving with dy = 0
    on_slab = (case.rays.origins[:, 1] == np.float32(1.0)) & (d[:, 1] == 0)
    assert on_slab.sum() >= 100
    # the exact centre lies on every median split plane
    assert np.any(np.all(case.rays.origins == 0, axis=1))


def test_split_plane_triangles_lie_in_median_planes():
    case = hc.get_case("split_plane")
    lo, hi = case.scene.bounds()
    mid = 0.5 * (lo + hi)
    assert np.array_equal(mid, [0.0, 0.0, 0.0])
    tri = case.scene.triangles()
    in_z0 = np.all(tri[:, :, 2] == 0, axis=1).sum()
    in_x0 = np.all(tri[:, :, 0] == 0, axis=1).sum()
    assert in_z0 >= 32 and in_x0 >= 32


def test_flat_scene_has_zero_thickness_bounds():
    lo, hi = hc.get_case("flat").scene.bounds()
    assert lo[2] == hi[2] == 0.0


def test_degenerate_case_has_zero_area_and_sliver_triangles():
    scene = hc.get_case("degenerate").scene
    assert scene.degenerate_count() >= 32
    tri = scene.triangles().astype(np.float64)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area2 = np.linalg.norm(np.cross(e1, e2), axis=1)
    longest = np.max(np.linalg.norm(np.stack([e1, e2, e2 - e1], 1), axis=2), axis=1)
    aspect = np.divide(area2, longest ** 2, out=np.zeros_like(area2), where=longest > 0)
    assert np.any((aspect > 0) & (aspect < 1e-6))


def test_transformed_spheres_share_one_mesh():
    a = hc.get_case("sphere_t0_s1").scene
    b = hc.get_case("sphere_t1e3").scene
    c = hc.get_case("sphere_s1e6").scene
    assert np.array_equal(a.faces, b.faces) and np.array_equal(a.faces, c.faces)
    assert np.allclose(b.vertices.astype(np.float64) - 1e3, a.vertices, atol=1e-4)
    assert np.allclose(c.vertices.astype(np.float64) / 1e6, a.vertices, atol=1e-6)


def test_rays_for_accepts_generator_spec():
    r = hc.rays_for("hardcase:flat")
    assert r is hc.get_case("flat").rays
    assert hc.scene_for("flat") is hc.get_case("flat").scene
    with pytest.raises(KeyError, match="known"):
        hc.get_case("nope")


# --------------------------------------------------------------------------- oracle, closed form


def _oracle_hits(oracle, case):
    from harness.contract import RayBatch

    oracle.build(case.scene)
    return oracle.intersect(RayBatch(*case.rays))


def test_oracle_hits_exact_cube_vertices_at_t_one(oracle):
    case = hc.get_case("edges_cube")
    hits = _oracle_hits(oracle, case)
    exact = np.all(case.rays.origins == 0, axis=1)  # rays from the centre straight at vertices/edges
    assert exact.sum() > 100
    assert np.all(hits.prim[exact] >= 0)
    np.testing.assert_allclose(hits.t[exact], 1.0, rtol=1e-15)


@pytest.mark.parametrize("name", [n for n in CASES if "must_hit" in hc.get_case(n).expect])
def test_oracle_meets_closed_form_expectations(oracle, name):
    case = hc.get_case(name)
    hits = _oracle_hits(oracle, case)
    hit = hits.prim >= 0
    e = case.expect
    leaks = np.flatnonzero(e["must_hit"] & ~hit)
    assert len(leaks) == 0, f"{name}: oracle misses {len(leaks)} must-hit rays (first: ray {leaks[:1]})"
    if "must_miss" in e:
        extra = np.flatnonzero(e["must_miss"] & hit)
        assert len(extra) == 0, f"{name}: oracle hits {len(extra)} must-miss rays (first: ray {extra[:1]})"
    if "t_exact" in e:
        k = ~np.isnan(e["t_exact"])
        np.testing.assert_allclose(hits.t[k], e["t_exact"][k], rtol=1e-12)


@pytest.mark.parametrize("name", [n for n in CASES if hc.get_case(n).kind == "shadow"])
def test_oracle_shadow_truth_matches_closed_form(oracle, name):
    # Unoffset shadow rays from the exact floor points, tmin a hair above 0, tested in float64:
    # the oracle must agree with the closed-form blocked flag.
    from harness.contract import RayBatch

    case = hc.get_case(name)
    oracle.build(case.scene)
    o = case.rays.origins.astype(np.float64)
    floor_z = o[:, 2] - 0.5 * hc.SHADOW_GAP * _scale(case)
    p = np.stack([o[:, 0], o[:, 1], floor_z], axis=1).astype(np.float32)
    light = case.scene.lights[0].position
    d = (light - p.astype(np.float64)).astype(np.float32)
    rays = RayBatch.make(p, d, tmin=1e-3, tmax=0.999)
    occ = oracle.occluded(rays)
    assert np.array_equal(occ, case.expect["shadow_blocked"])


def _scale(case) -> float:
    lo, hi = case.scene.bounds()
    return float(hi[0] - lo[0]) / 2.0
