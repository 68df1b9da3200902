"""Every available renderer on every hard case (scenes/hardcases.py), through the registry.

- ``test_hard_case_no_nan``: zero NaN/inf outputs, for every renderer on every case (the
  contract's "no NaN in any output, whatever the input rays"). A renderer that fails this has a
  real bug; fix the renderer, do not weaken the test.
- ``test_watertight_renderer_does_not_leak``: renderer instances whose capabilities
  (``type(r).capabilities_for(r.params)``, so ``opencl(robust=True)`` counts) declare
  ``robust_watertight`` miss none of the rays that must hit in cases 1 and 2.

Every renderer runs in each of its ``CONFORMANCE_VARIANTS`` (ids ``opencl(robust=True)``), as the
conformance suite does: a robust mode is a parameter, and its guarantees belong to that instance.
- ``test_occluded_has_no_nan_and_agrees_on_must_hit``: occluded() on the case rays is a bool
  array and is True wherever intersect() hit within the window.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest

from harness.analyze import metrics
from harness import registry
from harness.run.hardcases import case_batch
from scenes import hardcases as hc
from tests.conftest import renderer_variants, variant_id

CASES = list(hc.HARD_CASES)
VARIANTS = renderer_variants()
IDS = [variant_id(n, p) for n, p in VARIANTS]
_BY_ID = dict(zip(IDS, VARIANTS))


@functools.lru_cache(maxsize=None)
def _renderer(vid: str):
    name, params = _BY_ID[vid]
    avail = registry.probe(name)
    if not avail.available:
        return None, avail.describe()
    return registry.create(name, params), ""


@functools.lru_cache(maxsize=None)
def _results(vid: str, case_name: str):
    rend, _ = _renderer(vid)
    case = hc.get_case(case_name)
    rays = case_batch(case)
    rend.build(case.scene)
    return rays, rend.intersect(rays), np.asarray(rend.occluded(rays))


@pytest.fixture(params=IDS, ids=IDS)
def renderer(request):
    """The variant id (``opencl(robust=True)``) of each available renderer variant."""
    rend, why = _renderer(request.param)
    if rend is None:
        pytest.skip(f"{request.param}: {why}")
    return request.param


@pytest.mark.parametrize("case_name", CASES)
def test_hard_case_no_nan(renderer, case_name):
    rays, hits, occ = _results(renderer, case_name)
    bad = np.flatnonzero(metrics.nan_rays(hits))
    assert len(bad) == 0, (
        f"{renderer}: {len(bad)} of {len(rays)} rays of hard case {case_name} have NaN/inf outputs "
        f"(first: ray {bad[0]}, origin {rays.origins[bad[0]].tolist()}, direction "
        f"{rays.directions[bad[0]].tolist()}, t {hits.t[bad[0]]}, u {hits.u[bad[0]]}, v {hits.v[bad[0]]})")
    assert occ.dtype == bool and occ.shape == (len(rays),)


@pytest.mark.parametrize("case_name", CASES)
def test_occluded_agrees_with_intersect_on_hard_case(renderer, case_name):
    rays, hits, occ = _results(renderer, case_name)
    hit = (hits.prim >= 0) & (hits.t >= rays.tmin) & (hits.t <= rays.tmax)
    wrong = np.flatnonzero(hit & ~occ)
    assert len(wrong) == 0, (f"{renderer}: occluded() passes {len(wrong)} rays of {case_name} where "
                             f"intersect() finds a hit within [tmin, tmax] (first: ray {wrong[0]}).")


@pytest.mark.parametrize("case_name", [c for c in CASES if hc.get_case(c).group in (1, 2)])
def test_watertight_renderer_does_not_leak(renderer, case_name):
    rend, _ = _renderer(renderer)
    if not type(rend).capabilities_for(rend.params).robust_watertight:
        pytest.skip(f"{renderer} does not declare robust_watertight")
    rays, hits, _ = _results(renderer, case_name)
    must = hc.get_case(case_name).expect["must_hit"]
    leaks = np.flatnonzero(must & (hits.prim < 0))
    assert len(leaks) == 0, (f"{renderer}: declares robust_watertight but misses {len(leaks)} of "
                             f"{int(must.sum())} must-hit rays of {case_name} (first: ray {leaks[0]}).")
