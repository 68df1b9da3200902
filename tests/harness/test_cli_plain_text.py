"""``raybench --help`` and ``raybench renderers -v`` show their docstring-made text as plain text:
reStructuredText's quoting (double backquotes, roles) is for Sphinx, a terminal prints it literally."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from harness import cli


@pytest.mark.parametrize("rst, plain", [
    ("The ``raybench`` command line.", "The raybench command line."),
    ("see :func:`harness.registry.probe` and :mod:`scenes`", "see harness.registry.probe and scenes"),
    ("a `default role` and a link `pbrt`_", "a default role and a link pbrt"),
    ("``a`` and ``b c``", "a and b c"),
    ("it's `` not a pair", "it's `` not a pair"),
    ("no markup", "no markup"),
])
def test_plain_text_drops_rst_quoting(rst, plain):
    assert cli.plain_text(rst) == plain


def _raybench(*argv) -> str:
    env = dict(os.environ, COLUMNS="200")
    proc = subprocess.run([sys.executable, "-m", "harness.cli", *argv], capture_output=True, text=True,
                          env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_help_has_no_rst_quoting():
    out = _raybench("--help")
    assert "raybench command line" in out and "``" not in out


def test_renderers_verbose_has_no_rst_quoting():
    out = _raybench("renderers", "-v")
    assert "oracle" in out and "`" not in out, [line for line in out.splitlines() if "`" in line][:3]
