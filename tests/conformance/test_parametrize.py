"""``harness.testing.parametrize_with_checks``, the kit as pytest items: one item per renderer and
check variant with ids ``<renderer>-<check id>``, each ending as the check's verdict (pass, skip
with the capability it lacks, strict xfail for an expected failure), and a bad argument as one
UserError line. (A planted broken rule as one failing item naming it: tests/test_grid_plugin.py.)"""
from __future__ import annotations

import pytest

from harness.errors import UserError
from harness.testing import broken, checks, parametrize_with_checks
from harness.testing.parametrize import ConformanceCheck, RendererFactory


def _items(mark):
    names, items = mark.args
    assert names == "renderer, check"
    return items


def test_one_item_per_renderer_and_check_variant_named_after_both():
    items = _items(parametrize_with_checks([broken.WrongMissConvention, ("oracle", {"brute": True})]))
    want = [f"{label}-{checks.check_id(c)}" for label in ("wrong-miss-convention", "oracle(brute=True)")
            for c in checks.all_checks()]
    assert [p.id for p in items] == want
    factory, check = items[0].values
    assert isinstance(factory, RendererFactory) and isinstance(check, ConformanceCheck)
    assert repr(check) == checks.check_id(checks.all_checks()[0])  # what pytest prints for the value


def test_a_check_subset_and_one_renderer_alone():
    items = _items(parametrize_with_checks(broken.WrongMissConvention, checks=[checks.check_miss_convention]))
    assert [p.id for p in items] == ["wrong-miss-convention-check_miss_convention"]


def _outcome(renderer, check, expected=None):
    """The pytest outcome exception an item raises, or None for a pass."""
    try:
        ConformanceCheck(check, expected)(renderer)
    except (pytest.skip.Exception, pytest.xfail.Exception, pytest.fail.Exception) as e:
        return type(e), str(e)
    return None


def test_each_item_ends_as_its_verdict():
    assert _outcome(RendererFactory(broken.Wrapped), checks.check_miss_convention) is None
    kind, msg = _outcome(RendererFactory(broken.WrongMissConvention), checks.check_miss_convention)
    assert kind is pytest.fail.Exception and msg.startswith("wrong-miss-convention: ") and "[miss.sentinel]" in msg
    kind, msg = _outcome(RendererFactory(broken.DeclaresNothing), checks.check_edges_and_vertices_watertight)
    assert kind is pytest.skip.Exception and msg == "declares-nothing: capabilities.robust_watertight is False"


def test_expected_failed_checks_are_strict_xfails_given_as_a_dict_or_per_instance():
    gap = {"check_miss_convention": "reports FLT_MAX"}
    kind, msg = _outcome(RendererFactory(broken.WrongMissConvention), checks.check_miss_convention, gap)
    assert kind is pytest.xfail.Exception and msg.startswith("reports FLT_MAX — "), msg
    kind, _ = _outcome(RendererFactory(broken.WrongMissConvention), checks.check_miss_convention, lambda r: gap)
    assert kind is pytest.xfail.Exception
    kind, msg = _outcome(RendererFactory(broken.Wrapped), checks.check_miss_convention, gap)  # passes: stale entry
    assert kind is pytest.fail.Exception and "now passes but is listed as an expected failure" in msg, msg


def test_a_bad_argument_is_one_user_error_line():
    with pytest.raises(UserError, match=r"^parametrize_with_checks: expected a renderer name, a Renderer subclass "
                                        r"or instance, or a \(name or class, params\) pair, got 42$"):
        parametrize_with_checks(42)
    with pytest.raises(UserError):  # a class's parameters are checked at collection
        parametrize_with_checks((broken.Wrapped, {"no_such_param": 1}))
