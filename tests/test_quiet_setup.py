"""``bash .ci/setup`` prints no setuptools warnings of raybench's own or its example plugin's making.

A build reads the license from pyproject.toml: the TOML-table form (``license = { text = ... }``)
is deprecated and makes setuptools print a screen of ``BuildBackendWarning`` on every build, so
both projects give an SPDX string, the file it names (``license-files``) and a setuptools new
enough to read them. Building the real packages here would need the package index; ``.ci/package``
builds raybench's wheel and fails on any warning.
"""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECTS = {"raybench": ROOT, "raybench-grid": ROOT / "examples" / "grid-plugin"}


def _pyproject(folder: Path) -> dict:
    with open(folder / "pyproject.toml", "rb") as fh:
        return tomllib.load(fh)


@pytest.mark.parametrize("name", sorted(PROJECTS))
def test_license_is_an_spdx_string_with_its_files(name):
    folder = PROJECTS[name]
    project = _pyproject(folder)["project"]
    assert isinstance(project.get("license"), str), (
        f"{folder / 'pyproject.toml'}: project.license is {project.get('license')!r}; give an SPDX "
        "string (license = \"MIT\") and license-files, not a TOML table")
    files = project.get("license-files") or []
    assert files, f"{folder / 'pyproject.toml'}: no project.license-files"
    for pattern in files:
        assert list(folder.glob(pattern)), f"{folder / 'pyproject.toml'}: license-files {pattern!r} matches nothing"


@pytest.mark.parametrize("name", sorted(PROJECTS))
def test_build_requires_a_setuptools_that_reads_spdx_licenses(name):
    requires = _pyproject(PROJECTS[name])["build-system"]["requires"]
    pins = [re.fullmatch(r"setuptools\s*>=\s*(\d+)(\.\d+)*", r.strip()) for r in requires]
    versions = [int(m.group(1)) for m in pins if m]
    assert versions and versions[0] >= 77, f"{name}: build-system.requires {requires} (SPDX licenses need setuptools>=77)"


def test_setup_ignores_only_the_editable_install_notice():
    """The one warning .ci/setup filters is setuptools' notice on an editable install, by its
    first words; a filter on a whole category would hide real warnings too."""
    setup = (ROOT / ".ci" / "setup").read_text()
    filters = re.findall(r'PYTHONWARNINGS="?([^"\s]+)', setup) + re.findall(r'editable_notice="([^"]+)"', setup)
    assert filters, ".ci/setup: no PYTHONWARNINGS filter found"
    for f in filters:
        if f.startswith("$"):
            continue
        action, message, *_ = f.split(":")
        assert action == "ignore" and message.startswith("Editable installation"), f
