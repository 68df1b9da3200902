"""harness/run/machine.py: CPU time stolen by the hypervisor, read from /proc/stat, over the timed
intervals of a cell (the figure a shared virtual machine's timings need beside them)."""
from __future__ import annotations

import sys

import pytest

from harness.run import machine

STAT = "cpu  {user} 0 {system} {idle} 0 0 0 {steal} 50 0\ncpu0 1 2 3 4 5 6 7 8 9 10\nintr 1 2\n"


def _stat(tmp_path, name, **ticks):
    p = tmp_path / name
    p.write_text(STAT.format(**ticks))
    return p


def test_cpu_times_reads_the_aggregate_line_without_guest_time(tmp_path):
    p = _stat(tmp_path, "a", user=100, system=20, idle=800, steal=80)
    assert machine.cpu_times(p) == (80, 1000)  # guest (50) is already inside user


def test_steal_fraction_between_two_readings(tmp_path, monkeypatch):
    a = machine.cpu_times(_stat(tmp_path, "a", user=100, system=20, idle=800, steal=80))
    b = machine.cpu_times(_stat(tmp_path, "b", user=250, system=30, idle=1120, steal=200))

    def meter_over(*readings):
        it = iter(readings)
        monkeypatch.setattr(machine, "cpu_times", lambda path="/proc/stat": next(it))
        meter = machine.StealMeter()
        with meter:
            pass
        return meter.fraction

    assert meter_over(a, b) == pytest.approx(120 / 600)
    assert meter_over(a, a) is None  # no tick passed
    assert meter_over(None, b) is None


@pytest.mark.parametrize("content", ["", "cpu  1 2 3\n", "cpu  a b c d e f g h\n"])
def test_unreadable_or_old_stat_files_give_none(tmp_path, content):
    p = tmp_path / "stat"
    p.write_text(content)
    assert machine.cpu_times(p) is None
    assert machine.cpu_times(tmp_path / "missing") is None


def test_steal_meter_adds_up_only_the_timed_intervals(monkeypatch):
    readings = iter([(0, 0), (10, 100),      # first interval: 10 of 100 stolen
                     (500, 5000),            # (a pause between: not counted)
                     (530, 5100)])           # second interval: 30 of 100
    monkeypatch.setattr(machine, "cpu_times", lambda path="/proc/stat": next(readings))
    meter = machine.StealMeter()
    assert meter.fraction is None
    with meter:
        pass
    with meter:
        pass
    assert meter.fraction == pytest.approx(40 / 200)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/stat is Linux's")
def test_this_machine_reports_a_fraction():
    import time

    meter = machine.StealMeter()
    with meter:
        end = time.perf_counter() + 0.1  # busy for ten clock ticks at least
        while time.perf_counter() < end:
            pass
    assert meter.fraction is not None and 0.0 <= meter.fraction <= 1.0
