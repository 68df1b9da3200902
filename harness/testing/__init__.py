"""The conformance kit: the checks every raybench renderer must pass, shipped with the package.

    from harness.testing import check_renderer
    check_renderer("kd-cpu")                        # raises AssertionError naming failed checks
    check_renderer(MyRenderer, {"cells": 64}, expected_failed_checks={"check_x": "why"})

or, one pytest item per check (scikit-learn's ``parametrize_with_checks``)::

    @parametrize_with_checks([MyRenderer, (MyRenderer, {"cells": 64})])
    def test_conformance(renderer, check):
        check(renderer)

or ``raybench check NAME [--params JSON]`` on the command line. ``checks`` holds the checks,
``rules`` their rule ids, ``geometry`` the rays they trace and where hits lie, ``agreement`` the
comparison with the oracle, ``scenes`` the small scenes they use, ``broken`` the deliberately
broken renderers that prove every failure branch can fail, ``suite`` the runner and
``parametrize`` its pytest form. The kit imports the base (contract, registry, pipeline, errors)
and never a renderer module: the oracle it compares against is found through the registry like
any other plugin.
"""
from harness.testing.checks import CheckFailure, all_checks, check_base_name, check_id
from harness.testing.parametrize import parametrize_with_checks
from harness.testing.suite import CheckResult, check_renderer, run_check

__all__ = ["CheckFailure", "CheckResult", "all_checks", "check_base_name", "check_id", "check_renderer",
           "parametrize_with_checks", "run_check"]
