"""The conformance suite's own tests: each check fails on the broken renderer made for it, with
the expected message, and passes on the oracle (naive for counters; scikit-learn ``test_estimator_checks.py``)."""
from __future__ import annotations

import functools

import pytest

from renderers.naive import Naive
from renderers.oracle import Oracle
from tests.conformance import broken, checks

p = functools.partial

# (broken renderer, check, regex its AssertionError must match)
CASES = [
    (broken.MutatesRays, checks.check_rays_not_mutated,
     r"^mutates-rays: intersect\(\) modifies rays\.tmax \(\d+ of 1500 rays changed, first: ray \d+\)\. "
     r"Copy the arrays before writing\.$"),
    (broken.StaleBuild, checks.check_build_is_idempotent,
     r"^stale-build: building another scene after the first changes the hits of \d+ of 576 rays"),
    (broken.DependsOnBatchSize, p(checks.check_hits_invariant_to_batch_split, batch=1),
     r"^depends-on-batch-size: splitting 300 rays into batches of 1 changes the hits of \d+ of 300 rays"),
    (broken.DependsOnBatchSize, p(checks.check_hits_invariant_to_batch_split, batch=7),
     r"batches of 7 changes the hits"),
    (broken.DependsOnBatchSize, p(checks.check_hits_invariant_to_batch_split, batch=1000),
     r"batches of 1000 changes the hits"),
    (broken.DependsOnRayOrder, checks.check_hits_invariant_to_ray_order,
     r"^depends-on-ray-order: permuting the rays changes the hits of \d+ of 1500 rays .*"
     r"Rays must be independent of their order\.$"),
    (broken.WrongMissConvention, checks.check_miss_convention,
     r"^wrong-miss-convention: \d+ of 1500 random rays miss without the miss convention t=inf, prim=-1, u=v=0"),
    (broken.OccludedIgnoresTmax, p(checks.check_occluded_agrees_with_intersect, tmax="inf"),
     r"^occluded-ignores-tmax: occluded\(\) blocks \d+ of 1500 rays where intersect\(\) finds no hit within "
     r"tmax \(first: ray \d+\)\.$"),
    (broken.OccludedIgnoresTmax, p(checks.check_occluded_agrees_with_intersect, tmax="below"),
     r"occluded\(\) blocks \d+ of 1500 rays where intersect\(\) finds no hit within tmax"),
    (broken.OccludedIgnoresTmax, p(checks.check_occluded_agrees_with_intersect, tmax="half"),
     r"occluded\(\) blocks \d+ of 1500 rays"),
    (broken.IgnoresTmin, checks.check_tmin_tmax_window,
     r"^ignores-tmin: with t in \[1\.5, inf\] 64 of 64 rays do not hit layer z=2 at t=2"),
    (broken.ReturnsNaN, checks.check_no_nan_outputs,
     r"^returns-nan: intersect\(\) returns NaN or non-finite t/u/v for \d+ of \d+ degenerate rays on grid-cube"),
    (broken.DropsTriangles, checks.check_matches_oracle_on_stairs,
     r"^drops-triangles: misses \d+ of 2304 stairs rays that the oracle hits away from any edge .*Evidence: "),
    (broken.DropsTriangles, checks.check_matches_oracle_on_cornell, r"^drops-triangles: misses \d+ of 4096 cornell"),
    (broken.DropsTriangles, checks.check_matches_oracle_on_procedural, r"^drops-triangles: .* of 4096 \S*blob"),
    (broken.LeaksEdges, checks.check_edges_and_vertices_watertight,
     r"^leaks-edges: \d+ of \d+ rays aimed at shared edges and vertices of a closed cube \(exactly, or within "
     r"an ULP from inside\) miss "
     r"\(first: ray \d+, .*\); the renderer declares robust_watertight=True\.$"),
    (broken.NaiveClaimsWatertight, checks.check_edges_and_vertices_watertight,
     r"^naive-claims-watertight: \d+ of \d+ rays aimed at shared edges and vertices of a closed cube"),
    (broken.CountersMissing, checks.check_counters_shape,
     r"^counters-missing: intersect\(counters=True\) returns neither Hits\.nodes nor Hits\.tris"),
]


@pytest.mark.parametrize("cls, check, message", CASES,
                         ids=[f"{c.name}-{checks.check_id(k)}" for c, k, _ in CASES])
def test_check_fails_on_its_broken_renderer(cls, check, message, tmp_path, monkeypatch):
    monkeypatch.setenv("RAYBENCH_EVIDENCE_DIR", str(tmp_path))
    with pytest.raises(AssertionError, match=message):
        check(cls())


@pytest.mark.parametrize("check", sorted({c for _, c, _ in CASES}, key=checks.check_id), ids=checks.check_id)
def test_check_passes_on_the_oracle(check):
    correct = Oracle()
    if not all(getattr(correct.capabilities, cap) for cap in checks.requirements(check)):
        correct = Naive()  # the oracle has no counters; naive is the simplest correct counting renderer
    check(correct)


def test_every_check_has_a_broken_renderer():
    """A check that nothing can make fail is a check that cannot fail."""
    covered = {checks.check_base_name(c) for _, c, _ in CASES}
    missing = {checks.check_base_name(c) for c in checks.all_checks()} - covered
    # The real-mesh check shares its machinery (_check_against_oracle) with the three scene checks.
    assert missing <= {"check_matches_oracle_on_real_mesh"}, f"checks without a broken renderer: {sorted(missing)}"


def test_capability_gating_reads_the_declared_capabilities():
    gated = {checks.check_base_name(c): checks.requirements(c) for c in checks.all_checks() if checks.requirements(c)}
    assert gated == {"check_edges_and_vertices_watertight": ("robust_watertight",),
                     "check_counters_shape": ("counters",)}
    caps = broken.DeclaresNothing.capabilities
    assert not any(getattr(caps, cap) for req in gated.values() for cap in req)


def test_check_ids_name_the_variant():
    ids = [checks.check_id(c) for c in checks.all_checks()]
    assert "check_hits_invariant_to_batch_split(batch=1)" in ids
    assert "check_occluded_agrees_with_intersect(tmax=below)" in ids
    assert len(ids) == len(set(ids))


class _KnownGap(broken.WrongMissConvention):
    EXPECTED_FAILURES = {"check_miss_convention": "misses report FLT_MAX, issue #0"}


class _FixedGap(Oracle):
    name = "fixed-gap"
    EXPECTED_FAILURES = {"check_miss_convention": "was broken once, issue #0"}


def test_expected_failure_is_a_strict_xfail():
    from tests.conformance.test_conformance import run_check

    with pytest.raises(pytest.xfail.Exception, match=r"misses report FLT_MAX, issue #0 — wrong-miss-convention: "):
        run_check(_KnownGap(), checks.check_miss_convention)
    with pytest.raises(pytest.fail.Exception, match=r"^fixed-gap: check_miss_convention now passes but is listed in "
                                                     r"EXPECTED_FAILURES \(was broken once, issue #0\)\. Remove the entry\.$"):
        run_check(_FixedGap(), checks.check_miss_convention)


def test_capability_gated_check_is_skipped_with_the_reason():
    from tests.conformance.test_conformance import run_check

    with pytest.raises(pytest.skip.Exception, match=r"^declares-nothing: capabilities\.robust_watertight is False$"):
        run_check(broken.DeclaresNothing(), checks.check_edges_and_vertices_watertight)
