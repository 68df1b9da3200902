"""Energy columns: the arithmetic on a fake counter, RAPL's files (wraps, permissions), and nulls
with a reason where no counter can be read."""
from __future__ import annotations

import os
import sys
import types

import pytest

from harness.run import energy


class FakeCounter:
    """A counter at a constant power in W over a fake clock, advanced by sleep and traces."""

    source = "fake"

    def __init__(self, idle_w: float, busy_w: float, trace_s: float):
        self.now, self.e = 0.0, 0.0
        self.idle_w, self.busy_w, self.trace_s = idle_w, busy_w, trace_s
        self.calls = 0

    def joules(self):
        return self.e

    def clock(self):
        return self.now

    def sleep(self, s):
        self.now += s
        self.e += self.idle_w * s

    def trace(self):
        self.calls += 1
        self.now += self.trace_s
        self.e += self.busy_w * self.trace_s


def test_the_energy_of_one_trace_is_the_counter_over_back_to_back_traces():
    c = FakeCounter(idle_w=50.0, busy_w=200.0, trace_s=0.003)
    got = energy.measure(c, c.trace, once_s=0.003, rays=1_000_000, min_s=1.0, clock=c.clock, sleep=c.sleep)
    assert got["energy_calls"] == c.calls == 334  # ceil(1.0 / 0.003): at least a second of traces
    assert got["energy_j"] == pytest.approx(200.0 * 0.003)
    assert got["power_w"] == pytest.approx(200.0)
    assert got["idle_power_w"] == pytest.approx(50.0)  # stored beside, never subtracted
    assert got["rays_per_joule"] == pytest.approx(1_000_000 / 0.6)
    assert got["energy_source"] == "fake" and got["energy_reason"] is None


def test_a_counter_that_does_not_move_gives_nulls_with_the_reason():
    c = FakeCounter(idle_w=0.0, busy_w=0.0, trace_s=0.01)
    got = energy.measure(c, c.trace, once_s=0.01, rays=10, min_s=0.1, clock=c.clock, sleep=c.sleep)
    assert got["energy_j"] is None and got["rays_per_joule"] is None
    assert "did not advance" in got["energy_reason"] and "energy_min_s" in got["energy_reason"]


def _zone(root, name, uj, span, label):
    z = root / name
    z.mkdir(parents=True)
    (z / "energy_uj").write_text(f"{uj}\n")
    (z / "max_energy_range_uj").write_text(f"{span}\n")
    (z / "name").write_text(label + "\n")
    return z


def test_rapl_sums_the_package_zones_only_and_unwinds_a_wrap(tmp_path):
    p0 = _zone(tmp_path, "intel-rapl:0", 900, 1000, "package-0")
    p1 = _zone(tmp_path, "intel-rapl:1", 10, 1000, "package-1")
    _zone(tmp_path, "intel-rapl:0:0", 5, 1000, "core")  # inside package 0: not counted twice
    _zone(tmp_path, "intel-rapl:2", 5, 1000, "psys")  # the platform zone holds the packages
    c = energy.rapl_counter(tmp_path)
    assert c.source == "rapl:package-0+package-1"
    assert c.joules() == 0.0
    (p0 / "energy_uj").write_text("100\n")  # wrapped: 900 -> 1000 -> 100 is 200 uJ
    (p1 / "energy_uj").write_text("60\n")
    assert c.joules() == pytest.approx(250e-6)


def test_rapl_absent_or_unreadable_says_why_and_the_fix(tmp_path):
    with pytest.raises(energy.EnergyUnavailable, match="absent.*—"):
        energy.rapl_counter(tmp_path / "nope")
    with pytest.raises(energy.EnergyUnavailable, match="no RAPL package zones"):
        energy.rapl_counter(tmp_path)
    z = _zone(tmp_path, "intel-rapl:0", 1, 10, "package-0")
    if os.geteuid() == 0:  # root reads a file of mode 000: stand in a reader that refuses
        real = type(z / "energy_uj").read_text

        def refuse(self, *a, **k):
            if self.name == "energy_uj":
                raise PermissionError(13, "Permission denied")
            return real(self, *a, **k)

        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(type(z), "read_text", refuse)
            with pytest.raises(energy.EnergyUnavailable, match=r"permission denied\) — run as root"):
                energy.rapl_counter(tmp_path)
    else:
        (z / "energy_uj").chmod(0)
        with pytest.raises(energy.EnergyUnavailable, match=r"permission denied\) — run as root"):
            energy.rapl_counter(tmp_path)


def test_nvml_without_the_library_or_a_gpu_says_why(monkeypatch):
    monkeypatch.setitem(sys.modules, "pynvml", None)  # import fails
    with pytest.raises(energy.EnergyUnavailable, match="nvidia-ml-py is not installed"):
        energy.nvml_counter()

    class NVMLError(Exception):
        pass

    def fail():
        raise NVMLError("Driver Not Loaded")

    fake = types.SimpleNamespace(NVMLError=NVMLError, nvmlInit=fail)
    monkeypatch.setitem(sys.modules, "pynvml", fake)
    with pytest.raises(energy.EnergyUnavailable, match="Driver Not Loaded"):
        energy.nvml_counter()


def test_nvml_reads_millijoules_as_joules(monkeypatch):
    readings = iter([1000, 1000, 3500])
    fake = types.SimpleNamespace(
        NVMLError=Exception, nvmlInit=lambda: None, nvmlDeviceGetHandleByIndex=lambda i: ("gpu", i),
        nvmlDeviceGetName=lambda h: b"NVIDIA H100", nvmlDeviceGetTotalEnergyConsumption=lambda h: next(readings))
    monkeypatch.setitem(sys.modules, "pynvml", fake)
    c = energy.nvml_counter()
    assert c.source == "nvml:NVIDIA H100"
    assert c.joules() == 1.0 and c.joules() == 3.5


def test_a_cell_stores_energy_or_nulls_with_the_reason(tmp_path):
    from harness.run import config, runner
    from tests.harness.test_runner import suite_dict

    suite = config.load_suite(suite_dict(repeats=1, energy_min_s=0.05, renderers=[{"name": "oracle"}]))
    (row,) = runner.run(suite, output=tmp_path / "store")
    assert row["status"] == "ok"
    if row["energy_reason"] is None:  # a readable counter on this machine (bare metal, root)
        assert row["energy_j"] > 0 and row["energy_calls"] >= 1 and row["energy_source"]
        assert row["rays_per_joule"] == pytest.approx((row["rays"] + row["shadow_rays"]) / row["energy_j"])
    else:  # every column null beside the reason
        assert [row[k] for k in ("energy_j", "power_w", "rays_per_joule", "idle_power_w", "energy_calls",
                                 "energy_source")] == [None] * 6
        assert " — " in row["energy_reason"]  # why, and the fix
    off = config.load_suite(suite_dict(repeats=1, energy=False, renderers=[{"name": "oracle"}]))
    (row,) = runner.run(off, output=tmp_path / "store-off")
    assert row["energy_reason"] == "energy: false in the suite" and row["energy_j"] is None


def test_the_gpu_read_follows_cuda_visible_devices():
    assert energy.visible_gpu_index({}) == 0
    assert energy.visible_gpu_index({"CUDA_VISIBLE_DEVICES": "2,0"}) == 2
    with pytest.raises(energy.EnergyUnavailable, match="not an index"):
        energy.visible_gpu_index({"CUDA_VISIBLE_DEVICES": "GPU-8f3c"})


def test_a_traversal_too_slow_to_repeat_is_not_repeated():
    class Never:
        def device_kind(self):
            raise AssertionError("no counter is opened for it")

    got = energy.traversal_energy(Never(), None, None, energy.MAX_TRAVERSAL_S * 2, 10, 1.0)
    assert got["energy_j"] is None and "not repeated" in got["energy_reason"]
