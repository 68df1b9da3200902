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
