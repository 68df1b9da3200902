"""The example third-party plugin (``examples/grid-plugin``) as an installed package: listed by
``raybench renderers``, conformant by ``raybench check grid``, and runnable in a suite.

``.ci/run`` installs it after setup (``pip install --no-deps -e examples/grid-plugin``). Under CI
(``CI=true``) a missing plugin fails; elsewhere it is a skip naming the install command. Marked
``plugin``: ``pytest -m plugin`` runs just these (about a minute, most of it numba compiling).
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from harness import registry

ROOT = Path(__file__).resolve().parents[1]
INSTALL = f"{sys.executable} -m pip install --no-deps -e {ROOT / 'examples' / 'grid-plugin'}"
pytestmark = pytest.mark.plugin


@pytest.fixture(scope="module", autouse=True)
def installed():
    registry.entry_point_table.cache_clear()
    if "grid" not in registry.names():
        why = f"the example plugin is not installed ({INSTALL})"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true but {why}; .ci/run installs it after setup.", pytrace=False)
        pytest.skip(why)


def _raybench(*args, cwd=ROOT, timeout=600) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("raybench")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def test_grid_plugin_is_listed_from_its_own_package():
    proc = _raybench("renderers")
    assert proc.returncode == 0, proc.stderr
    row = next((ln for ln in proc.stdout.splitlines() if "│ grid " in ln), None)
    assert row is not None and "available" in row and "raybench_grid.grid:UniformGrid" in row, proc.stdout


@pytest.mark.parametrize("params", [None, '{density: 0.5, max_cells: 8}'])
def test_grid_plugin_passes_raybench_check(params):
    proc = _raybench("check", "grid", *(["--params", params] if params else []))
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    summary = proc.stdout.strip().splitlines()[-1]
    assert summary.startswith("grid(") and " pass" in summary and "fail" not in summary, summary


def test_grid_plugin_runs_in_a_tiny_suite(tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump({
        "suite": "grid-tiny", "repeats": 1, "warmup": 0, "timeout_s": 300, "reference": "oracle",
        "scenes": [{"name": "cornell", "generator": "cornell"}],
        "rays": {"primary": {"width": 32, "height": 32}, "shadow": True},
        "renderers": [{"name": "oracle"}, {"name": "grid", "params": {"density": [1.0, 4.0]}}],
    }))
    store = tmp_path / "store"
    proc = _raybench("run", str(config), "-o", str(store), "-q", "--strict", cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    from harness.store import results

    cells = results.load(store)
    grid = cells[cells["renderer"] == "grid"]
    assert len(grid) == 2 and set(grid["status"]) == {"ok"}, cells[["renderer", "status", "error"]]
    assert (grid["hit_mismatch"] == 0).all(), grid[["params", "hit_mismatch"]]


def _pytest(*args, cwd) -> subprocess.CompletedProcess:
    """pytest in a child, one process, without the checkout's pyproject options (``cwd`` is
    outside the checkout or the plugin's own folder). This checkout first on the path, so the
    child tests this tree's kit wherever the installed raybench points."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-p", "no:xdist", *args],
                          capture_output=True, text=True, cwd=cwd, timeout=600,
                          env=dict(os.environ, PYTHONPATH=path))


def test_grid_plugin_tests_are_one_item_per_check():
    """The plugin's conformance test is parametrised by ``parametrize_with_checks``: one item per
    check variant and parameter set, named after both, so a plugin author sees which rule broke."""
    from harness.testing import checks

    plugin = ROOT / "examples" / "grid-plugin"
    proc = _pytest("--collect-only", "-q", "tests", cwd=plugin)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    items = [ln for ln in proc.stdout.splitlines() if "::test_uniform_grid_passes_the_raybench_conformance_suite[" in ln]
    ids = {ln.split("[", 1)[1].rstrip("]") for ln in items}
    want = {f"{label}-{checks.check_id(c)}" for label in ("grid", "grid(density=0.5, max_cells=8)")
            for c in checks.all_checks()}
    assert len(items) == len(want) and ids == want, sorted(ids ^ want)


_PLANTED = '''
from harness.testing import parametrize_with_checks
from raybench_grid import UniformGrid


class NegativeCounters(UniformGrid):
    """The grid with one planted bug: its node counts come out negative."""

    name = "grid-negative-counters"

    def intersect(self, rays, counters=False):
        hits = super().intersect(rays, counters)
        if counters:
            hits.nodes[:] = -1
        return hits


@parametrize_with_checks(NegativeCounters)
def test_planted(renderer, check):
    check(renderer)
'''


def test_a_planted_broken_rule_is_one_failing_item_naming_it(tmp_path):
    """The grid with negative node counts breaks one rule only: of its items exactly one fails,
    ``check_counters_shape``, and its message names the rule; every other check passes or skips."""
    import xml.etree.ElementTree as ET

    (tmp_path / "test_planted.py").write_text(_PLANTED)
    report = tmp_path / "report.xml"
    proc = _pytest("-q", f"--junitxml={report}", "test_planted.py", cwd=tmp_path)
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-2000:]
    cases = ET.parse(report).getroot().iter("testcase")
    failed = {c.get("name"): c.find("failure").get("message") for c in cases if c.find("failure") is not None}
    assert list(failed) == ["test_planted[grid-negative-counters-check_counters_shape]"], failed
    message = next(iter(failed.values()))
    assert "Hits.nodes is negative" in message and "[counters.negative]" in message, message
