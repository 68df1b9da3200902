"""What a wheel installs is what the checkout runs.

pyproject.toml lists the import packages by hand (``harness.suites`` lives in configs/, which
``packages.find`` cannot map), so these tests fail when a package folder or a data file would be
left out of the wheel. ``.ci/package`` builds and installs the real wheel; these run in seconds.
Also: the import-time check that ``harness``, ``renderers`` and ``scenes`` are raybench's own.
"""
from __future__ import annotations

import base64
import fnmatch
import hashlib
import importlib.util
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

import harness

ROOT = Path(__file__).resolve().parents[1]


def _setuptools() -> dict:
    with open(ROOT / "pyproject.toml", "rb") as fh:
        return tomllib.load(fh)["tool"]["setuptools"]


def _folder(package: str) -> Path:
    dirs = _setuptools().get("package-dir", {})
    if package in dirs:
        return ROOT / dirs[package]
    return ROOT / package.replace(".", "/")


def test_every_package_folder_is_listed_in_pyproject():
    listed = set(_setuptools()["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for top in ("harness", "renderers", "scenes")
             for p in (ROOT / top).rglob("__init__.py")}
    assert not found - listed, f"pyproject.toml [tool.setuptools] packages lacks {sorted(found - listed)}"
    missing = sorted(p for p in listed if not _folder(p).is_dir())
    assert not missing, f"pyproject.toml lists packages without a folder: {missing}"


def test_every_data_file_is_shipped():
    cfg = _setuptools()
    data = cfg.get("package-data", {})
    unshipped = []
    for package in cfg["packages"]:
        folder = _folder(package)
        for f in folder.iterdir():
            if f.is_file() and f.suffix not in (".py", ".pyc") and \
                    not any(fnmatch.fnmatch(f.name, g) for g in data.get(package, [])):
                unshipped.append(str(f.relative_to(ROOT)))
    assert not unshipped, f"not matched by [tool.setuptools.package-data]: {unshipped}"


def test_bundled_suites_package_is_the_configs_folder():
    spec = importlib.util.find_spec("harness.suites")
    assert spec is not None, "harness.suites does not import: reinstall (pip install -e .)"
    assert Path(spec.origin).parent.name in ("configs", "suites")


# --------------------------------------------------------------------------- clash check


def test_this_install_passes_the_clash_check():
    assert harness.install_problem() is None


class _Dist:
    """A stand-in ``importlib.metadata.Distribution`` of a wheel installed into ``home``."""

    def __init__(self, home: Path, hashes: dict[str, str]):
        self.home, self.hashes = home, hashes

    def read_text(self, name):
        return None  # no direct_url.json: installed from an index or a wheel file

    def locate_file(self, path):
        return self.home / path

    @property
    def files(self):
        out = []
        for name, digest in self.hashes.items():
            p = metadata.PackagePath(name)
            p.hash = metadata.FileHash(f"sha256={digest}")
            out.append(p)
        return out


def _sha(data: bytes) -> str:
    return base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()


@pytest.fixture
def wheel_install(tmp_path, monkeypatch):
    """Three packages installed into tmp_path/site, with their RECORD hashes; returns a function
    placing one package elsewhere (``origin``) for find_spec."""
    site = tmp_path / "site"
    hashes, origins = {}, {}
    for name in harness.PACKAGES:
        init = site / name / "__init__.py"
        init.parent.mkdir(parents=True)
        init.write_text(f'"""{name}"""\n')
        hashes[f"{name}/__init__.py"] = _sha(init.read_bytes())
        origins[name] = init
    monkeypatch.setattr(metadata, "distribution", lambda name: _Dist(site, hashes))
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: importlib.machinery.ModuleSpec(name, None, origin=str(origins[name])))
    return site, origins


def test_clash_check_accepts_an_intact_wheel_install(wheel_install):
    assert harness.install_problem() is None


def test_clash_check_names_a_shadowing_package(wheel_install, tmp_path):
    site, origins = wheel_install
    other = tmp_path / "project" / "scenes" / "__init__.py"
    other.parent.mkdir(parents=True)
    other.write_text("")
    origins["scenes"] = other
    msg = harness.install_problem()
    assert msg.startswith(f"raybench: the package 'scenes' is imported from {other.parent.resolve()}, "
                          f"not from raybench's install in {site.resolve()}")
    assert "own virtual environment" in msg and "\n" not in msg


def test_clash_check_names_an_overwritten_package(wheel_install):
    site, origins = wheel_install
    origins["harness"].write_text("# another project's harness\n")
    msg = harness.install_problem()
    assert msg.startswith(f"raybench: {(site / 'harness' / '__init__.py').resolve()} is not the file raybench installed")
    assert "pip install --force-reinstall raybench" in msg and "\n" not in msg


def test_clash_check_accepts_raybench_s_own_checkout_beside_a_wheel_install(wheel_install, tmp_path):
    # ``python -m harness.cli`` inside the clone the wheel was built from imports the clone's three
    # packages: the same files as the installed ones, so they are raybench's, not a clash.
    site, origins = wheel_install
    for name in harness.PACKAGES:
        init = tmp_path / "clone" / name / "__init__.py"
        init.parent.mkdir(parents=True)
        init.write_bytes(origins[name].read_bytes())
        origins[name] = init
    assert harness.install_problem() is None
    origins["scenes"].write_text("# another project's scenes\n")
    assert "another project's 'scenes' package shadows it" in harness.install_problem()
