"""Module boundaries, checked by parsing every import with ``ast`` (nothing is imported).

The rules (docs/architecture.md gives the map they keep):

- ``scenes/`` imports no renderer and no harness module: files and generators in, the scene
  model out. Its user-error type is its own (``scenes.errors``; ``harness.errors`` re-exports
  it), and no two of its modules import each other.
- ``renderers/`` imports numpy, its backend, ``scenes``, ``harness.contract``,
  ``harness.errors`` and ``renderers._*`` helper modules — never another plugin module and
  never the runner, results, config, pipeline, metrics or CLI (renderers do not shade, time
  themselves or write files).
- ``harness/`` never imports ``renderers.*``: it reaches renderers only through the registry.
- Inside the harness, packages are stacked by stage and each imports only those below it
  (``HARNESS_ORDER``): the base (contract, registry, pipeline, errors, probe), then ``store``,
  ``analyze``, ``run``, ``publish``, and ``cli`` / ``api`` on top. ``run`` and ``publish`` sit
  side by side: a report is made from stored data and never imports the runner (asv's
  ``publish`` reads ``results``, never ``runner``). ``analyze.metrics`` is pure: it imports
  only the contract. ``testing`` (the conformance kit, shipped so third parties can check their
  plugins) imports the base and ``analyze`` only: it runs renderers, never the runner or a store.

- ``benchmarks/`` may import any stage but the CLI (its commands are run as commands).
- No module imports or uses another module's underscore names (``from m import _x``,
  ``m._x``): what a module shares is public. An underscore module (``renderers._lanes``) is a
  helper meant to be shared and may be imported.

Imports inside functions count too: a lazy import is still a dependency.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

RENDERER_ALLOWED_HARNESS = {"harness.contract", "harness.errors"}
BASE = {"errors", "contract", "registry", "pipeline", "probe"}
# stage -> the stages it may import (besides itself and the base). The base imports only the base.
HARNESS_ORDER = {
    "base": set(),
    "store": set(),
    "analyze": {"store"},
    "run": {"store", "analyze"},
    "publish": {"store", "analyze"},
    "testing": {"analyze"},
    "cli": {"store", "analyze", "run", "publish", "testing"},
    "api": {"store", "analyze", "run", "publish"},
    # the kept ``python -m harness.hardcases_report`` name: runs the suite through the CLI, then
    # tabulates the store
    "hardcases_report": {"store", "analyze", "run", "publish", "cli"},
}


def stage_of(module: str) -> str | None:
    """The stage of a dotted ``harness.*`` module name (``harness.run.cell`` -> ``run``)."""
    parts = module.split(".")
    if parts[0] != "harness" or len(parts) == 1:
        return None
    return "base" if parts[1] in BASE else parts[1]


def module_of(path: str) -> str:
    """The dotted module of a file path relative to the repository root."""
    parts = Path(path).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _from_target(node: ast.ImportFrom, package: str) -> str:
    """The absolute module a ``from ... import`` reads from (relative levels resolved)."""
    if not node.level:
        return node.module or ""
    base = package.split(".")
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(source: str, module: str) -> list[tuple[int, str]]:
    """(line, absolute module name) for every import in ``source`` of dotted ``module``."""
    out = []
    package = module.rsplit(".", 1)[0] if "." in module else ""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = _from_target(node, package)
            if not node.names or node.names[0].name == "*":
                out.append((node.lineno, target))
            else:
                # ``from harness import registry`` imports the module harness.registry, and
                # ``from harness.run import runner`` harness.run.runner: name the most specific one.
                out += [(node.lineno, f"{target}.{a.name}") for a in node.names]
    return out


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def violations_of(path: str, source: str) -> list[str]:
    """The layering violations of one file, as ``path:line imports X; <rule>`` strings.

    ``path`` is relative to the repository root (``harness/publish/report.py``)."""
    parts = Path(path).with_suffix("").parts
    module = module_of(path)
    layer, stem = parts[0], parts[-1]
    found = []
    for line, name in imports_of(source, module):
        why = None
        if layer == "scenes":
            if _under(name, "renderers"):
                why = "scenes/ knows no renderer"
            elif _under(name, "harness"):
                why = "scenes/ imports no harness module (its UserError is scenes.errors)"
        elif layer == "renderers":
            if _under(name, "harness") and name != "harness" and not any(_under(name, a) for a in RENDERER_ALLOWED_HARNESS):
                why = "a renderer imports only harness.contract and harness.errors from the harness"
            elif _under(name, "renderers") and name != "renderers":
                sub = name.split(".")[1]
                if not sub.startswith("_"):
                    why = "a renderer imports only renderers._* helper modules, not another plugin"
        elif layer == "harness":
            own, other = stage_of(module), stage_of(name)
            if _under(name, "renderers"):
                why = "the harness reaches renderers only through the registry"
            elif module == "harness.analyze.metrics" and other is not None and not _under(name, "harness.contract"):
                why = "metrics are pure functions and import only the contract"
            elif other is not None and other != own and other != "base" \
                    and other not in HARNESS_ORDER.get(own, set()):
                why = (f"harness.{own} imports only " +
                       ", ".join(sorted(HARNESS_ORDER.get(own, set()) | {"the base"})) + " (package order)")
        elif layer == "benchmarks":
            if _under(name, "harness.cli"):
                why = "a benchmark reaches raybench's commands as commands (subprocess), never the CLI's modules"
        if why:
            found.append(f"{path}:{line} imports {name}; {why}")
    return found + private_uses(path, source)


FIRST_PARTY = ("harness", "renderers", "scenes", "benchmarks")


def _is_module(name: str) -> bool:
    """Whether dotted ``name`` is a first-party module or package (a file under ROOT)."""
    p = ROOT.joinpath(*name.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def private_uses(path: str, source: str) -> list[str]:
    """Uses of another first-party module's underscore names: ``from m import _x`` and
    ``m._x`` where ``m`` names an imported module. An underscore *module* (``renderers._lanes``,
    a helper shared on purpose) may be imported; its own underscore names may not."""
    module = module_of(path)
    package = module.rsplit(".", 1)[0] if "." in module else ""
    tree = ast.parse(source)
    bound: dict[str, str] = {}  # local name -> the first-party module it names
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            target = _from_target(node, package)
            if target.split(".")[0] not in FIRST_PARTY:
                continue
            for a in node.names:
                full = f"{target}.{a.name}"
                if _is_module(full):
                    bound[a.asname or a.name] = full
                elif _private(a.name) and target != module:
                    out.append(f"{path}:{node.lineno} imports {full}; another module's underscore name")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in FIRST_PARTY:
                    # ``import a.b as m`` binds m to a.b; ``import a.b`` binds a
                    top = a.name.split(".")[0]
                    bound[a.asname or top] = a.name if a.asname else top
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and bound.get(node.value.id) and _private(node.attr)):
            owner = bound[node.value.id]
            if owner != module and not _is_module(f"{owner}.{node.attr}"):
                out.append(f"{path}:{node.lineno} uses {owner}.{node.attr}; another module's underscore name")
    return out


def _files() -> list[str]:
    return [f.relative_to(ROOT).as_posix() for layer in ("harness", "renderers", "scenes", "benchmarks")
            for f in sorted((ROOT / layer).rglob("*.py"))]


@pytest.mark.parametrize("path", _files())
def test_module_respects_layer_boundaries(path):
    bad = violations_of(path, (ROOT / path).read_text(encoding="utf-8"))
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("path, source, expected", [
    ("harness/publish/report.py", "import numpy\nfrom renderers import kd_cpu\n",
     "harness/publish/report.py:2 imports renderers.kd_cpu; the harness reaches renderers only through the registry"),
    ("harness/publish/report.py", "def f():\n    from harness.run import runner\n",
     "harness/publish/report.py:2 imports harness.run.runner; harness.publish imports only analyze, store, the base"),
    ("harness/analyze/gate.py", "from harness.run import cell\n",
     "harness/analyze/gate.py:1 imports harness.run.cell; harness.analyze imports only store, the base"),
    ("harness/testing/checks.py", "from harness.run import runner\n",
     "harness/testing/checks.py:1 imports harness.run.runner; harness.testing imports only analyze, the base"),
    ("harness/testing/broken.py", "from renderers.oracle import Oracle\n",
     "harness/testing/broken.py:1 imports renderers.oracle.Oracle; the harness reaches renderers only through the registry"),
    ("harness/store/results.py", "from harness.analyze import metrics\n",
     "harness/store/results.py:1 imports harness.analyze.metrics; harness.store imports only the base"),
    ("harness/pipeline.py", "from harness.store import results\n",
     "harness/pipeline.py:1 imports harness.store.results; harness.base imports only the base"),
    ("harness/analyze/metrics.py", "from harness.store.results import load\n",
     "harness/analyze/metrics.py:1 imports harness.store.results.load; metrics are pure functions"),
    ("renderers/kd_cpu.py", "from harness import pipeline\n",
     "renderers/kd_cpu.py:1 imports harness.pipeline; a renderer imports only harness.contract"),
    ("renderers/opencl_kd.py", "from .opencl import pack\n",
     "renderers/opencl_kd.py:1 imports renderers.opencl.pack; a renderer imports only renderers._* helper modules"),
    ("scenes/library.py", "import renderers.oracle\n",
     "scenes/library.py:1 imports renderers.oracle; scenes/ knows no renderer"),
    ("scenes/loaders.py", "from harness.registry import load\n",
     "scenes/loaders.py:1 imports harness.registry.load; scenes/ imports no harness module"),
    ("scenes/nff.py", "from harness.errors import UserError\n",
     "scenes/nff.py:1 imports harness.errors.UserError; scenes/ imports no harness module"),
    # an arrow the layers allow (run imports run), through another module's underscore name
    ("harness/run/dask_executor.py", "from harness.run import runner\nrunner._run_group()\n",
     "harness/run/dask_executor.py:2 uses harness.run.runner._run_group; another module's underscore name"),
    ("harness/publish/report.py", "from harness.publish.tables import _order_scenes\n",
     "harness/publish/report.py:1 imports harness.publish.tables._order_scenes; another module's underscore name"),
    ("benchmarks/gate_false_alarms.py", "from harness.cli.gate import paired_gate\n",
     "benchmarks/gate_false_alarms.py:1 imports harness.cli.gate.paired_gate; a benchmark reaches"),
    ("benchmarks/bench_kd.py", "from renderers.mitsuba import _import_mitsuba\n",
     "benchmarks/bench_kd.py:1 imports renderers.mitsuba._import_mitsuba; another module's underscore name"),
])
def test_layering_reports_a_violation_with_file_and_line(path, source, expected):
    found = violations_of(path, source)
    assert len(found) == 1 and found[0].startswith(expected), found


@pytest.mark.parametrize("path, source", [
    ("renderers/kd_cpu.py", "from harness.contract import Hits\nfrom renderers._kdtree import build_kdtree\n"
                            "from scenes.model import Scene\nimport numba\n"),
    ("scenes/loaders.py", "from scenes.errors import UserError\nfrom scenes import defaults\n"),
    ("harness/publish/report.py", "from harness.store import results\nfrom harness.publish import charts\n"),
    ("harness/run/runner.py", "from harness import registry\nfrom harness.store import results\n"),
    ("harness/cli/run.py", "from harness.run import runner\nfrom harness.publish import report\n"),
    ("harness/testing/checks.py", "from harness import registry, pipeline\nfrom harness.analyze import metrics\n"),
    ("harness/cli/check.py", "from harness.testing import suite\n"),
    ("renderers/mitsuba.py", "from renderers import _llvm\n_llvm.find_libllvm()\n"),
    ("harness/run/cell.py", "import os\nos._exit(0)\n"),
    ("harness/run/runner.py", "def _mine():\n    pass\n_mine()\n"),
])
def test_layering_allows_the_documented_imports(path, source):
    assert violations_of(path, source) == []


def _scenes_imports() -> dict[str, set[str]]:
    """scenes module -> the scenes modules it imports (``scenes.x`` names, lazy imports too)."""
    out = {}
    for f in sorted((ROOT / "scenes").glob("*.py")):
        mod = "scenes" if f.stem == "__init__" else f"scenes.{f.stem}"
        names = {name for _, name in imports_of(f.read_text(encoding="utf-8"), mod)}
        out[mod] = {".".join(n.split(".")[:2]) for n in names if _under(n, "scenes") and n != "scenes"}
    return out


def test_no_two_scenes_modules_import_each_other():
    deps = _scenes_imports()
    mutual = sorted({tuple(sorted((a, b))) for a, bs in deps.items() for b in bs
                     if b in deps and a in deps[b] and a != b})
    assert not mutual, f"scenes modules that import each other: {mutual}"
