"""Every conformance check (``harness.testing.checks.all_checks()``) on every available registered renderer.

Test ids read ``<renderer>-<check id>``, e.g. ``kd-cpu-check_hits_invariant_to_batch_split(batch=1)``,
so ``pytest -k occluded`` selects one family and ``pytest -k naive`` one renderer. The items come
from the kit's own ``harness.testing.parametrize_with_checks``, the form a plugin's tests use
(examples/grid-plugin): a check whose ``requires`` names a capability the instance does not
declare is skipped with that reason, an entry of the renderer's ``EXPECTED_FAILURES`` (keyed by
the check's name, or by its full id for one variant) makes that check a strict xfail, so a fixed
gap shows up as XPASS -> failure, and a renderer that cannot run here is a skip with its reason.

Each renderer runs once per entry of its ``CONFORMANCE_VARIANTS`` (default ``[{}]``), and the
capabilities that gate checks are those of the instance, ``type(r).capabilities_for(r.params)``:
``naive(robust=True)-check_edges_and_vertices_watertight`` runs, ``naive-check_...`` is skipped.
"""
from __future__ import annotations

from harness.testing import parametrize_with_checks
from tests.conftest import renderer_variants


@parametrize_with_checks(renderer_variants())
def test_conformance(renderer, check):
    check(renderer)
