"""Every renderer module has exactly one entry point, and every entry point names a renderer.

A renderer is a plugin only through ``[project.entry-points."raybench.renderers"]`` in
pyproject.toml (STYLE.md "What a new renderer touches"). A module in ``renderers/`` that defines a
``Renderer`` subclass but has no entry point is invisible to the suite, the runner and the
report; an entry point whose module or class does not exist breaks ``raybench renderers``.
Modules are read with ``ast`` rather than imported: importing a backend can abort the process
(Mitsuba on an old libLLVM), which is the registry's subprocess probe's business, not this test's.
Helper modules start with an underscore and are not plugins.
"""
from __future__ import annotations

import ast
import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GROUP = "raybench.renderers"


def entry_points() -> dict[str, str]:
    with open(ROOT / "pyproject.toml", "rb") as fh:
        return dict(tomllib.load(fh)["project"]["entry-points"][GROUP])


def renderer_classes() -> dict[str, set[str]]:
    """module name -> names of the Renderer subclasses it defines (inheritance followed across
    renderers/*.py by class name, so ``OpenCL(OpenCLRenderer)`` counts)."""
    bases: dict[tuple[str, str], list[str]] = {}
    for f in sorted((ROOT / "renderers").glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef):
                names = [b.attr if isinstance(b, ast.Attribute) else getattr(b, "id", "") for b in node.bases]
                bases[(f"renderers.{f.stem}", node.name)] = names
    renderer_names = {"Renderer"}
    changed = True
    while changed:
        changed = False
        for (_, cls), bs in bases.items():
            if cls not in renderer_names and any(b in renderer_names for b in bs):
                renderer_names.add(cls)
                changed = True
    out: dict[str, set[str]] = {}
    for (mod, cls), bs in bases.items():
        if any(b in renderer_names for b in bs):
            out.setdefault(mod, set()).add(cls)
    return out


def test_every_renderer_module_has_exactly_one_entry_point():
    eps = entry_points()
    per_module: dict[str, list[str]] = {}
    for name, target in eps.items():
        per_module.setdefault(target.partition(":")[0], []).append(name)
    problems = []
    for mod in sorted(renderer_classes()):
        if mod.split(".")[1].startswith("_"):
            continue
        names = per_module.get(mod, [])
        if len(names) != 1:
            problems.append(f"renderers/{mod.split('.')[1]}.py defines a Renderer but has {len(names)} entry points "
                            f"({', '.join(names) or 'none'}); add exactly one line under "
                            f"[project.entry-points.\"{GROUP}\"] in pyproject.toml.")
    assert not problems, "\n".join(problems)


def test_every_entry_point_names_a_renderer_class_that_exists():
    classes = renderer_classes()
    problems = []
    for name, target in entry_points().items():
        mod, _, cls = target.partition(":")
        path = ROOT / Path(*mod.split("."))
        if not path.with_suffix(".py").exists():
            problems.append(f"pyproject.toml: entry point {name} = {target}: {path.with_suffix('.py').relative_to(ROOT)} "
                            "does not exist. Add the module or remove the entry point.")
        elif cls not in classes.get(mod, set()):
            problems.append(f"pyproject.toml: entry point {name} = {target}: {mod} defines no Renderer subclass "
                            f"{cls!r} (it defines: {', '.join(sorted(classes.get(mod, ()))) or 'none'}).")
    assert not problems, "\n".join(problems)


def test_entry_point_names_are_kebab_case_of_the_module():
    bad = []
    for name, target in entry_points().items():
        mod = target.partition(":")[0]
        if not re.fullmatch(r"[a-z0-9]+(-[a-z0-9]+)*", name) or mod != "renderers." + name.replace("-", "_"):
            bad.append(f"{name} = {target}: expected the kebab-case name of renderers.<snake_case module>")
    assert not bad, "\n".join(bad)


def test_plugin_modules_do_not_start_with_an_underscore():
    helpers = [t for t in entry_points().values() if t.partition(":")[0].split(".")[-1].startswith("_")]
    assert not helpers, f"entry points into helper modules: {helpers}"
