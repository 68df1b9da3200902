"""The conformance kit's own tests: every check variant and every failure branch (rule id) fails
on a broken renderer made for it, and the checks pass on the correct references (scikit-learn
``sklearn/utils/tests/test_estimator_checks.py``)."""
from __future__ import annotations

import ast
import inspect
import re

import numpy as np
import pytest

from harness import registry
from harness.testing import agreement, broken, check_renderer, checks, geometry, rules, run_check, scenes, suite

PROOFS = broken.PROOFS


@pytest.mark.parametrize("cls, check, rule", PROOFS,
                         ids=[f"{c.name}-{checks.check_id(k)}-{r}" for c, k, r in PROOFS])
def test_check_fails_on_its_broken_renderer(cls, check, rule, tmp_path, monkeypatch):
    monkeypatch.setenv("RAYBENCH_EVIDENCE_DIR", str(tmp_path))
    if check is checks.check_matches_oracle_on_real_mesh and scenes.real_mesh_path() is None:
        pytest.skip(f"no real mesh: {scenes.MESHES / 'bunny.ply'} is absent")
    r = cls()
    try:
        with pytest.raises(checks.CheckFailure) as info:
            check(r)
    finally:
        r.close()
    assert rule in info.value.rules, f"{cls.name} broke {info.value.rules}, not {rule}: {info.value}"
    msg = str(info.value)
    assert msg.startswith(f"{cls.name}: ") and msg.endswith("]") and rule in msg.rsplit("[", 1)[1]


@pytest.mark.parametrize("check", checks.all_checks(), ids=checks.check_id)
def test_check_passes_on_a_correct_renderer(check):
    correct = registry.create("oracle")
    caps = checks.capabilities_of(correct)
    if not all(getattr(caps, cap) for cap in checks.requirements(check)):
        correct = registry.create("naive")  # the oracle has no counters; naive is the simplest correct counting one
    res = run_check(correct, check)
    assert res.verdict in ("pass", "skip") and (res.verdict == "pass" or "real mesh" in res.reason), res


def _rules_in_source() -> set[str]:
    """Every string literal of the kit's check modules shaped like a rule id (``family.name``,
    with a family that RULES uses): the ids their failure branches raise, typos included."""
    families = {r.split(".")[0] for r in checks.RULES}
    body = [stmt for module in (checks, agreement, geometry, rules)
            for stmt in ast.parse(inspect.getsource(module)).body  # the RULES table itself aside
            if not (isinstance(stmt, ast.AnnAssign) and getattr(stmt.target, "id", "") == "RULES")]
    return {node.value for stmt in body for node in ast.walk(stmt)
            if isinstance(node, ast.Constant) and isinstance(node.value, str)
            and re.fullmatch(r"[a-z]+\.[a-z-]+", node.value) and node.value.split(".")[0] in families}


def test_every_rule_is_declared_and_raised_somewhere():
    """A rule id in the code must be in RULES, and every declared rule must be used."""
    in_source = _rules_in_source()
    assert in_source - set(checks.RULES) == set(), f"undeclared rule ids: {sorted(in_source - set(checks.RULES))}"
    assert set(checks.RULES) - in_source == set(), f"declared but never raised: {sorted(set(checks.RULES) - in_source)}"


def test_every_check_variant_and_every_rule_has_a_broken_renderer():
    """A check (or a branch of one) that nothing can make fail is a check that cannot fail:
    every variant of all_checks() and every rule id of RULES is proven by a broken renderer."""
    variants = {checks.check_id(c) for c in checks.all_checks()}
    proven_variants = {checks.check_id(c) for _, c, _ in PROOFS}
    assert variants - proven_variants == set(), f"variants without a broken renderer: {sorted(variants - proven_variants)}"
    proven_rules = {r for _, _, r in PROOFS}
    assert set(checks.RULES) - proven_rules == set(), f"rules without a broken renderer: {sorted(set(checks.RULES) - proven_rules)}"
    assert proven_variants <= variants and proven_rules <= set(checks.RULES)


@pytest.mark.parametrize("label, fn, size", [("stairs", scenes.stairs, 48), ("cornell", scenes.cornell, 64),
                                             ("blob", scenes.blob, 64)])
def test_scene_checks_have_real_occluders(label, fn, size):
    """The probe rays of each scene check are blocked often and passed often (a renderer that
    never occludes, or always does, fails there even where the lights' shadow rays are all free)."""
    occ, total = checks.reference_occlusion_counts(fn, size, size)["probe"]
    assert 0.2 * total <= occ, f"{label}: only {occ} of {total} probe rays are occluded"
    assert occ <= 0.95 * total, f"{label}: {occ} of {total} probe rays are occluded"


def test_near_origin_rays_hit_near_their_origin():
    """Most near-origin rays hit within 3 % of the scene's size, on both scenes (the oracle says)."""
    for kind in ("closed", "open"):
        scene, rays = checks.near_origin_rays(kind)
        o = registry.create("oracle")
        o.build(scene)
        h = o.intersect(rays)
        lo, hi = scene.bounds()
        dist = np.asarray(h.t, np.float64) * np.linalg.norm(rays.directions.astype(np.float64), axis=1)
        near = h.hit & (dist < 0.03 * float(np.linalg.norm(np.asarray(hi) - np.asarray(lo))))
        assert near.mean() > 0.6, (kind, near.mean())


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
    assert "check_near_origin_hits(scene=open)" in ids
    assert len(ids) == len(set(ids))


class _KnownGap(broken.WrongMissConvention):
    EXPECTED_FAILURES = {"check_miss_convention": "misses report FLT_MAX"}


class _FixedGap(broken.Wrapped):
    name = "fixed-gap"
    EXPECTED_FAILURES = {"check_miss_convention": "was broken once"}


def test_expected_failure_is_a_strict_xfail():
    from harness.testing.parametrize import run_check_in_pytest as pytest_run_check

    with pytest.raises(pytest.xfail.Exception, match=r"misses report FLT_MAX — wrong-miss-convention: "):
        pytest_run_check(_KnownGap(), checks.check_miss_convention)
    with pytest.raises(pytest.fail.Exception, match=r"^fixed-gap: check_miss_convention now passes but is listed as "
                                                     r"an expected failure \(was broken once\)\. Remove the entry\.$"):
        pytest_run_check(_FixedGap(), checks.check_miss_convention)


def test_expected_failures_given_at_call_time():
    """check_renderer(expected_failed_checks=...) adds to the class's EXPECTED_FAILURES, strictly."""
    only = [checks.check_miss_convention, checks.check_tmin_tmax_window]
    res = check_renderer(broken.WrongMissConvention, checks=only, on_fail=None)
    assert [r.verdict for r in res] == ["fail", "pass"] and res[0].rules == ("miss.sentinel",)
    res = check_renderer(broken.WrongMissConvention, checks=only,
                         expected_failed_checks={"check_miss_convention": "FLT_MAX misses"})
    assert [r.verdict for r in res] == ["xfail", "pass"] and res[0].reason.startswith("FLT_MAX misses — ")
    with pytest.raises(AssertionError, match=r"check_tmin_tmax_window: xpass: .*listed as an expected failure"):
        check_renderer(broken.WrongMissConvention, checks=only,
                       expected_failed_checks={"check_miss_convention": "a", "check_tmin_tmax_window": "b"})
    with pytest.raises(AssertionError, match=r"^wrong-miss-convention: 1 of 2 conformance checks failed:\n"
                                             r"  check_miss_convention: fail: .*\[miss\.sentinel\]$"):
        check_renderer(broken.WrongMissConvention(), checks=only)


class _Raises(broken.Wrapped):
    name = "raises-in-occluded"

    def occluded(self, rays):
        raise RuntimeError("kernel launch failed")


def test_a_renderer_that_raises_fails_that_check_and_the_rest_still_run():
    res = check_renderer(_Raises, checks=[checks.check_miss_convention, checks.check_counters_shape], on_fail=None)
    assert [(r.verdict, r.rules) for r in res] == [("fail", ()), ("skip", ())]
    assert res[0].reason == ("raises-in-occluded: check_miss_convention raised RuntimeError: kernel launch failed")


def test_check_renderer_accepts_a_name_and_validates_params():
    from harness.errors import UserError

    res = check_renderer("oracle", {"brute": True}, checks=[checks.check_tmin_tmax_window])
    assert [r.verdict for r in res] == ["pass"]
    with pytest.raises(UserError, match=r"oracle: unknown parameter 'bogus'"):
        check_renderer("oracle", {"bogus": 1})
    with pytest.raises(UserError, match=r"renderer 'no-such' is not registered"):
        check_renderer("no-such")


def test_capability_gated_check_is_skipped_with_the_reason():
    from harness.testing.parametrize import run_check_in_pytest as pytest_run_check

    with pytest.raises(pytest.skip.Exception, match=r"^declares-nothing: capabilities\.robust_watertight is False$"):
        pytest_run_check(broken.DeclaresNothing(), checks.check_edges_and_vertices_watertight)
    assert suite.run_check(broken.DeclaresNothing(), checks.check_counters_shape).verdict == "skip"
