"""One status line for the CLI's long steps on a terminal: what is being done, and for how long.

    with StatusLine() as status:
        status.step("building bvh-cpu")      # the line now reads "building bvh-cpu | 0 s"
        ...                                  # a thread rewrites it every TICK_S: spinner, seconds
        status.update("building bvh-cpu: compiling kernels")   # same step, same clock
        status.echo("a line that stays")     # printed above the status line

On a terminal (the status stream's ``isatty``) a background thread rewrites one line every
``TICK_S`` seconds, so a step that compiles kernels for a minute still shows that it is alive and
for how long; the line is cleared when the step ends. Elsewhere (a pipe, a file, CI logs) nothing
is written and ``echo`` is a plain print, so a script reading the command's output gets exactly
the lines it got before. The line goes to stderr by default, so ``raybench renderers > file``
on a terminal still shows progress without any of it in the file.

A thread was chosen over redrawing from the step's own code: the long steps are one call into a
renderer or numba (a build, a kernel compile) that cannot be asked to report.
``compiling_kernels`` names numba's compiles as they happen through numba's event API
(``numba:compile`` fires only for a real compile, never for a cache load), so the line says
which kernel is compiling and how many have been.
"""
from __future__ import annotations

import contextlib
import sys
import threading
import time

TICK_S = 0.5  # the longest the line goes without a rewrite (the spinner moves each time)
FRAMES = "|/-\\"


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # a closed or file-less stream
        return False


class StatusLine:
    """A ticking status line on ``stream`` (stderr) where it is a terminal; a no-op elsewhere.

    enabled : force the line on or off (default: ``stream.isatty()``)."""

    def __init__(self, stream=None, enabled: bool | None = None, out=None):
        self.stream = sys.stderr if stream is None else stream
        self.out = out  # where echo() prints (default: sys.stdout at the time of the call)
        self.enabled = _isatty(self.stream) if enabled is None else bool(enabled)
        self._lock = threading.Lock()
        self._text: str | None = None
        self._t0 = time.perf_counter()
        self._frame = 0
        self._width = 0  # characters of the line now shown (0: none)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- the step -------------------------------------------------------------------------------
    def step(self, text: str) -> None:
        """Start a step: its text, its clock from zero; shown at once."""
        with self._lock:
            self._text, self._t0 = text, time.perf_counter()
            self._draw()
        self._start()

    def update(self, text: str) -> None:
        """New text for the running step; its clock keeps running."""
        with self._lock:
            if self._text is None:
                self._t0 = time.perf_counter()
            self._text = text
            self._draw()
        self._start()

    def clear(self) -> None:
        """End the step: the line is erased, nothing ticks until the next ``step``."""
        with self._lock:
            self._text = None
            self._erase()

    def echo(self, line: str = "", file=None) -> None:
        """Print ``line`` (to stdout unless ``file``) above the status line, which is redrawn."""
        with self._lock:
            self._erase()
            print(line, file=file or self.out or sys.stdout, flush=True)
            self._draw()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self.clear()

    def __enter__(self) -> "StatusLine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- drawing (under the lock) ---------------------------------------------------------------
    def _start(self) -> None:
        if self.enabled and self._thread is None and not self._stop.is_set():
            self._thread = threading.Thread(target=self._tick, name="raybench-status", daemon=True)
            self._thread.start()

    def _tick(self) -> None:
        while not self._stop.wait(TICK_S):
            with self._lock:
                self._frame += 1
                self._draw()

    def _render(self, cols: int = 0) -> str:
        """The line: the text, then the spinner and the step's seconds; on a terminal of ``cols``
        columns the text is shortened so that the line fits one row (``\r`` cannot rewrite a
        wrapped one) and the ticking end stays in view."""
        seconds = time.perf_counter() - self._t0
        tail = f" {FRAMES[self._frame % len(FRAMES)]} {seconds:.0f} s"
        text = self._text
        if cols and len(text) + len(tail) >= cols:
            text = text[:max(0, cols - len(tail) - 4)] + "..."
        return text + tail

    def _draw(self) -> None:
        if not self.enabled or self._text is None:
            return
        line = self._render(_columns(self.stream))
        pad = max(0, self._width - len(line))
        self.stream.write("\r" + line + " " * pad + "\b" * pad)
        self.stream.flush()
        self._width = len(line)

    def _erase(self) -> None:
        if self.enabled and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
            self._width = 0


def _columns(stream) -> int:
    import os

    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, OSError, ValueError):
        return 0


@contextlib.contextmanager
def compiling_kernels(status: StatusLine, doing: str):
    """While the block runs, each numba compile (not a cache load) turns the status line into
    ``"<doing>: compiling kernel <module.function> (<n> compiled; ...)"``, and its end into
    ``"<doing> (<n> kernels compiled)"``. Without numba the block just runs."""
    try:
        from numba.core import event
    except ImportError:
        yield
        return
    state = {"outer": [], "done": 0}

    class _Compiles(event.Listener):
        # A kernel's compile compiles what it calls (raybench's helpers, numba's own overloads)
        # inside it: the line names the outermost, the kernel raybench called, and counts them all.
        def on_start(self, ev):
            func = getattr(ev.data.get("dispatcher"), "py_func", None)
            state["outer"].append(f"{getattr(func, '__module__', '?')}.{getattr(func, '__qualname__', '?')}")
            status.update(f"{doing}: compiling kernel {state['outer'][0]} "
                          f"({state['done']} compiled; not in the kernel cache yet)")

        def on_end(self, ev):
            state["outer"].pop()
            state["done"] += 1
            if not state["outer"]:
                status.update(f"{doing} ({state['done']} kernels compiled)")

    with event.install_listener("numba:compile", _Compiles()):
        yield
