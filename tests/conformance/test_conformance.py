"""Every conformance check (``checks.all_checks()``) on every available registered renderer.

Test ids read ``<renderer>-<check id>``, e.g. ``kd-cpu-check_hits_invariant_to_batch_split(batch=1)``,
so ``pytest -k occluded`` selects one family and ``pytest -k naive`` one renderer. A check whose
``requires`` names a capability the renderer does not declare is skipped with that reason; an
entry of the renderer's ``EXPECTED_FAILURES`` (keyed by the check's name, or by its full id for
one variant) makes that check a strict xfail, so a fixed gap shows up as XPASS -> failure.

Each renderer runs once per entry of its ``CONFORMANCE_VARIANTS`` (default ``[{}]``), and the
capabilities that gate checks are those of the instance, ``type(r).capabilities_for(r.params)``:
``naive(robust=True)-check_edges_and_vertices_watertight`` runs, ``naive-check_...`` is skipped.
"""
from __future__ import annotations

import pytest

from tests.conformance import checks
from tests.conftest import available_renderer_class, renderer_variants, variant_id

CHECKS = checks.all_checks()


def pytest_generate_tests(metafunc):
    # At collection of this module only: importing run_check (tests/conformance/test_checks.py
    # does) must not probe every backend.
    if "renderer" in metafunc.fixturenames:
        variants = renderer_variants()
        metafunc.parametrize("renderer", variants, ids=[variant_id(n, p) for n, p in variants], indirect=True)


@pytest.fixture
def renderer(request):
    """A fresh instance of each available renderer in each conformance variant; closed afterwards."""
    name, params = request.param
    r = available_renderer_class(name)(**params)
    yield r
    r.close()


def run_check(renderer, check) -> None:
    """Run one check on one renderer with the suite's capability gating and strict xfails."""
    caps = type(renderer).capabilities_for(renderer.params)
    for cap in checks.requirements(check):
        if not getattr(caps, cap):
            pytest.skip(f"{renderer.name}: capabilities.{cap} is False")
    expected = renderer.EXPECTED_FAILURES
    reason = expected.get(checks.check_id(check), expected.get(checks.check_base_name(check)))
    if reason is None:
        check(renderer)
        return
    # A strict xfail, spelled out: a marker added at run time does not turn an unexpected pass
    # into a failure in every pytest version, and a fixed gap must not go unnoticed.
    try:
        check(renderer)
    except AssertionError as exc:
        pytest.xfail(f"{reason} — {exc}")
    pytest.fail(f"{renderer.name}: {checks.check_id(check)} now passes but is listed in EXPECTED_FAILURES "
                f"({reason}). Remove the entry.")


@pytest.mark.parametrize("check", CHECKS, ids=[checks.check_id(c) for c in CHECKS])
def test_conformance(renderer, check):
    run_check(renderer, check)
