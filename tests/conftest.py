"""Shared fixtures: one ``renderer`` fixture parametrised from the registry.

``renderer_cls`` / ``renderer`` are parametrised over ``harness.registry.names()`` with ids equal
to the renderer names, so ``pytest -k kd-cpu`` selects one renderer everywhere. A renderer that
is unavailable here (its subprocess probe says so, or its module does not import yet) is a skip
carrying the probe's reason and fix, never a failure: Mitsuba's conftest drops absent backends
the same way, but through ``globals()`` fixtures that cannot be grepped.

``renderer_variants()`` adds each renderer's ``CONFORMANCE_VARIANTS`` (parameter sets such as
``{"robust": True}``) for suites that run every mode; ``variant_id`` names them
``naive(robust=True)``, and the default variant ``{}`` keeps the bare name.
"""
from __future__ import annotations

import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

# Test helpers are imported as ``tests.<pkg>.<module>`` (also by renderer subprocesses spawned by
# the runner's tests), so the repository root must be importable however pytest is started.
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from harness import registry  # noqa: E402


def pytest_xdist_auto_num_workers(config) -> int:
    """``-n auto`` (pyproject's addopts): one worker per core, at most 4. Most of a cold run is
    numba compiling kernels, one at a time per process, so two cores nearly halve it; past a few
    workers the runner's tests, whose cells are processes with numba threads of their own, only
    oversubscribe the machine."""
    import os

    return max(1, min(4, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1))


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


def variant_id(name: str, params: dict) -> str:
    """``naive`` for the default parameters, ``naive(robust=True)`` for a variant."""
    if not params:
        return name
    return f"{name}(" + ", ".join(f"{k}={v}" for k, v in params.items()) + ")"


def renderer_variants() -> list[tuple[str, dict]]:
    """(name, params) for every registered renderer and each of its ``CONFORMANCE_VARIANTS``.

    Reading the variants needs the class, and a class is imported only after its subprocess probe
    says it is available (a backend may abort on import); the probes run concurrently and are
    cached, so the fixtures reuse them. An unavailable renderer keeps one default entry, which
    its fixture then skips with the reason."""
    names = renderer_names()
    with ThreadPoolExecutor(max_workers=max(1, len(names))) as pool:
        avail = dict(zip(names, pool.map(registry.probe, names)))
    out: list[tuple[str, dict]] = []
    for name in names:
        variants: list[dict] = [{}]
        if avail[name].available:
            try:
                variants = [dict(v) for v in registry.load(name).CONFORMANCE_VARIANTS] or [{}]
            except Exception:  # the fixture reports the import failure as a skip
                pass
        out += [(name, v) for v in variants]
    return out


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


def pytest_configure(config):
    # Registered here rather than in pyproject.toml so that the marker travels with its tests.
    config.addinivalue_line("markers", "plugin: the example third-party plugin (examples/grid-plugin), "
                                       "installed by .ci/run; about a minute")
