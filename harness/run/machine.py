"""Machine description stored with every run (``runs/<run_id>.json``), like asv's ``Machine``.

``FIELDS`` documents each key. OpenCL devices are enumerated in a subprocess with a timeout,
because some drivers crash or hang on enumeration (the same reason renderer probes do).
Nothing here fails a run: an unknown value is recorded as ``"unknown"``.
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path

FIELDS = {
    "label": "short label used in the 'machine' column: CPU model and logical core count",
    "hostname": "platform.node()",
    "cpu_model": "CPU model name from /proc/cpuinfo (or platform.processor())",
    "cores": "logical CPUs usable by this process (os.sched_getaffinity)",
    "cpu_count": "logical CPUs of the machine (os.cpu_count)",
    "memory_bytes": "physical memory",
    "os": "platform.platform()",
    "python": "Python version",
    "packages": "versions of raybench and its backends (absent packages are omitted)",
    "git_commit": "raybench's git commit (with '-dirty' when the working tree has changes)",
    "opencl_devices": "'platform: device' for every OpenCL device found (empty if none)",
    "gpus": "NVIDIA GPUs from nvidia-smi ('name, driver, memory'); empty without nvidia-smi",
    "machine_id": "fingerprint of the machine (``fingerprint``): the rows' machine_id column",
}

# The facts that make two machines different ones for timing: the host and its hardware. Package
# versions, the commit and the OS are left out: they change between runs of one machine and are
# recorded beside it; the label alone was rejected, two hosts with one CPU model share it.
FINGERPRINT_KEYS = ("hostname", "cpu_model", "cores", "memory_bytes", "gpus")

PACKAGES = ("raybench", "numpy", "numba", "llvmlite", "pyopencl", "pocl-binary-distribution", "embreex",
            "mitsuba", "drjit", "trimesh", "fast-simplification", "scipy", "pandas", "pyarrow",
            "pydantic", "flip-evaluator")

_OPENCL_SNIPPET = (
    "import json, pyopencl as cl\n"
    "print(json.dumps([f'{p.name.strip()}: {d.name.strip()}' for p in cl.get_platforms() for d in p.get_devices()]))"
)


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return " ".join(line.split(":", 1)[1].split())
    except OSError:
        pass
    return platform.processor() or "unknown"


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def memory_bytes() -> int | None:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def packages() -> dict[str, str]:
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def git_commit() -> str:
    """The checkout's commit; outside a git checkout (an installed wheel, a copied tree) the
    RAYBENCH_COMMIT environment variable, else "unknown"."""
    repo = Path(__file__).resolve().parents[2]
    fallback = os.environ.get("RAYBENCH_COMMIT", "").strip() or "unknown"
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True,
                              timeout=10)
        if head.returncode != 0:
            return fallback
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo,
                               capture_output=True, text=True, timeout=10)
        return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.TimeoutExpired):
        return fallback


def opencl_devices(timeout_s: float = 60.0) -> list[str]:
    try:
        proc = subprocess.run([sys.executable, "-c", _OPENCL_SNIPPET], capture_output=True, text=True,
                              timeout=timeout_s)
        line = (proc.stdout.strip().splitlines() or [""])[-1]
        return json.loads(line) if proc.returncode == 0 and line.startswith("[") else []
    except (OSError, subprocess.TimeoutExpired, ValueError):
        return []


def gpus(timeout_s: float = 20.0) -> list[str]:
    exe = shutil.which("nvidia-smi")
    if exe is None:
        return []
    try:
        proc = subprocess.run([exe, "--query-gpu=name,driver_version,memory.total", "--format=csv,noheader"],
                              capture_output=True, text=True, timeout=timeout_s)
        return [ln.strip() for ln in proc.stdout.splitlines() if ln.strip()] if proc.returncode == 0 else []
    except (OSError, subprocess.TimeoutExpired):
        return []


def label(model: str | None = None, n: int | None = None) -> str:
    model = model or cpu_model()
    for noise in ("(R)", "(TM)", "CPU", "Processor", "with Radeon Graphics"):
        model = model.replace(noise, "")
    model = " ".join(model.split()).split(" @ ")[0]
    return f"{model} x{n or cores()}"


def fingerprint(facts: dict) -> str:
    """A short stable hash of ``FINGERPRINT_KEYS`` of a ``describe()`` dict."""
    import hashlib

    key = json.dumps({k: facts.get(k) for k in FINGERPRINT_KEYS}, sort_keys=True, default=str)
    return hashlib.sha256(key.encode()).hexdigest()[:12]


def describe(opencl: bool = True) -> dict:
    """Everything in ``FIELDS`` for this machine (``opencl=False`` leaves the slow device
    enumeration out; the runner fills it in from a background thread)."""
    model, n = cpu_model(), cores()
    return {
        "label": label(model, n),
        "hostname": platform.node(),
        "cpu_model": model,
        "cores": n,
        "cpu_count": os.cpu_count(),
        "memory_bytes": memory_bytes(),
        "os": platform.platform(),
        "python": platform.python_version(),
        "packages": packages(),
        "git_commit": git_commit(),
        "opencl_devices": opencl_devices() if opencl else None,
        "gpus": gpus(),
    }


# --------------------------------------------------------------------------- CPU time stolen

# /proc/stat's aggregate "cpu" line: user nice system idle iowait irq softirq steal (guest and
# guest_nice follow, already counted in user and nice, so they are left out of the total)
_STAT_FIELDS = 8
_STEAL = 7


def cpu_times(path: str | Path = "/proc/stat") -> tuple[int, int] | None:
    """(stolen, total) CPU time of the whole machine since boot, in clock ticks, from
    ``/proc/stat``; None where there is no such file (not Linux) or it cannot be read.

    Steal is the time a virtual machine's CPUs were ready to run but the hypervisor ran
    something else: on a shared host it slows every timed call without showing in the load
    average, which counts only this machine's own runnable tasks. Readings around timed
    intervals give ``StealMeter``'s fraction."""
    ticks = _stat_ticks(path)
    if ticks is None or len(ticks) <= _STEAL:  # kernels before 2.6.11 had no steal field
        return None
    return ticks[_STEAL], sum(ticks)


def _stat_ticks(path: str | Path) -> list[int] | None:
    """The first fields of ``/proc/stat``'s ``cpu`` line (the whole machine), in clock ticks;
    None where the file cannot be read."""
    try:
        with open(path) as f:
            for line in f:
                if line.startswith("cpu "):
                    return [int(x) for x in line.split()[1:_STAT_FIELDS + 1]]
    except (OSError, ValueError):
        return None
    return None


class StealMeter:
    """Adds up stolen and total CPU time over several timed intervals (``with meter:`` around
    each), so a figure taken in rounds gets the steal of its own calls, not of the pauses and
    other cells between them: over an idle pause steal stays near 0 while idle time grows, which
    would dilute the fraction. The kernel counts in clock ticks (usually 10 ms), so a call
    shorter than a tick sees one or none; over many calls the sums are still unbiased.
    ``fraction`` is None off Linux, before any interval, or where no tick fell in them."""

    def __init__(self):
        self.stolen = 0
        self.total = 0
        self._start = None

    def __enter__(self):
        self._start = cpu_times()
        return self

    def __exit__(self, *exc):
        end = cpu_times()
        if self._start is not None and end is not None:
            self.stolen += max(0, end[0] - self._start[0])
            self.total += max(0, end[1] - self._start[1])
        self._start = None
        return False

    @property
    def fraction(self) -> float | None:
        return self.stolen / self.total if self.total > 0 else None


# --------------------------------------------------------------------------- other processes' load

# /proc/stat's idle and iowait fields (the rest of the first eight is busy time)
_IDLE, _IOWAIT = 3, 4


def busy_ticks(path: str | Path = "/proc/stat") -> int | None:
    """Busy CPU time of the whole machine since boot (user, nice, system, irq, softirq, steal),
    in clock ticks; None where ``/proc/stat`` cannot be read."""
    ticks = _stat_ticks(path)
    if ticks is None or len(ticks) <= _IOWAIT:
        return None
    return sum(ticks) - ticks[_IDLE] - ticks[_IOWAIT]


class OthersMeter:
    """CPU time other processes used during several timed intervals (``with meter:`` around
    each): the machine's busy time over the interval minus this process's own (all its
    threads), as a fraction of the machine's capacity (wall time x cores). It is the direct
    measure of a neighbour's load during a timed call — an idle worker whose thread pool still
    spins, another job — where the load average is a one-minute mean of runnable tasks. Ticks
    are 10 ms, so one short interval reads 0 or a tick; summed over a cell's repeats the figure
    is unbiased. ``fraction`` is None off Linux or before any interval. ``load_per_core`` is the
    largest one-minute load average per core seen at the intervals' ends."""

    def __init__(self, cores: int | None = None):
        self.cores = cores or os.cpu_count() or 1
        self.others_s = 0.0
        self.wall_s = 0.0
        self.load_per_core: float | None = None
        self._start = None
        self._tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100

    def __enter__(self):
        import time

        t = os.times()
        self._start = (busy_ticks(), t.user + t.system, time.perf_counter())
        return self

    def __exit__(self, *exc):
        import time

        end_busy, t, end_wall = busy_ticks(), os.times(), time.perf_counter()
        if self._start is not None and self._start[0] is not None and end_busy is not None:
            machine_s = (end_busy - self._start[0]) / self._tick
            own_s = (t.user + t.system) - self._start[1]
            self.others_s += max(0.0, machine_s - own_s)
            self.wall_s += end_wall - self._start[2]
        try:
            load = os.getloadavg()[0] / self.cores
            self.load_per_core = load if self.load_per_core is None else max(self.load_per_core, load)
        except OSError:
            pass
        self._start = None
        return False

    @property
    def fraction(self) -> float | None:
        if self.wall_s <= 0:
            return None
        return min(1.0, self.others_s / (self.wall_s * self.cores))
