"""Energy per traversal: a cumulative energy counter read around back-to-back traversals.

What is measured (the method docs/schema.md states):

- **Counter.** NVML's total-energy counter of the GPU a renderer runs on
  (``nvmlDeviceGetTotalEnergyConsumption``, millijoules since the driver loaded; Volta and
  later), or the CPU packages' RAPL counters (``/sys/class/powercap/intel-rapl:N/energy_uj``,
  the top-level package zones only, so the core and uncore zones inside them are not counted
  twice; wraps at ``max_energy_range_uj`` are unwound). Which one follows the renderer's
  ``device_kind()``. The GPU's counter covers the GPU alone: a GPU cell's host work (preparing
  rays, reading hits back) draws CPU power that its figure does not hold.
- **Active energy.** One launch is shorter than the counters' update interval (NVML refreshes
  its reading every few tens of milliseconds, RAPL every millisecond but with jitter), so the
  counter is read around K back-to-back traversals of the cell's rays (primary and shadow, or
  the ray set's, already in the renderer's memory: the ``*_prepared`` calls ``traverse_s``
  times) lasting at least ``energy_min_s`` (a suite key, default 1 s), and ``energy_j`` is the
  difference over K: the joules of one traversal. ``power_w`` is the difference over the K
  calls' wall time; ``rays_per_joule`` the traversal's rays over ``energy_j``.
- **Idle power.** The counter over IDLE_S seconds of sleep just before, as ``idle_power_w``. It
  is stored beside the active figures and never subtracted from them: what is idle on a shared
  GPU or CPU package is not the cell's to decide, and the reader can subtract it.
- **Null, with the reason.** Without a readable counter (no NVML library or no NVIDIA GPU, no
  powercap folder, counters readable only by root) every energy column is null and
  ``energy_reason`` says why and what would fix it.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

RAPL_ROOT = Path("/sys/class/powercap")
IDLE_S = 0.5
MAX_TRAVERSAL_S = 5.0  # a slower traversal (brute force, huge scenes) is not repeated for energy
MAX_CALLS = 10_000  # a traversal faster than energy_min_s / MAX_CALLS is repeated this many times only


class EnergyUnavailable(Exception):
    """No counter can be read here; the message is the stored ``energy_reason``."""


@dataclass
class RaplCounter:
    """The package zones' energy, summed, in joules since the first read (wraps unwound)."""

    zones: list[tuple[Path, int]]  # (energy_uj file, max_energy_range_uj)
    source: str = "rapl"
    _last: list[int] = field(default_factory=list)
    _total_uj: int = 0

    def joules(self) -> float:
        now = [int(path.read_text()) for path, _ in self.zones]
        if self._last:
            for (_, span), before, after in zip(self.zones, self._last, now):
                self._total_uj += after - before if after >= before else after + span - before
        self._last = now
        return self._total_uj * 1e-6


@dataclass
class NvmlCounter:
    """One NVIDIA GPU's total energy counter, in joules."""

    handle: object
    nvml: object
    source: str = "nvml"

    def joules(self) -> float:
        return float(self.nvml.nvmlDeviceGetTotalEnergyConsumption(self.handle)) * 1e-3


def rapl_counter(root: Path = RAPL_ROOT) -> RaplCounter:
    """The CPU packages' RAPL counter, or EnergyUnavailable with the reason and the fix."""
    if not root.is_dir():
        raise EnergyUnavailable(f"no RAPL counters ({root} is absent: not exposed on this machine or "
                                "virtual machine) — run on bare metal with the intel_rapl or amd "
                                "powercap driver loaded")
    zones, names = [], []
    for zone in sorted(root.glob("intel-rapl:*")):
        if zone.name.count(":") != 1:  # intel-rapl:0:1 etc. are parts of package 0
            continue
        label = (zone / "name").read_text().strip() if (zone / "name").is_file() else ""
        if not label.startswith("package"):  # psys, the platform zone, already holds the packages
            continue
        energy = zone / "energy_uj"
        try:
            int(energy.read_text())
            span = int((zone / "max_energy_range_uj").read_text())
            names.append(label)
        except PermissionError:
            raise EnergyUnavailable(f"RAPL counters not readable ({energy}: permission denied) — run "
                                    "as root or make energy_uj readable (chmod a+r)") from None
        except (OSError, ValueError) as exc:
            raise EnergyUnavailable(f"RAPL counter {energy} unreadable ({exc})") from None
        zones.append((energy, span))
    if not zones:
        raise EnergyUnavailable(f"no RAPL package zones under {root} — load the intel_rapl powercap driver")
    return RaplCounter(zones, source="rapl:" + "+".join(names))


def visible_gpu_index(environ=None) -> int:
    """NVML's index of the GPU a CUDA process's device 0 is: the first entry of
    ``CUDA_VISIBLE_DEVICES`` where that is an index (NVML ignores the variable), else 0.
    EnergyUnavailable where it names a GPU by UUID or MIG instance (not mapped here)."""
    import os

    environ = os.environ if environ is None else environ
    first = (environ.get("CUDA_VISIBLE_DEVICES") or "").split(",")[0].strip()
    if not first:
        return 0
    if first.isdigit():
        return int(first)
    raise EnergyUnavailable(f"CUDA_VISIBLE_DEVICES names {first!r}, not an index: which NVML device "
                            "that is was not resolved — give an index, or energy: false")


def nvml_counter(index: int | None = None) -> NvmlCounter:
    """The NVML energy counter of GPU ``index`` (default: ``visible_gpu_index()``), or
    EnergyUnavailable with the reason and the fix. An OpenCL device is taken to be that GPU:
    on a machine with GPUs of several vendors or several NVIDIA GPUs, an OpenCL cell may read
    another GPU's counter; ``energy_source`` names the GPU read."""
    try:
        import pynvml
    except ImportError:
        raise EnergyUnavailable("nvidia-ml-py is not installed — pip install 'raybench[energy]'") from None
    index = visible_gpu_index() if index is None else index
    try:
        pynvml.nvmlInit()
        handle = pynvml.nvmlDeviceGetHandleByIndex(index)
        name = pynvml.nvmlDeviceGetName(handle)
        pynvml.nvmlDeviceGetTotalEnergyConsumption(handle)
    except pynvml.NVMLError as exc:
        raise EnergyUnavailable(f"NVML energy counter unreadable ({exc}) — it needs an NVIDIA GPU "
                                "of the Volta generation or later and its driver") from None
    name = name.decode() if isinstance(name, bytes) else str(name)
    return NvmlCounter(handle, pynvml, source=f"nvml:{name}")


def counter_for(device_kind: str):
    """The counter of a renderer that runs on ``device_kind`` ("gpu" or "cpu")."""
    return nvml_counter() if device_kind == "gpu" else rapl_counter()


def null(reason: str) -> dict:
    return {"energy_j": None, "power_w": None, "rays_per_joule": None, "idle_power_w": None,
            "energy_calls": None, "energy_source": None, "energy_reason": reason}


def measure(counter, work: Callable[[], object], once_s: float, rays: int, min_s: float = 1.0,
            idle_s: float = IDLE_S, clock: Callable[[], float] = time.perf_counter,
            sleep: Callable[[float], None] = time.sleep) -> dict:
    """Idle power over ``idle_s``, then K = ceil(min_s / once_s) calls of ``work`` (each about
    ``once_s`` long, over ``rays`` rays): the energy columns of the module docstring."""
    e0, t0 = counter.joules(), clock()
    sleep(idle_s)
    e1, t1 = counter.joules(), clock()
    idle_w = (e1 - e0) / (t1 - t0) if t1 > t0 else None
    calls = max(1, min(MAX_CALLS, math.ceil(min_s / once_s) if once_s > 0 else MAX_CALLS))
    e0, t0 = counter.joules(), clock()
    for _ in range(calls):
        work()
    e1, t1 = counter.joules(), clock()
    spent = e1 - e0
    if spent <= 0:  # the counter did not move: too coarse for this span, not zero joules
        return null(f"{counter.source}: the counter did not advance over {t1 - t0:.3g} s of traversals "
                    "— raise energy_min_s")
    per_call = spent / calls
    return {"energy_j": per_call, "power_w": spent / (t1 - t0) if t1 > t0 else None,
            "rays_per_joule": rays / per_call if rays else None, "idle_power_w": idle_w,
            "energy_calls": calls, "energy_source": counter.source, "energy_reason": None}


def traversal_energy(renderer, primary, shadow, once_s: float, rays: int, min_s: float) -> dict:
    """The energy columns of back-to-back traversals of ``primary`` (and ``shadow``, or None)
    by ``renderer``, on its device's counter.

    What is repeated is the traversal of rays already in the renderer's memory (the
    ``*_prepared`` calls), as ``traverse_s`` times it: an end-to-end trace was tried first and
    rejected, because on a GPU its rays' way in and out dominates the trace's time, so the
    GPU sat near idle power and the joules said more about the bus than the structure."""
    if once_s > MAX_TRAVERSAL_S:  # repeating it would stretch the cell towards its timeout
        return null(f"one traversal takes {once_s:.3g} s > {MAX_TRAVERSAL_S} s: not repeated for its "
                    "energy — fewer rays or triangles")
    try:
        counter = counter_for(renderer.device_kind())
    except EnergyUnavailable as exc:
        return null(str(exc))
    p = renderer.prepare(primary, "primary")
    s = renderer.prepare(shadow, "shadow") if shadow is not None else None

    def traverse():
        renderer.intersect_prepared(p)
        if s is not None:
            renderer.occluded_prepared(s)

    return measure(counter, traverse, once_s, rays, min_s)
