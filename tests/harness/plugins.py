"""Test-only renderers that misbehave on purpose, registered only by the runner's tests.

``harness.registry.register_extra(name, "tests.harness.plugins:Crashes")`` makes one visible to
the runner and, through RAYBENCH_EXTRA_RENDERERS, to its cell subprocesses. Each builds fine and
breaks in ``intersect``, the timed call, so the runner must survive it mid-cell.
"""
import os
import time

import numpy as np

from harness.contract import BuildInfo, Capabilities, Param, Renderer


def _note_pid():
    # Lets a test check that the runner really killed this process (no orphan left behind).
    path = os.environ.get("RAYBENCH_TEST_PIDFILE")
    if path:
        with open(path, "w") as fh:
            fh.write(str(os.getpid()))


class _Builds(Renderer):
    def build(self, scene):
        self.n = scene.n_triangles
        return BuildInfo(build_s=0.0)

    def occluded(self, rays):
        return np.zeros(len(rays), bool)


class Crashes(_Builds):
    """Aborts the process inside intersect (like LLVM's "Cannot select" or a driver segfault)."""

    name = "crashes"

    def intersect(self, rays, counters=False):
        _note_pid()
        os.abort()


class Hangs(_Builds):
    """Never returns from intersect (a GPU kernel stuck in an infinite loop)."""

    name = "hangs"

    def intersect(self, rays, counters=False):
        _note_pid()
        while True:
            time.sleep(3600)


class Raises(_Builds):
    """Raises a RuntimeError from intersect (a bug in the renderer)."""

    name = "raises"
    PARAMS = {"message": Param(str, "broken on purpose", "text of the RuntimeError"),
              "depth": Param(int, 0, "unused; a bounded int for the config tests", minimum=0)}

    def intersect(self, rays, counters=False):
        raise RuntimeError(self.params["message"])


class Logs(_Builds):
    """Appends ``<tag> <time>`` to $RAYBENCH_TEST_CALLLOG at every intersect: the order in which
    the runner's workers traced. Misses everything."""

    name = "logs"
    PARAMS = {"tag": Param(str, "a", "the name written to the log")}

    def intersect(self, rays, counters=False):
        with open(os.environ["RAYBENCH_TEST_CALLLOG"], "a") as fh:
            fh.write(f"{self.params['tag']} {time.time():.6f}\n")
        return _misses(len(rays))


class Bimodal(_Builds):
    """Every other intersect takes 30 ms instead of 1 ms: samples in two modes whatever the
    machine's load, so the cell is always noisy. Misses everything."""

    name = "bimodal"

    def intersect(self, rays, counters=False):
        self._calls = getattr(self, "_calls", 0) + 1
        time.sleep(0.03 if self._calls % 2 else 0.001)
        return _misses(len(rays))


class Clocked(_Builds):
    """Phases with a device clock: every traversal call reports 1 µs per 1,000 rays as the
    device's seconds, whatever the host's clock says. Misses everything."""

    name = "clocked"

    def prepare(self, rays, slot="rays"):
        return rays

    def intersect_prepared(self, prepared, counters=False):
        time.sleep(0.002)  # host-side latency the device clock does not see
        return self.intersect(prepared, counters)

    def device_seconds(self, result):
        return len(result) * 1e-9

    def intersect(self, rays, counters=False):
        return _misses(len(rays))

    def occluded(self, rays):
        import numpy as np

        return np.zeros(len(rays), bool)


class HangsLater(_Builds):
    """Traces its warmup and first repeats, then never returns (a kernel that hangs on the
    ``after``-th call)."""

    name = "hangs-later"
    PARAMS = {"after": Param(int, 2, "calls that return before the one that hangs", minimum=0)}

    def intersect(self, rays, counters=False):
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls > self.params["after"]:
            _note_pid()
            while True:
                time.sleep(3600)
        return _misses(len(rays))


def _misses(n):
    from harness.contract import Hits

    return Hits.misses(n)


class FakeGpu(_Builds):
    """Declares a GPU device (so a distributed run sends it only to a worker with the gpu
    resource) and runs anywhere: it misses everything."""

    name = "fake-gpu"
    capabilities = Capabilities(device="gpu")

    def intersect(self, rays, counters=False):
        return _misses(len(rays))


class Slow(_Builds):
    """Sleeps ``sleep_s`` in every intersect, then misses: a cell that is still running when a
    test kills the worker that runs it."""

    name = "slow"
    PARAMS = {"sleep_s": Param(float, 0.5, "seconds slept per intersect", minimum=0)}

    def intersect(self, rays, counters=False):
        time.sleep(self.params["sleep_s"])
        return _misses(len(rays))


class KillsWorker(_Builds):
    """SIGKILLs the process that started its cell (a Dask worker) at the first intersect: a
    worker lost mid-cell, every time the cell runs. Only for the distributed executor's tests:
    under the local runner it would kill the runner."""

    name = "kills-worker"

    def intersect(self, rays, counters=False):
        import signal

        os.kill(os.getppid(), signal.SIGKILL)
        time.sleep(60)
        return _misses(len(rays))


class OnlyWhereMarked(_Builds):
    """Available only where $RAYBENCH_TEST_MARKED is 1 (a backend installed on some workers
    only); misses everything."""

    name = "only-marked"

    @classmethod
    def probe(cls):
        from harness.contract import Availability

        if os.environ.get("RAYBENCH_TEST_MARKED") == "1":
            return Availability(True)
        return Availability(False, "not on this worker", "use a marked worker")

    def intersect(self, rays, counters=False):
        return _misses(len(rays))
