"""``raybench check NAME [--params ...]``: the table, the rule named, and the exit codes.

Each of the broken renderers below once passed the whole suite (a neighbour's triangle id at the
oracle's distance, swapped barycentrics, hits nearer than 3 % of the scene ignored, an any-hit
query that never blocks); now ``raybench check`` fails it (exit 1) and names the rule."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from harness import registry
from harness.cli import main
from harness.contract import Availability, BuildInfo, Renderer

ROOT = Path(__file__).resolve().parents[2]


class Unavailable(Renderer):
    """Registers fine, cannot run here."""

    name = "unavailable-here"

    @classmethod
    def probe(cls):
        return Availability(False, "no such device", "install the device's driver")

    def build(self, scene):
        return BuildInfo()

    def occluded(self, rays):
        return np.zeros(len(rays), bool)


@pytest.fixture
def extra(monkeypatch):
    monkeypatch.delenv("RAYBENCH_EXTRA_RENDERERS", raising=False)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    registry.entry_point_table.cache_clear()
    registry.probe.cache_clear()
    yield registry.register_extra
    monkeypatch.delenv("RAYBENCH_EXTRA_RENDERERS", raising=False)
    registry.entry_point_table.cache_clear()
    registry.probe.cache_clear()


def _rows(out: str) -> dict[str, list[str]]:
    rows = {}
    for line in out.splitlines():
        cells = [c.strip() for c in line.split("│")[1:-1]]
        if len(cells) == 4 and cells[0].startswith("check_"):
            rows[cells[0]] = cells[1:]
    return rows


@pytest.mark.parametrize("cls, check, rule", [
    ("NeighbourTriangle", "check_matches_oracle_on_cornell", "agreement.off-triangle"),
    ("SwappedUV", "check_matches_oracle_on_procedural", "agreement.uv"),
    ("IgnoresNearHits", "check_near_origin_hits(scene=closed)", "agreement.false-miss"),
    ("NeverOccludes", "check_matches_oracle_on_procedural", "agreement.shadow"),
])
def test_raybench_check_fails_a_broken_renderer_and_names_the_rule(extra, capsys, tmp_path, monkeypatch,
                                                                  cls, check, rule):
    monkeypatch.setenv("RAYBENCH_EVIDENCE_DIR", str(tmp_path))
    from harness.testing import broken

    name = getattr(broken, cls).name
    extra(name, f"harness.testing.broken:{cls}")
    assert main(["check", name]) == 1
    rows = _rows(capsys.readouterr().out)
    assert len(rows) >= 21, rows
    verdict, rules, reason = rows[check]
    assert verdict == "fail" and rule in rules and reason.startswith(f"{name}: "), rows[check]


def test_raybench_check_passes_a_correct_renderer_with_params(capsys):
    assert main(["check", "naive", "--params", "robust: true"]) == 0
    out = capsys.readouterr().out
    rows = _rows(out)
    # robust=True declares robust_watertight through capabilities_for, so the watertight check runs.
    assert rows["check_edges_and_vertices_watertight"][0] == "pass"
    assert rows["check_counters_shape"][0] == "pass"
    assert "raybench check naive(robust=True)" in out
    assert all(v[0] in ("pass", "skip") for v in rows.values()), rows


@pytest.mark.parametrize("argv, message", [
    (["check", "no-such-renderer"], r"renderer 'no-such-renderer' is not registered \(known: .*\)"),
    (["check", "naive", "--params", "{robust: 3}"], r"naive: parameter robust: expected bool, got 3"),
    (["check", "naive", "--params", "{bogus: 1}"], r"naive: unknown parameter 'bogus'"),
    (["check", "naive", "--params", "[1, 2]"], r"--params: expected a mapping"),
    (["check", "naive", "--params", "{robust: [}"], r"--params: not valid JSON or YAML"),
])
def test_raybench_check_unusable_input_exits_2(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and __import__("re").search(message, err), err


def test_raybench_check_unavailable_renderer_exits_2(extra, capsys):
    extra("unavailable-here", "tests.conformance.test_raybench_check:Unavailable")
    assert main(["check", "unavailable-here"]) == 2
    assert "unavailable-here: unavailable: no such device — install the device's driver" in capsys.readouterr().err


def test_raybench_check_reads_params_from_a_file(tmp_path, capsys):
    p = tmp_path / "params.json"
    p.write_text('{"brute": true}')
    assert main(["check", "oracle", "--params", str(p)]) == 0
    assert "oracle(brute=True" in capsys.readouterr().out
