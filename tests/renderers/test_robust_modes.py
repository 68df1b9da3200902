"""The ``robust`` modes of ``naive`` and ``kd-cpu``: watertight where the fast modes leak.

- Rays from inside closed meshes aimed at shared edges and vertices (exactly, and through
  non-dyadic points so ``d = target - o`` rounds to an unpredictable side) never miss in robust
  mode; the fast mode misses some of the same rays, so the rays do discriminate.
- kd-cpu specifics: two closed cells sharing a wall that lies exactly in the root split plane
  (median split), shared edges lying in split planes, rays lying in the split plane, and
  origins on it.
- On every hard case with a closed-form answer (``scenes.hardcases``: must-hit / must-miss rays,
  exact t), the robust modes leak nothing, hit nothing they must miss, and agree with the float64
  oracle on t.
- ``capabilities_for`` declares ``robust_watertight`` exactly for the robust mode.
- ``opencl`` / ``opencl-kd`` (``-D ROBUST``) run the leak tests too when an OpenCL device is
  usable (skipped with the probe's reason otherwise).
"""
from __future__ import annotations

import numpy as np
import pytest

from harness.contract import RayBatch
from renderers.kd_cpu import KdCpu
from renderers.naive import Naive
from renderers.oracle import Oracle
from scenes import hardcases as hc
from scenes.defaults import default_camera, default_lights
from scenes.model import Scene

ROBUST = {
    "naive": lambda: Naive(robust=True),
    "kd-sah": lambda: KdCpu(robust=True),
    "kd-median": lambda: KdCpu(robust=True, split="median"),
    "kd-median-deep": lambda: KdCpu(robust=True, split="median", max_depth=12),
    "kd-sah-leaf4": lambda: KdCpu(robust=True, leaf_size=4, max_depth=6),
}
FAST = {"naive": lambda: Naive(), "kd-sah": lambda: KdCpu(), "kd-median": lambda: KdCpu(split="median")}


def _opencl(name: str, **params):
    """An OpenCL renderer through the registry, or a skip when no OpenCL device is usable here."""
    from harness import registry

    avail = registry.probe(name)
    if not avail.available:
        pytest.skip(f"{name}: {avail.describe()}")
    return registry.create(name, params)


ROBUST.update({
    "opencl": lambda: _opencl("opencl", robust=True),
    "opencl-kd-sah": lambda: _opencl("opencl-kd", robust=True),
    "opencl-kd-median": lambda: _opencl("opencl-kd", robust=True, split="median"),
})


def _scene(name: str, v: np.ndarray, f: np.ndarray) -> Scene:
    v = np.asarray(v, np.float32)
    cam = default_camera(v, 64, 64)
    return Scene(name, v, np.asarray(f, np.int32), np.full(3, 0.8, np.float32), cam, default_lights(v, cam))


def _edge_targets(v: np.ndarray, f: np.ndarray, rng, per_edge: int = 2) -> np.ndarray:
    """Every vertex, every edge midpoint and ``per_edge`` random (non-dyadic) points per edge."""
    v = np.asarray(v, np.float64)
    e = np.unique(np.sort(np.vstack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    a, b = v[e[:, 0]], v[e[:, 1]]
    s = rng.uniform(0.05, 0.95, (per_edge, len(e), 1))
    return np.vstack([v, (a + b) / 2, *(a + s[k] * (b - a) for k in range(per_edge))])


def _rays_from(origins, targets) -> RayBatch:
    o = np.repeat(np.asarray(origins, np.float64), len(targets), axis=0)
    d = np.tile(targets, (len(origins), 1)) - o
    return RayBatch.make(o, d)


def _misses(r, scene: Scene, rays: RayBatch) -> tuple[np.ndarray, np.ndarray]:
    r.build(scene)
    h = r.intersect(rays)
    assert not np.isnan(h.t).any() and not np.isnan(h.u).any() and not np.isnan(h.v).any()
    return np.flatnonzero(~h.hit), np.flatnonzero(~np.asarray(r.occluded(rays)))


def _cube_case():
    v, f = hc.grid_cube(4, 1.0)
    scene = _scene("grid-cube", v, f)
    rng = np.random.default_rng(12345)
    inside = [(0.3, 0.1, 0.7), (-0.55, 0.23, -0.31), (0.1, -0.7, 0.45), (0.0, 0.0, 0.0)]
    return scene, _rays_from(inside, _edge_targets(v, f, rng))


@pytest.mark.parametrize("variant", sorted(ROBUST))
def test_robust_mode_never_leaks_through_shared_edges_and_vertices(variant):
    scene, rays = _cube_case()
    miss, pass_ = _misses(ROBUST[variant](), scene, rays)
    assert len(miss) == 0, (f"{variant}: {len(miss)} of {len(rays)} rays from inside the closed cube miss "
                            f"(first: ray {miss[0]}, origin {rays.origins[miss[0]]}, direction "
                            f"{rays.directions[miss[0]]})")
    assert len(pass_) == 0, f"{variant}: occluded() passes {len(pass_)} of {len(rays)} rays (first: {pass_[0]})"


@pytest.mark.parametrize("variant", sorted(FAST))
def test_fast_mode_leaks_on_the_same_rays(variant):
    """Keeps the test above honest: the rays are ones a non-watertight test gets wrong."""
    scene, rays = _cube_case()
    miss, _ = _misses(FAST[variant](), scene, rays)
    assert len(miss) > 0


def _two_cells():
    """Box [-2, 2] x [-1, 1]^2 as two closed grid cells [-2, 0] and [0, 2] whose walls coincide in
    the plane x = 0: the median split's root plane, with the walls' triangles lying in it."""
    v, f = hc.grid_cube(4, 1.0)
    va = v + np.array([-1.0, 0.0, 0.0])
    vb = v + np.array([1.0, 0.0, 0.0])
    return np.vstack([va, vb]), np.vstack([f, f + len(v)])


def _split_plane_rays():
    v, f = _two_cells()
    rng = np.random.default_rng(7)
    targets = _edge_targets(v, f, rng)
    inside = [(-0.7, 0.3, 0.1), (-1.3, -0.45, 0.6), (0.9, 0.2, -0.35), (1.7, -0.1, 0.3),
              (0.0, 0.3, 0.1), (0.0, -0.61, 0.27)]  # the last two on the wall, i.e. in the split plane
    sets = [_rays_from(inside, targets)]
    # Rays lying in the split plane: o_x = 0 and d_x = 0 exactly, aimed at the points where the
    # outer faces cross x = 0 (shared edges lying in the plane, and their vertices).
    on = targets[targets[:, 0] == 0.0]
    on = on[(np.abs(on[:, 1]) == 1.0) | (np.abs(on[:, 2]) == 1.0)]
    o = np.array([(0.0, 0.3, 0.1), (0.0, -0.61, 0.27), (0.0, 0.0, 0.0)])
    sets.append(_rays_from(o, on))
    return _scene("two-cells", v, f), sets


@pytest.mark.parametrize("variant", [k for k in sorted(ROBUST) if "kd" in k])
def test_robust_kd_finds_hits_on_and_in_split_planes(variant):
    scene, sets = _split_plane_rays()
    r = ROBUST[variant]()
    if variant.startswith("kd-median"):
        r.build(scene)
        tree = r._need_tree()
        # the scene does what it says: the root splits x at 0, where the walls lie
        assert int(tree.nodes[0, 1]) & 3 == 0 and tree.split_positions[0] == 0.0
    for k, rays in enumerate(sets):
        miss, pass_ = _misses(r, scene, rays)
        assert len(miss) == 0, (f"{variant}: ray set {k}: {len(miss)} of {len(rays)} rays miss (first: ray "
                                f"{miss[0]}, origin {rays.origins[miss[0]]}, direction {rays.directions[miss[0]]})")
        assert len(pass_) == 0, f"{variant}: ray set {k}: occluded() passes {len(pass_)} of {len(rays)} rays"


def test_robust_kd_sah_splits_on_shared_edges():
    """The SAH places planes at triangle bounds, i.e. on the grid lines that carry shared edges;
    the test above then exercises edges lying in split planes for SAH too."""
    scene, _ = _split_plane_rays()
    r = KdCpu(robust=True)
    r.build(scene)
    tree = r._need_tree()
    interior = (tree.nodes[:, 1] & 3) != 3
    grid = np.unique(scene.vertices)
    assert interior.any() and np.isin(tree.split_positions[interior], grid).all()


CLOSED_FORM = [n for n in hc.HARD_CASES
               if any(k in hc.get_case(n).expect for k in ("must_hit", "must_miss", "t_exact"))]


@pytest.mark.parametrize("case_name", CLOSED_FORM)
def test_robust_modes_agree_with_closed_forms_and_the_oracle(case_name):
    case = hc.get_case(case_name)
    rays = RayBatch(*(np.array(a, copy=True) for a in case.rays))
    e = case.expect
    oracle = Oracle()
    oracle.build(case.scene)
    ref = oracle.intersect(rays)
    for variant in ("naive", "kd-sah", "kd-median"):
        r = ROBUST[variant]()
        r.build(case.scene)
        h = r.intersect(rays)
        occ = np.asarray(r.occluded(rays))
        assert not (np.isnan(h.t).any() or np.isnan(h.u).any() or np.isnan(h.v).any()), f"{variant}: NaN"
        if "must_hit" in e:
            bad = np.flatnonzero(e["must_hit"] & ~h.hit)
            assert len(bad) == 0, f"{variant}: {case_name}: {len(bad)} must-hit rays miss (first: ray {bad[0]})"
        if "must_miss" in e:
            bad = np.flatnonzero(e["must_miss"] & h.hit)
            assert len(bad) == 0, f"{variant}: {case_name}: {len(bad)} must-miss rays hit (first: ray {bad[0]})"
        if "t_exact" in e:
            k = ~np.isnan(e["t_exact"]) & h.hit
            rel = np.abs(h.t[k] - e["t_exact"][k]) / np.abs(e["t_exact"][k])
            assert not k.any() or rel.max() <= 1e-5, f"{variant}: {case_name}: t off the exact t by {rel.max():.1e}"
        differ = np.flatnonzero(h.hit != ref.hit)
        assert len(differ) == 0, (f"{variant}: {case_name}: hit/miss differs from the oracle on {len(differ)} "
                                  f"rays (first: ray {differ[0]})")
        # Same triangle, same t. (Where the prims differ, float32 may pick a zero-area triangle
        # of case 5 that the rounded translation p - o in the watertight test gave a sliver of area.)
        same = h.hit & (h.prim == ref.prim)
        rel = np.abs(h.t[same].astype(np.float64) - ref.t[same]) / np.maximum(np.abs(ref.t[same]), 1e-30)
        assert not same.any() or rel.max() <= 1e-4, f"{variant}: {case_name}: t off the oracle's by {rel.max():.1e}"
        np.testing.assert_array_equal(occ, h.hit, err_msg=f"{variant}: {case_name}: occluded != intersect hit")


def test_capabilities_follow_the_robust_parameter():
    from harness import registry

    for cls in (Naive, KdCpu, *(registry.load(n) for n in ("opencl", "opencl-kd") if registry.probe(n).available)):
        assert cls.capabilities_for(cls().params).robust_watertight is False
        assert cls.capabilities_for(cls(robust=True).params).robust_watertight is True
        assert {"robust": True} in cls.CONFORMANCE_VARIANTS and {} in cls.CONFORMANCE_VARIANTS
