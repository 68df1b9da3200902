"""On a terminal, ``raybench render`` (cold kernel cache) and ``raybench renderers`` never go
``MAX_GAP_S`` seconds without new output; piped, they print what they printed before.

Each command runs under a pseudo-terminal (``os.openpty``: the child's stdin, stdout and stderr
are its slave side, so it sees a terminal as a user's shell gives it) with ``NUMBA_CACHE_DIR``
an empty folder, so every numba kernel it needs, the renderer's and ``harness.pipeline``'s,
compiles as on a new machine. The time each chunk of output arrives is recorded; the test
asserts the largest gap between the start and the chunks, never how long anything took.
The oracle on the Cornell box keeps the cold compile as short as a real one gets.
"""
from __future__ import annotations

import fcntl
import os
import select
import struct
import subprocess
import sys
import termios
import time

import pytest

from harness.cli import status as status_mod

MAX_GAP_S = 2.0
RAYBENCH = [sys.executable, "-m", "harness.cli"]


def run_in_pty(argv: list[str], env: dict, timeout_s: float = 600.0) -> tuple[int, list[tuple[float, bytes]]]:
    """(exit status, [(seconds since start, chunk)]) of ``argv`` run on a 120x40 pseudo-terminal."""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave, env=env, start_new_session=True)
    os.close(slave)
    chunks = []
    try:
        while True:
            left = timeout_s - (time.perf_counter() - t0)
            if left <= 0:
                proc.kill()
                pytest.fail(f"{' '.join(argv)}: still running after {timeout_s:.0f} s")
            ready, _, _ = select.select([master], [], [], min(left, 1.0))
            if not ready:
                continue
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: every copy of the slave side is closed, the child is done
                break
            if not data:
                break
            chunks.append((time.perf_counter() - t0, data))
    finally:
        os.close(master)
    return proc.wait(timeout=60), chunks


def largest_gap(chunks: list[tuple[float, bytes]]) -> tuple[float, int]:
    """(the longest stretch without output, counted from the start, and the index of the chunk
    that ended it)."""
    gaps = [(t - prev, i) for i, ((t, _), prev) in enumerate(zip(chunks, [0.0] + [t for t, _ in chunks]))]
    return max(gaps) if gaps else (float("inf"), -1)


def _text(chunks) -> str:
    return b"".join(c for _, c in chunks).decode(errors="replace")


@pytest.fixture
def cold_env(tmp_path):
    env = dict(os.environ)
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba-cache")  # empty: every kernel compiles
    env["RAYBENCH_CACHE"] = str(tmp_path / "raybench-cache")
    env.pop("COLUMNS", None)
    return env


def _assert_never_silent(argv, rc, chunks):
    assert rc == 0, f"{' '.join(argv)} exited {rc}:\n{_text(chunks)[-2000:]}"
    gap, i = largest_gap(chunks)
    before = _text(chunks[max(0, i - 1):i])[-200:] if i > 0 else "(the start)"
    assert gap < MAX_GAP_S, (f"{' '.join(argv)}: {gap:.1f} s without output (>= {MAX_GAP_S} s), after "
                             f"{before!r}; output of {len(chunks)} chunks:\n{_text(chunks)[-2000:]}")


@pytest.mark.slow
def test_render_on_a_terminal_with_a_cold_kernel_cache_is_never_silent(cold_env, tmp_path):
    argv = RAYBENCH + ["render", "--scene", "cornell", "--renderer", "oracle", "-o", str(tmp_path / "x.png"),
                       "--width", "16", "--height", "16"]
    rc, chunks = run_in_pty(argv, cold_env)
    _assert_never_silent(argv, rc, chunks)
    text = _text(chunks)
    assert "compiling kernel" in text  # the cache was cold, and the line said what was compiling
    assert "cornell: 30 triangles" in text and (tmp_path / "x.png").exists()


@pytest.mark.slow
def test_renderers_on_a_terminal_is_never_silent(cold_env):
    argv = RAYBENCH + ["renderers"]
    rc, chunks = run_in_pty(argv, cold_env)
    _assert_never_silent(argv, rc, chunks)
    assert "probing renderers" in _text(chunks) and "raybench renderers" in _text(chunks)


def test_renderers_piped_prints_only_the_table(cold_env):
    """Piped (not a terminal), no status line reaches stdout or stderr."""
    proc = subprocess.run(RAYBENCH + ["renderers"], capture_output=True, text=True, env=cold_env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "probing" not in proc.stdout + proc.stderr and "\r" not in proc.stdout + proc.stderr
    assert proc.stdout.lstrip().startswith("raybench renderers")


def test_largest_gap_counts_from_the_start():
    assert largest_gap([(0.5, b"a"), (1.0, b"b"), (3.5, b"c")]) == (2.5, 2)
    assert largest_gap([(2.2, b"a"), (2.5, b"b")]) == (2.2, 0)


class _Tty:
    def __init__(self):
        self.parts = []

    def write(self, s):
        self.parts.append(s)

    def flush(self):
        pass

    def isatty(self):
        return True


def test_status_line_ticks_on_a_terminal_and_is_cleared(monkeypatch):
    monkeypatch.setattr(status_mod, "TICK_S", 0.01)
    tty = _Tty()
    with status_mod.StatusLine(stream=tty) as line:
        line.step("building x")
        deadline = time.monotonic() + 10
        while len(tty.parts) < 4 and time.monotonic() < deadline:  # the thread rewrites it
            time.sleep(0.01)
    text = "".join(tty.parts)
    assert len(tty.parts) >= 4 and "building x" in text
    assert text.endswith("\r")  # erased at the end: the command's own lines start at column 0


def test_status_line_writes_nothing_when_not_a_terminal(capsys):
    tty = _Tty()
    tty.isatty = lambda: False
    with status_mod.StatusLine(stream=tty) as line:
        line.step("building x")
        line.echo("kept")
    assert tty.parts == [] and capsys.readouterr().out == "kept\n"


def test_compiling_kernels_names_the_kernel_numba_compiles(tmp_path, monkeypatch):
    numba = pytest.importorskip("numba")
    seen = []

    class Recorder(status_mod.StatusLine):
        def update(self, text):
            seen.append(text)

    @numba.njit(cache=False)
    def twice(x):
        return 2 * x

    with status_mod.compiling_kernels(Recorder(enabled=False), "building y"):
        twice(3)
        twice(4)  # compiled already: no second event
    assert any("compiling kernel" in s and "twice" in s for s in seen), seen
    assert seen[-1] == "building y (1 kernels compiled)"


def test_probe_all_gives_each_renderer_its_own_answer_in_name_order():
    """Probes finish in any order (here the first name is the slowest); the answers are keyed and
    ordered by name as one probe at a time gives them, and the status line counts them down."""
    from harness import cli

    class FakeRegistry:
        @staticmethod
        def probe(name):
            time.sleep(0.05 if name == "a" else 0.0)
            return f"answer of {name}"

    seen = []

    class Recorder(status_mod.StatusLine):
        def update(self, text):
            seen.append(text)

    names = ["a", "b", "c"]
    got = cli.probe_all(FakeRegistry, names, Recorder(enabled=False))
    assert list(got) == names and got == {n: FakeRegistry.probe(n) for n in names}
    assert seen[0].startswith("probing renderers: 0 of 3 done; waiting for a, b, c")
    assert seen[-1].startswith("probing renderers: 3 of 3 done")
