"""Every conformance check (``harness.testing.checks.all_checks()``) on every available registered renderer.

Test ids read ``<renderer>-<check id>``, e.g. ``kd-cpu-check_hits_invariant_to_batch_split(batch=1)``,
so ``pytest -k occluded`` selects one family and ``pytest -k naive`` one renderer. A check whose
``requires`` names a capability the instance does not declare is skipped with that reason; an
entry of the renderer's ``EXPECTED_FAILURES`` (keyed by the check's name, or by its full id for
one variant) makes that check a strict xfail, so a fixed gap shows up as XPASS -> failure. The
rules themselves live in ``harness.testing.suite.run_check``; this module maps its verdicts
onto pytest outcomes.

Each renderer runs once per entry of its ``CONFORMANCE_VARIANTS`` (default ``[{}]``), and the
capabilities that gate checks are those of the instance, ``type(r).capabilities_for(r.params)``:
``naive(robust=True)-check_edges_and_vertices_watertight`` runs, ``naive-check_...`` is skipped.
"""
from __future__ import annotations

import pytest

from harness.testing import checks, suite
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


def run_check(renderer, check, expected_failed_checks: dict | None = None) -> None:
    """Run one check with the kit's capability gating and strict xfails, as pytest outcomes."""
    res = suite.run_check(renderer, check, expected_failed_checks, raise_errors=True)  # tracebacks kept
    if res.verdict == "skip":
        pytest.skip(res.reason)
    if res.verdict == "xfail":
        pytest.xfail(res.reason)
    if res.verdict in ("fail", "xpass"):
        pytest.fail(res.reason, pytrace=False)


@pytest.mark.parametrize("check", CHECKS, ids=[checks.check_id(c) for c in CHECKS])
def test_conformance(renderer, check):
    run_check(renderer, check)
