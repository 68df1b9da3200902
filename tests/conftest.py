"""Shared fixtures: one ``renderer`` fixture parametrised from the registry.

``renderer_cls`` / ``renderer`` are parametrised over ``harness.registry.names()`` with ids equal
to the renderer names, so ``pytest -k kd-cpu`` selects one renderer everywhere. A renderer that
is unavailable here (its subprocess probe says so, or its module does not import yet) is a skip
carrying the probe's reason and fix, never a failure: Mitsuba's conftest drops absent backends
the same way, but through ``globals()`` fixtures that cannot be grepped.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

# Test helpers are imported as ``tests.<pkg>.<module>`` (also by renderer subprocesses spawned by
# the runner's tests), so the repository root must be importable however pytest is started.
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from harness import registry  # noqa: E402


def renderer_names() -> list[str]:
    """The registered renderer names, as collected (plugins added by tests later are not)."""
    return registry.names()


def available_renderer_class(name: str):
    """The class registered as ``name``, or ``pytest.skip`` with the reason it cannot run here."""
    avail = registry.probe(name)
    if not avail.available:
        pytest.skip(f"{name}: {avail.describe()}")
    try:
        return registry.load(name)
    except Exception as exc:  # the probe imports in a child; a parent-side failure is a skip too
        pytest.skip(f"{name}: import failed ({type(exc).__name__}: {exc})")


@pytest.fixture(params=renderer_names(), ids=renderer_names())
def renderer_cls(request):
    """Each registered renderer class that is available here (skip with its reason otherwise)."""
    return available_renderer_class(request.param)


@pytest.fixture
def renderer(renderer_cls):
    """A fresh instance of each available renderer with default parameters; closed afterwards."""
    r = renderer_cls()
    yield r
    r.close()
