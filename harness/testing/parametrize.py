"""The conformance kit as pytest items: ``parametrize_with_checks``, one item per check variant.

    from harness.testing import parametrize_with_checks
    from raybench_grid import UniformGrid

    @parametrize_with_checks([UniformGrid, (UniformGrid, {"density": 0.5})],
                             expected_failed_checks={"check_x": "why"})
    def test_raybench_conformance(renderer, check):
        check(renderer)

scikit-learn's ``parametrize_with_checks`` is the model: a plugin author's pytest run lists
``grid-check_rays_not_mutated``, ``grid(density=0.5)-check_no_nan_outputs``, … and a broken rule
is one red item whose message names it, where ``check_renderer`` inside one test gives one red
dot for all of them. The verdicts are ``harness.testing.suite.run_check``'s (capability gating,
strict expected failures), mapped to pytest outcomes in one place, ``pytest_outcome``:
skip → skipped, xfail → xfailed, xpass and fail → failed (an expected failure that now passes is
a stale entry, as in ``check_renderer``). Each item makes a fresh instance and closes it, so no
check sees another's built state. pytest is imported only when this is used: the kit itself
runs without it (``raybench check``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from harness import registry
from harness.contract import Renderer
from harness.errors import UserError
from harness.testing import checks as C
from harness.testing import suite


def _label(name: str, params: dict) -> str:
    """``grid`` for the default parameters, ``grid(density=0.5)`` otherwise (``raybench check``'s
    and the test suite's variant names)."""
    return name if not params else f"{name}(" + ", ".join(f"{k}={v}" for k, v in params.items()) + ")"


@dataclass(frozen=True)
class RendererFactory:
    """How an item makes its renderer: a registered name or a class, with parameters. Calling it
    gives a fresh instance; a registered renderer that cannot run here is a pytest skip naming
    the reason and the fix."""

    target: str | type[Renderer]
    params: dict = field(default_factory=dict)

    @property
    def label(self) -> str:
        name = self.target if isinstance(self.target, str) else (self.target.name or self.target.__name__)
        return _label(name, self.params)

    def __call__(self) -> Renderer:
        if isinstance(self.target, str):
            avail = registry.probe(self.target)  # UserError for an unknown name
            if not avail.available:
                import pytest

                pytest.skip(f"{self.target}: {avail.describe()}")
            return registry.load(self.target)(**self.params)
        return self.target(**self.params)

    def __repr__(self) -> str:
        return self.label


def _factory(renderer) -> RendererFactory:
    """A ``RendererFactory`` from what ``parametrize_with_checks`` accepts (see there)."""
    if isinstance(renderer, RendererFactory):
        return renderer
    if isinstance(renderer, tuple) and len(renderer) == 2 and isinstance(renderer[1], dict):
        target, params = renderer
    else:
        target, params = renderer, {}
    if isinstance(target, Renderer):
        target, params = type(target), {**target.params, **params}
    if isinstance(target, str) or (isinstance(target, type) and issubclass(target, Renderer)):
        return RendererFactory(target, dict(params))
    raise UserError(f"parametrize_with_checks: expected a renderer name, a Renderer subclass or instance, or "
                    f"a (name or class, params) pair, got {renderer!r}")


def pytest_outcome(result: suite.CheckResult) -> None:
    """End the running pytest item as ``result`` says: return for a pass, else skip, xfail or
    fail with the result's one-line reason (no traceback: the reason names the rule)."""
    import pytest

    if result.verdict == "skip":
        pytest.skip(result.reason)
    if result.verdict == "xfail":
        pytest.xfail(result.reason)
    if result.failed:
        pytest.fail(result.reason, pytrace=False)


def run_check_in_pytest(renderer: Renderer, check, expected_failed_checks: dict | None = None) -> None:
    """``suite.run_check`` on an instance, as a pytest outcome; an exception the renderer raises
    (not a check's AssertionError) keeps its traceback."""
    pytest_outcome(suite.run_check(renderer, check, expected_failed_checks, raise_errors=True))


@dataclass(frozen=True)
class ConformanceCheck:
    """One check variant as a pytest item's ``check``: ``check(renderer)`` runs it on a fresh
    instance from the item's ``renderer`` (a ``RendererFactory``, or an instance whose class and
    parameters are used) and ends the item with the verdict."""

    check: Callable
    expected_failed_checks: dict | Callable | None = None

    def __call__(self, renderer) -> None:
        factory = _factory(renderer)
        instance = factory()
        try:
            expected = self.expected_failed_checks
            if callable(expected):
                expected = expected(instance)
            run_check_in_pytest(instance, self.check, expected)
        finally:
            instance.close()

    def __repr__(self) -> str:
        return C.check_id(self.check)


def parametrize_with_checks(renderers, expected_failed_checks: dict | Callable | None = None, *,
                            checks: list | None = None):
    """A ``pytest.mark.parametrize("renderer, check", ...)`` with one item per renderer and check
    variant, ids ``<renderer>-<check id>`` (``grid(density=0.5)-check_hits_invariant_to_batch_split(batch=7)``),
    so ``pytest -k occluded`` picks a family. The test body is ``check(renderer)``.

    renderers : one, or a list, of: a registered name (``"kd-cpu"``), a ``Renderer`` subclass, a
        ``Renderer`` instance (its class and parameters), or a ``(name or class, params)`` pair
    expected_failed_checks : {check name or variant id: reason} for every renderer, or a callable
        taking the fresh instance and returning that dict (scikit-learn's form); added to each
        class's ``EXPECTED_FAILURES``, strictly (a listed check that passes fails its item)
    checks : the check variants (default ``harness.testing.checks.all_checks()``)

    A class's parameters are checked here, at collection (a bad one raises ``UserError`` before
    any check runs); a registered name is resolved when its item runs, where an unavailable
    renderer is a skip with its reason.
    """
    import pytest

    many = isinstance(renderers, list) or (isinstance(renderers, tuple) and not (
        len(renderers) == 2 and isinstance(renderers[1], dict)))
    factories = [_factory(r) for r in (renderers if many else [renderers])]
    for f in factories:
        if not isinstance(f.target, str):
            f().close()  # the parameters are valid, or UserError now
    chosen = C.all_checks() if checks is None else list(checks)
    items = [pytest.param(f, ConformanceCheck(check, expected_failed_checks), id=f"{f.label}-{C.check_id(check)}")
             for f in factories for check in chosen]
    return pytest.mark.parametrize("renderer, check", items)


__all__ = ["ConformanceCheck", "RendererFactory", "parametrize_with_checks", "pytest_outcome", "run_check_in_pytest"]
