"""Every benchmark script says, in its docstring, why it is a script and not a suite: figures a
suite can express come from ``raybench run`` → store → ``raybench report``, never a script."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"


@pytest.mark.parametrize("path", sorted(BENCH.glob("*.py")), ids=lambda p: p.name)
def test_script_says_why_it_is_not_a_suite(path):
    doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
    assert "Why a script, not a suite:" in doc, f"{path.name}: add a 'Why a script, not a suite: ...' line"
