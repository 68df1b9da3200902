"""Renderer registry: finds plugins only through the ``raybench.renderers`` entry-point group.

The harness never imports ``renderers.*`` directly, so adding a renderer touches only
``renderers/`` and one entry-point line. Availability probes run in a subprocess
(``python -m harness.probe NAME``) because a failing backend can abort the process: Mitsuba's
LLVM variant on the system's libLLVM 15 dies with "Cannot select fminimum", and some OpenCL
drivers segfault on enumeration. A probe that crashes or hangs reports "unavailable".
"""
from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from importlib.metadata import EntryPoint, entry_points

from harness.contract import Availability, Renderer
from harness.errors import UserError

GROUP = "raybench.renderers"
PROBE_TIMEOUT_S = 120.0

# Extra entry points (name -> "module:Class") added at run time; used by tests to register
# deliberately broken renderers without installing them. Inherited by subprocesses through
# the RAYBENCH_EXTRA_RENDERERS environment variable ("name=module:Class;...").
_EXTRA_ENV = "RAYBENCH_EXTRA_RENDERERS"


def _extra() -> dict[str, str]:
    out = {}
    for item in filter(None, os.environ.get(_EXTRA_ENV, "").split(";")):
        name, _, target = item.partition("=")
        out[name.strip()] = target.strip()
    return out


def register_extra(name: str, target: str) -> None:
    """Register ``name`` -> ``"module:Class"`` for this process and its children (tests only)."""
    items = _extra()
    items[name] = target
    os.environ[_EXTRA_ENV] = ";".join(f"{k}={v}" for k, v in items.items())
    entry_point_table.cache_clear()
    probe.cache_clear()


@functools.lru_cache(maxsize=None)
def entry_point_table() -> dict[str, EntryPoint]:
    eps = {ep.name: ep for ep in entry_points(group=GROUP)}
    for name, target in _extra().items():
        eps[name] = EntryPoint(name=name, value=target, group=GROUP)
    return dict(sorted(eps.items()))


def names() -> list[str]:
    """Every registered renderer name, sorted."""
    return list(entry_point_table())


def unknown_message(name: str, where: str = "") -> str:
    known = ", ".join(names()) or "none"
    prefix = f"{where}: " if where else ""
    return (f"{prefix}renderer {name!r} is not registered (known: {known}). "
            "Check the name, or install the package that provides it.")


def load(name: str, where: str = "") -> type[Renderer]:
    """The renderer class registered as ``name``; UserError listing the known names if none."""
    eps = entry_point_table()
    if name not in eps:
        raise UserError(unknown_message(name, where))
    cls = eps[name].load()
    if not (isinstance(cls, type) and issubclass(cls, Renderer)):
        raise TypeError(f"entry point {name} = {eps[name].value} is not a harness.contract.Renderer")
    return cls


def create(name: str, params: dict | None = None) -> Renderer:
    """Instantiate renderer ``name`` with validated ``params``."""
    return load(name)(**(params or {}))


def probe_in_process(name: str) -> Availability:
    """Run the renderer's probe here (may abort the process: prefer ``probe``)."""
    try:
        cls = load(name)
    except UserError:
        raise
    except Exception as exc:  # an import failure is the renderer's unavailability, not ours
        return Availability(False, f"import failed ({type(exc).__name__}: {exc})",
                            "reinstall raybench with its dependencies (pip install raybench; "
                            "in a checkout: bash .ci/setup)")
    try:
        return cls.probe()
    except Exception as exc:
        return Availability(False, f"probe raised {type(exc).__name__}: {exc}", "see the renderer's docs")


@functools.lru_cache(maxsize=None)
def probe(name: str) -> Availability:
    """Availability of ``name``, checked in a subprocess so a backend abort cannot kill us."""
    if name not in entry_point_table():
        raise UserError(unknown_message(name))
    try:
        proc = subprocess.run([sys.executable, "-m", "harness.probe", name], capture_output=True,
                              text=True, timeout=PROBE_TIMEOUT_S, env=os.environ.copy())
    except subprocess.TimeoutExpired:
        return Availability(False, f"probe hung for more than {PROBE_TIMEOUT_S:.0f} s",
                            "check the backend's driver installation")
    line = next((ln for ln in reversed(proc.stdout.splitlines()) if ln.startswith("{")), None)
    if proc.returncode != 0 or line is None:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1][:200]
        return Availability(False, f"probe crashed (exit {proc.returncode}: {tail})",
                            "check the backend's installation")
    return Availability(**json.loads(line))
