"""No block of code repeated in ``renderers/`` or ``harness/``: pylint's duplicate-code check
(R0801) with the minimum stated in ``pyproject.toml`` (``[tool.pylint.similarities]
min-similarity-lines``: as in pylint, a block with more code lines than that is reported), run by
the test suite so that a copy fails CI.

pylint's own run (``pylint --disable=all --enable=duplicate-code renderers harness``, which reads
the same table) compares files pairwise and reads Python only, so it misses the copies this
project has had: a packet loop repeated inside one module, and a helper repeated in two OpenCL
kernels. Here pylint's matcher (``pylint.checkers.symilar.Symilar``) gets smaller units instead
of files: every Python function, method or class body (from ``ast``; the module's remaining
lines are one more unit) and every top-level OpenCL function or block of macros, so a block
repeated in two functions of one file is found as one repeated across files is. Lines are
compared as R0801 compares them with ``ignore-comments``, ``ignore-docstrings``,
``ignore-imports`` and ``ignore-signatures``: code only, stripped of indentation; a closing
bracket alone is not a line of code.

What is not flagged, and why: a minimum well above a few lines keeps the shared shapes of
unrelated code (a slab test's six plane distances, a return of six results) from reading as
copies, while a repeated loop, kernel skeleton or helper body is longer than that. One file is
compared with itself only, ``INDEPENDENT``: the reference the renderers are checked against keeps
its own code on purpose. A copy already in the tree when this check came is named in
``KNOWN_COPIES`` with where it should go, and its entry must go when it does.
"""
from __future__ import annotations

import ast
import contextlib
import io
import re
import tomllib
from pathlib import Path

from pylint.checkers import symilar  # a test extra (pyproject.toml), installed by .ci/setup --test

ROOT = Path(__file__).resolve().parents[1]
ROOTS = ("renderers", "harness")
# a copy already in the tree, by the places that hold it ("file (unit)"), -> where it should go.
# Listed so the check can run in CI meanwhile; each entry fails once the copy is gone, so the
# list only shrinks.
KNOWN_COPIES = {
    frozenset({"harness/run/dask_executor.py (_run)", "harness/run/runner.py (_run)"}):
        "the run record's closing (status on interrupt or failure, the SIGTERM handler restored, the "
        "record written) repeated in the Dask executor: one helper of harness.run for both executors",
}
# file -> why a block it shares with another file is not a copy to remove
INDEPENDENT = {
    "renderers/oracle.py": "the float64 reference every renderer is checked against writes its own watertight "
                           "test: sharing the renderers' helpers would let one bug be in both the answer and "
                           "the reference it is checked against",
}


def minimum_lines() -> int:
    """``min-similarity-lines`` of ``[tool.pylint.similarities]`` in pyproject.toml."""
    table = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pylint"]["similarities"]
    return int(table["min-similarity-lines"])


def _python_units(path: Path, text: str) -> list[tuple[str, list[str]]]:
    """(name, lines) per function, method or class body of a Python file, plus one unit for the
    module's other lines. Each unit's lines are the whole file's, every line outside the unit
    blanked, so line numbers stay those of the file; a line belongs to the innermost definition
    around it. The lines are R0801's stripped lines (comments, docstrings, imports and
    signatures removed)."""
    lines = text.splitlines(keepends=True)
    owner = ["<module>"] * (len(lines) + 1)  # 1-based: the unit of each line

    def visit(node, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = f"{prefix}{child.name}"
                first = min([child.lineno] + [d.lineno for d in child.decorator_list])
                for i in range(first, child.end_lineno + 1):
                    owner[i] = name
                visit(child, name + ".")
            else:
                visit(child, prefix)

    visit(ast.parse(text, str(path)), "")
    kept = symilar.stripped_lines(lines, True, True, True, True)
    units: dict[str, list[str]] = {}
    for spec in kept:
        lineno = spec.line_number + 1
        unit = units.setdefault(owner[lineno], ["\n"] * len(lines))
        unit[lineno - 1] = spec.text + "\n"
    return sorted(units.items())


_CL_COMMENT = re.compile(r"//[^\n]*|/\*.*?\*/", re.S)


def _opencl_units(path: Path, text: str) -> list[tuple[str, list[str]]]:
    """(name, lines) per top-level OpenCL function (with the declarations before it) and for
    the macros and declarations after the last one; comments removed, numbering kept as in
    ``_python_units``."""
    stripped = _CL_COMMENT.sub(lambda m: "\n" * m.group(0).count("\n"), text).splitlines()
    units: list[tuple[str, list[str]]] = []
    current = ["\n"] * len(stripped)
    name = None
    depth = 0
    for i, line in enumerate(stripped):
        current[i] = line.strip() + "\n"
        if depth == 0 and name is None and (m := re.search(r"(\w+)\s*\(", line)) and not line.startswith("#"):
            name = m.group(1)  # the first call-like name at file level: the function's
        depth += line.count("{") - line.count("}")
        if depth == 0 and line.strip() == "}":  # a function's closing brace ends its unit
            units.append((name or f"line {i + 1}", current))
            current = ["\n"] * len(stripped)
            name = None
    units.append(("<file>", current))
    return units


def repeated_blocks(paths, min_lines: int, root: Path = ROOT, independent=()) -> list[str]:
    """One line per repeated block, ``N lines: file:[a:b] (unit) = file:[c:d] (unit)``, for
    blocks of more than ``min_lines`` code lines repeated between any two units of ``paths``
    (named relative to ``root``); a file of ``independent`` is compared with itself only."""
    sim = symilar.Symilar(min_lines=min_lines)  # lines arrive stripped: no ignore_* needed
    for path in paths:
        text = path.read_text()
        rel = path.relative_to(root).as_posix()
        units = _opencl_units(path, text) if path.suffix == ".cl" else _python_units(path, text)
        for name, lines in units:
            sim.append_stream(f"{rel}|{name}", io.StringIO("".join(lines)))
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        sim.run()
    found, block = [], None
    for line in out.getvalue().splitlines():
        if m := re.match(r"(\d+) similar lines in \d+ files", line):
            block = [m.group(1)]
            found.append(block)
        elif m := re.match(r"==(.+?)\|(.+):\[(\d+):(\d+)\]$", line):
            block.append((m.group(1), f"{m.group(1)}:[{int(m.group(3)) + 1}:{m.group(4)}] ({m.group(2)})"))
    out = []
    for n, *members in found:
        # an independent file's copies count among its own units only
        groups = [[m for m in members if m[0] not in independent]]
        groups += [[m for m in members if m[0] == f] for f in sorted({f for f, _ in members} & set(independent))]
        for group in groups:
            if len(group) > 1:
                out.append(f"{n} lines: " + " = ".join(where for _, where in sorted(group, key=_position)))
    return out


def _position(member) -> tuple:
    """(file, first line) of a ``repeated_blocks`` member, to list a block's places in order."""
    file, where = member
    return file, int(re.search(r":\[(\d+):", where).group(1))


def _sources() -> list[Path]:
    return sorted(p for d in ROOTS for p in (ROOT / d).rglob("*") if p.suffix in (".py", ".cl"))


def places(block: str) -> frozenset:
    """The "file (unit)" places of a ``repeated_blocks`` line."""
    return frozenset(f"{f} ({u})" for f, u in re.findall(r"(\S+):\[\d+:\d+\] \(([^)]*)\)", block))


def test_no_block_of_code_is_repeated_in_renderers_or_harness():
    n = minimum_lines()
    found = [b for b in repeated_blocks(_sources(), n, independent=INDEPENDENT) if places(b) not in KNOWN_COPIES]
    assert not found, (f"{len(found)} blocks of more than {n} code lines repeated (pyproject.toml "
                       f"[tool.pylint.similarities]); move each into one shared function:\n" + "\n".join(found))


def test_each_known_copy_is_still_there():
    """An entry of KNOWN_COPIES whose copy has been folded away is removed with it."""
    found = {places(b) for b in repeated_blocks(_sources(), minimum_lines(), independent=INDEPENDENT)}
    gone = [sorted(k) for k in KNOWN_COPIES if k not in found]
    assert not gone, f"no longer repeated, remove from KNOWN_COPIES: {gone}"


_COPY = '''
def first(L, k):
    a = L[0] + k
    b = a * 2
    c = b - a
    d = c * c
    e = d + b
    f = e - c
    g = f * a
    h = g + d
    return h


class Packet:
    def second(self, L, k):
        """Another docstring."""
        a = L[0] + k  # a comment that differs
        b = a * 2
        c = b - a
        d = c * c
        e = d + b
        f = e - c
        g = f * a
        h = g + d
        return -h
'''


def test_a_block_repeated_inside_one_module_is_found(tmp_path):
    """pylint's file-by-file run would pass this module; the unit split finds the copy between a
    function and a method of the same file, whatever the comments, docstrings and indentation."""
    (tmp_path / "mod.py").write_text(_COPY)
    found = repeated_blocks([tmp_path / "mod.py"], 7, tmp_path)
    assert found == ["8 lines: mod.py:[3:10] (first) = mod.py:[17:24] (Packet.second)"], found
    assert repeated_blocks([tmp_path / "mod.py"], 8, tmp_path) == []


_CL = '''
// a helper
inline float lane(float a, float b) {
    float c = a + b;
    float d = c * a;   /* a comment */
    float e = d - b;
    return e * c;
}

inline float other(float a, float b) {
    // the same body, other comments
    float c = a + b;
    float d = c * a;
    float e = d - b;
    return e * c;
}
'''


def test_a_helper_repeated_in_an_opencl_file_is_found(tmp_path):
    (tmp_path / "k.cl").write_text(_CL)
    found = repeated_blocks([tmp_path / "k.cl"], 3, tmp_path)
    assert found == ["5 lines: k.cl:[4:8] (lane) = k.cl:[12:16] (other)"], found


def test_an_independent_file_is_compared_with_itself_only(tmp_path):
    (tmp_path / "mod.py").write_text(_COPY)
    (tmp_path / "ref.py").write_text(_COPY.replace("Packet", "Reference"))
    paths = [tmp_path / "mod.py", tmp_path / "ref.py"]
    found = repeated_blocks(paths, 7, tmp_path, independent={"ref.py"})
    # mod.py's own copy is found, and so is ref.py's; what the two files share is left out
    assert found == ["8 lines: mod.py:[3:10] (first) = mod.py:[17:24] (Packet.second)",
                     "8 lines: ref.py:[3:10] (first) = ref.py:[17:24] (Reference.second)"], found
