"""Renderers that must be available here: ``RAYBENCH_REQUIRE=naive,kd-cpu,...`` (``.ci/run`` sets it).

Everywhere else an unavailable renderer is a skip carrying its reason, so a CI machine that lost
a backend (no OpenCL platform, a Mitsuba that cannot load libLLVM) would skip its tests and go
green. Listing the renderers CI installs turns that into a failure that names the renderer and
its probe's reason and fix. Unset (a developer's machine), the test is skipped.
"""
from __future__ import annotations

import os

import pytest

from harness import registry

REQUIRED = [n.strip() for n in os.environ.get("RAYBENCH_REQUIRE", "").split(",") if n.strip()]


def required_problems(names: list[str]) -> list[str]:
    """One line per required renderer that is not registered or not available here."""
    known = set(registry.names())
    out = []
    for name in names:
        if name not in known:
            out.append(f"{name}: not registered (known: {', '.join(sorted(known))})")
            continue
        avail = registry.probe(name)
        if not avail.available:
            out.append(f"{name}: {avail.describe()}")
    return out


@pytest.mark.skipif(not REQUIRED, reason="RAYBENCH_REQUIRE is not set (CI sets it in .ci/run)")
@pytest.mark.parametrize("name", REQUIRED or ["-"])
def test_required_renderer_is_available(name):
    problems = required_problems([name])
    assert not problems, f"RAYBENCH_REQUIRE lists {name}, but " + problems[0]


def test_required_problems_name_the_renderer_and_the_reason(monkeypatch):
    from tests.conformance.test_raybench_check import ROOT

    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    monkeypatch.setenv("RAYBENCH_EXTRA_RENDERERS", "unavailable-here=tests.conformance.test_raybench_check:Unavailable")
    registry.entry_point_table.cache_clear()
    registry.probe.cache_clear()
    try:
        assert required_problems(["oracle"]) == []
        assert required_problems(["unavailable-here"]) == [
            "unavailable-here: unavailable: no such device — install the device's driver"]
        assert required_problems(["no-such"])[0].startswith("no-such: not registered (known: ")
    finally:
        monkeypatch.delenv("RAYBENCH_EXTRA_RENDERERS")
        registry.entry_point_table.cache_clear()
        registry.probe.cache_clear()
