"""Run the conformance checks on one renderer: ``check_renderer`` and ``run_check``.

``run_check`` runs one check variant on an instance with the suite's rules: a check whose
``requires`` names a capability that ``type(r).capabilities_for(r.params)`` lacks is skipped
with that reason; a check listed as an expected failure (the class's ``EXPECTED_FAILURES`` or
the caller's, keyed by the check's name or by its full variant id) is a strict xfail, so a gap
that got fixed shows up as ``xpass`` and counts as a failure (a stale entry must be removed).
A renderer that raises (anything but an AssertionError) fails that check, and the others still run.

``check_renderer`` runs them all (scikit-learn's ``check_estimator``, with its
``expected_failed_checks`` at call time) and returns one ``CheckResult`` per check variant;
``on_fail="raise"`` raises one ``AssertionError`` naming every failed check, which is what a
third party's pytest wants; ``on_fail=None`` returns the results for a table
(``raybench check``).
"""
from __future__ import annotations

import unittest
from dataclasses import dataclass

from harness import registry
from harness.contract import Renderer
from harness.errors import UserError
from harness.testing import checks as C

VERDICTS = ("pass", "fail", "xfail", "xpass", "skip")


@dataclass(frozen=True)
class CheckResult:
    """One check variant on one renderer.

    check : the variant id, ``check_hits_invariant_to_batch_split(batch=7)``
    verdict : one of ``VERDICTS``; ``fail`` and ``xpass`` are failures
    reason : one line: the failure message, the skip reason, or the expected failure's reason
    rules : the ``checks.RULES`` ids the failure broke (empty unless it failed)
    """

    check: str
    verdict: str
    reason: str = ""
    rules: tuple[str, ...] = ()

    @property
    def failed(self) -> bool:
        return self.verdict in ("fail", "xpass")


def _renderer_class(renderer) -> tuple[type[Renderer], dict]:
    """(class, params) from a registered name, a Renderer class or an instance."""
    if isinstance(renderer, str):
        avail = registry.probe(renderer)  # UserError for an unknown name
        if not avail.available:
            raise UserError(f"{renderer}: {avail.describe()}")
        return registry.load(renderer), {}
    if isinstance(renderer, type) and issubclass(renderer, Renderer):
        return renderer, {}
    if isinstance(renderer, Renderer):
        return type(renderer), dict(renderer.params)
    raise TypeError(f"check_renderer: expected a renderer name, a Renderer subclass or an instance, got {renderer!r}")


def expected_reason(renderer: Renderer, check, expected_failed_checks: dict | None = None) -> str | None:
    """The expected-failure reason for ``check`` (full variant id first, then the base name)."""
    expected = {**type(renderer).EXPECTED_FAILURES, **(expected_failed_checks or {})}
    return expected.get(C.check_id(check), expected.get(C.check_base_name(check)))


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def run_check(renderer: Renderer, check, expected_failed_checks: dict | None = None, *,
              raise_errors: bool = False) -> CheckResult:
    """Run ``check`` on ``renderer`` (an instance it may build and rebuild) with capability
    gating and strict expected failures; never raises for a check's own failure.
    ``raise_errors``: let an exception of the renderer (not an AssertionError) propagate with
    its traceback, as a test runner wants, instead of recording it as a failure."""
    cid = C.check_id(check)
    caps = C.capabilities_of(renderer)
    for cap in C.requirements(check):
        if not getattr(caps, cap):
            return CheckResult(cid, "skip", f"{renderer.name}: capabilities.{cap} is False")
    reason = expected_reason(renderer, check, expected_failed_checks)
    try:
        check(renderer)
    except unittest.SkipTest as exc:
        return CheckResult(cid, "skip", _one_line(exc))
    except AssertionError as exc:
        rules = tuple(getattr(exc, "rules", ()))
        if reason is not None:
            return CheckResult(cid, "xfail", _one_line(f"{reason} — {exc}"), rules)
        return CheckResult(cid, "fail", _one_line(exc), rules)
    except Exception as exc:  # the renderer raised: a failure of this check, the others still run
        if raise_errors and reason is None:
            raise
        text = f"{renderer.name}: {cid} raised {type(exc).__name__}: {exc}"
        return CheckResult(cid, "xfail" if reason is not None else "fail",
                           _one_line(f"{reason} — {text}" if reason is not None else text))
    if reason is not None:
        return CheckResult(cid, "xpass", f"{renderer.name}: {cid} now passes but is listed as an expected "
                                         f"failure ({reason}). Remove the entry.")
    return CheckResult(cid, "pass")


def check_renderer(renderer, params: dict | None = None, *, expected_failed_checks: dict | None = None,
                   checks: list | None = None, on_fail: str | None = "raise") -> list[CheckResult]:
    """Run every conformance check on a renderer; one ``CheckResult`` per check variant.

    renderer : a registered name (``"kd-cpu"``), a ``Renderer`` subclass, or an instance (its
        class and ``params`` are used; every check gets a fresh instance)
    params : renderer parameters (validated by the class; a bad one raises ``UserError``)
    expected_failed_checks : {check name or variant id: reason}, added to the class's
        ``EXPECTED_FAILURES``; each entry must fail (strict), like scikit-learn's
        ``check_estimator(expected_failed_checks=...)``
    checks : the check variants to run (default ``checks.all_checks()``)
    on_fail : "raise" (default) raises AssertionError listing the failed checks after all ran;
        None returns the results whatever they are
    """
    if on_fail not in ("raise", None):
        raise ValueError(f"on_fail: expected 'raise' or None, got {on_fail!r}")
    cls, own = _renderer_class(renderer)
    params = {**own, **(params or {})}
    cls(**params).close()  # validate the parameters before running anything
    results = []
    for check in checks if checks is not None else C.all_checks():
        r = cls(**params)
        try:
            results.append(run_check(r, check, expected_failed_checks))
        finally:
            r.close()
    failed = [res for res in results if res.failed]
    if failed and on_fail == "raise":
        name = cls.name or cls.__name__
        raise AssertionError(f"{name}: {len(failed)} of {len(results)} conformance checks failed:\n"
                             + "\n".join(f"  {res.check}: {res.verdict}: {res.reason}" for res in failed))
    return results
