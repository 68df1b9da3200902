"""The HTML report in a real browser: headless Chromium loads index.html from the file system,
runs the report's own check script (every <img> complete with naturalWidth > 0) and the dumped
DOM must carry its verdict and the tables. Skipped, with the reason, where Chromium is absent —
except under CI (``CI=true``, which ``.ci/run`` exports), where ``.ci/setup --test`` installs it and a
missing browser is a failure: otherwise CI would go green without ever opening the report."""
from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from harness.publish import report

_CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def _chromium() -> str | None:
    env = os.environ.get("RAYBENCH_CHROMIUM")
    if env:
        return env
    for name in _CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None


CHROMIUM = _chromium()
_MISSING = "Chromium is not installed (apt-get install -y chromium, or set RAYBENCH_CHROMIUM)"
IN_CI = os.environ.get("CI", "").lower() == "true"


@pytest.fixture(scope="module", autouse=True)
def _needs_chromium():
    if CHROMIUM is None:
        if IN_CI:
            pytest.fail(f"CI=true but {_MISSING}; .ci/setup --test installs it.", pytrace=False)
        pytest.skip(_MISSING)


def _make_store():
    spec = importlib.util.spec_from_file_location("_report_store", Path(__file__).with_name("test_report.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.make_store


def _browser(args: list[str], profile: Path, timeout: int = 90) -> subprocess.CompletedProcess:
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-dev-shm-usage", f"--user-data-dir={profile}", "--virtual-time-budget=5000", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    base = tmp_path_factory.mktemp("browser")
    store = _make_store()(base / "results" / "synthetic")
    index = report.build_report([store], base / "report")
    proc = _browser(["--dump-dom", index.resolve().as_uri()], base / "profile")
    assert proc.returncode == 0, f"chromium failed ({proc.returncode}): {proc.stderr[-2000:]}"
    return base, index, proc.stdout


def test_every_image_loads_in_chromium(rendered):
    _, index, dom = rendered
    body = re.search(r"<body[^>]*>", dom)
    assert body, dom[:2000]
    tag = body.group(0)
    total = re.search(r'data-images-total="(\d+)"', tag)
    assert total, f"the report's check script did not run; body tag: {tag}"
    broken = re.search(r'data-images-broken="([^"]*)"', tag).group(1)
    assert 'data-images-ok="true"' in tag, f"images that failed to load in {index}: {broken}"
    # charts (6) + image and FLIP tiles of the synthetic store
    assert int(total.group(1)) >= 6 + 3 * 4


def test_tables_are_present_in_chromium(rendered):
    _, _, dom = rendered
    for tid in ("machines", "versions", "table1-kd-cpu", "table2", "main", "agreement", "problems",
                "slopes-trace", "slopes-build", "devices"):
        assert f'data-table="{tid}"' in dom, tid
    assert dom.count("<table") >= 10


def test_screenshot_renders(rendered):
    base, index, _ = rendered
    shot = base / "report.png"
    proc = _browser([f"--screenshot={shot}", "--window-size=1400,2000", index.resolve().as_uri()],
                    base / "profile-shot")
    assert proc.returncode == 0 and shot.exists() and shot.stat().st_size > 10_000, proc.stderr[-2000:]
    print(f"screenshot: {shot}")


def test_index_html_copied_alone_shows_its_charts(rendered, tmp_path):
    # the charts and images are embedded (data URIs): the page needs no folder beside it
    _, index, _ = rendered
    alone = tmp_path / "mailed" / "index.html"
    alone.parent.mkdir()
    shutil.copy(index, alone)
    proc = _browser(["--dump-dom", alone.resolve().as_uri()], tmp_path / "profile")
    assert proc.returncode == 0, proc.stderr[-2000:]
    tag = re.search(r"<body[^>]*>", proc.stdout).group(0)
    assert 'data-images-ok="true"' in tag, re.search(r'data-images-broken="([^"]*)"', tag).group(1)
    assert int(re.search(r'data-images-total="(\d+)"', tag).group(1)) >= 6 + 3 * 4


def test_linked_keeps_files_beside_the_page(tmp_path):
    store = _make_store()(tmp_path / "results" / "synthetic")
    index = report.build_report([store], tmp_path / "report", linked=True)
    html = index.read_text()
    assert "data:image/png;base64," not in html and 'src="charts/' in html
