"""Renderer registry: finds plugins only through the ``raybench.renderers`` entry-point group.

The harness never imports ``renderers.*`` directly, so adding a renderer touches only
``renderers/`` and one entry-point line. Availability probes run in a subprocess
(``python -m harness.probe NAME``) because a failing backend can abort the process: Mitsuba's
LLVM variant on the system's libLLVM 15 dies with "Cannot select fminimum", and some OpenCL
drivers segfault on enumeration. A probe that crashes or hangs reports "unavailable".

A plugin is imported into raybench's own process only after its probe's child imported it:
``load_probed`` (used by suite validation, the runner, ``raybench renderers -v``) returns None for
a plugin whose import raised, called ``sys.exit`` or crashed the child, so such a plugin makes
its own renderer unavailable, with the reason, and cannot end or silence the run that asked
for it. The child says ``{"imported": true}`` before it runs the class's ``probe``, so a
backend that aborts inside ``probe`` (after a clean import) is told apart from an import that
does. A target that is not a ``Renderer`` subclass is the plugin's fault and says so, naming the
package that registers it.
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


def provider(name: str) -> str:
    """The distribution that registers ``name`` ("raybench" for the bundled renderers; "" when
    it was added at run time by ``register_extra`` or is unknown)."""
    ep = entry_point_table().get(name)
    dist = getattr(ep, "dist", None)
    return str(getattr(dist, "name", "") or "")


def _plugin_fix(name: str) -> str:
    """Who to blame for a renderer that does not import: raybench's install for its own, the
    plugin's package for anyone else's."""
    dist = provider(name)
    if dist.lower() == "raybench":
        return ("reinstall raybench with its dependencies (pip install raybench; in a checkout: "
                "bash .ci/setup)")
    target = entry_point_table()[name].value if name in entry_point_table() else "?"
    who = f"the package {dist}" if dist else "the plugin"
    return f"fix or uninstall {who} that registers {name} = {target} (not a raybench problem)"


def load(name: str, where: str = "") -> type[Renderer]:
    """The renderer class registered as ``name``; UserError listing the known names if none, and
    UserError naming the plugin when its target is not a ``Renderer`` subclass."""
    eps = entry_point_table()
    if name not in eps:
        raise UserError(unknown_message(name, where))
    cls = eps[name].load()
    if not (isinstance(cls, type) and issubclass(cls, Renderer)):
        prefix = f"{where}: " if where else ""
        raise NotARenderer(f"{prefix}{_not_a_renderer(name, cls)}: {_plugin_fix(name)}.")
    return cls


class NotARenderer(UserError):
    """A registered entry point whose target is not a ``Renderer`` subclass (the plugin's fault)."""


def _not_a_renderer(name: str, obj) -> str:
    what = obj.__name__ if isinstance(obj, type) else type(obj).__name__
    return (f"entry point {name} = {entry_point_table()[name].value} is {what}, not a harness.contract.Renderer "
            "subclass")


def create(name: str, params: dict | None = None) -> Renderer:
    """Instantiate renderer ``name`` with validated ``params``."""
    return load(name)(**(params or {}))


def probe_in_process(name: str, on_imported=None) -> Availability:
    """Run the renderer's probe here (may abort the process: prefer ``probe``).

    on_imported : called once the class has imported, before its ``probe`` runs (the probe's
    child prints ``{"imported": true}`` there)."""
    if name not in entry_point_table():
        raise UserError(unknown_message(name))
    try:
        cls = load(name)
    except NotARenderer:  # registered, but not a Renderer: the plugin's fault, said as such
        return Availability(False, f"not a renderer ({_not_a_renderer(name, entry_point_table()[name].load())})",
                            _plugin_fix(name))
    except BaseException as exc:  # noqa: BLE001 - sys.exit() at import is an import failure too
        what = "import exited" if isinstance(exc, SystemExit) else "import failed"
        return Availability(False, f"{what} ({type(exc).__name__}: {' '.join(str(exc).split())[:300]})",
                            _plugin_fix(name))
    if on_imported is not None:
        on_imported()
    try:
        return cls.probe()
    except BaseException as exc:  # noqa: BLE001
        return Availability(False, f"probe raised {type(exc).__name__}: {exc}", "see the renderer's docs")


# name -> whether the probe's child imported the class (set by ``probe``). A name probed by
# a stand-in for ``probe`` (tests) is absent and treated as importable.
_IMPORTED: dict[str, bool] = {}


def _signal_name(returncode: int) -> str:
    import signal

    try:
        return f"killed by {signal.Signals(-returncode).name}"
    except ValueError:
        return f"killed by signal {-returncode}"


def _answers(stdout: str) -> tuple[dict | None, bool]:
    """(the last availability object, whether the child said it imported) from its stdout; a
    plugin that prints JSON-looking lines of its own cannot be mistaken for either."""
    avail, imported = None, False
    for line in stdout.splitlines():
        if not line.startswith("{"):
            continue
        try:
            obj = json.loads(line)
        except ValueError:
            continue
        if not isinstance(obj, dict):
            continue
        if obj == {"imported": True}:
            imported = True
        elif set(obj) == {"available", "reason", "fix", "detail"} and isinstance(obj["available"], bool):
            avail = obj
    return avail, imported


@functools.lru_cache(maxsize=None)
def probe(name: str) -> Availability:
    """Availability of ``name``, checked in a subprocess so a backend abort cannot kill us."""
    if name not in entry_point_table():
        raise UserError(unknown_message(name))
    try:
        proc = subprocess.run([sys.executable, "-m", "harness.probe", name], capture_output=True,
                              text=True, timeout=PROBE_TIMEOUT_S, env=os.environ.copy())
    except subprocess.TimeoutExpired as exc:
        _IMPORTED[name] = '{"imported": true}' in (exc.stdout or b"").decode(errors="replace")
        return Availability(False, f"probe hung for more than {PROBE_TIMEOUT_S:.0f} s",
                            "check the backend's driver installation")
    answer, imported = _answers(proc.stdout)
    _IMPORTED[name] = imported
    if proc.returncode != 0 or answer is None:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1][:200]
        how = _signal_name(proc.returncode) if proc.returncode < 0 else f"exit {proc.returncode}"
        if imported:
            return Availability(False, f"probe crashed ({how}: {tail})", "check the backend's installation")
        return Availability(False, f"probe crashed while importing the plugin ({how}: {tail})",
                            _plugin_fix(name))
    return Availability(**answer)


def load_probed(name: str, where: str = "") -> type[Renderer] | None:
    """The class of ``name``, imported here only once ``probe``'s child has imported it; None when
    that import raised, exited or crashed (``probe(name)`` then says why). UserError for an
    unknown name, as ``load``."""
    if name not in entry_point_table():
        raise UserError(unknown_message(name, where))
    probe(name)
    if not _IMPORTED.get(name, True):
        return None
    try:
        return load(name, where)
    except UserError:
        raise
    except Exception:  # imported in the child but not here (a different environment): unavailable
        return None
