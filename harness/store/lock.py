"""The run lock: one run at a time writes a store.

Two runs into one store would interleave their cells, and the images, references and scene
cache one of them writes would be the other's to read. ``hold(store, run_id)`` takes an
exclusive ``flock`` on ``<store>/.run.lock`` for the whole run and writes who holds it (run,
pid, host, start) into the file; a second run finds the lock taken and stops before any work
with one line naming the holder (``StoreBusy``, exit 2), or, with ``wait=True``
(``raybench run --wait``), waits for it to end.

Choices and reasons:
- ``flock`` rather than a lock file's existence: the kernel drops it when the holder dies, even
  by SIGKILL, so a crashed run never leaves the store locked. (On a network file system flock
  may be local to one machine; the store's documentation says so.)
- The lock is re-entrant within one process (the CLI takes it around an executor that may take
  it again): a second ``flock`` on a new descriptor would block on itself.
- The descriptor is not inherited by the cell processes (Python opens files non-inheritable),
  so a cell that outlives its run cannot keep the store locked.
- The lock file is opened with ``O_NOFOLLOW``: a planted symlink is refused, not followed.
- Appends to ``cells.parquet`` keep their own short lock (``harness.store.results.append``):
  the paired gate and the Dask executor append from several threads of one run.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import fcntl
import json
import os
import socket
import threading
from pathlib import Path
from typing import Callable, Iterator

from harness.errors import UserError
from harness.store import safe_io

LOCK_NAME = ".run.lock"
_held: dict[str, int] = {}  # resolved store path -> re-entry depth, this process
_held_guard = threading.Lock()


class StoreBusy(UserError):
    """Another run holds the store's lock."""


def holder(store: str | Path) -> dict:
    """What the lock file says about its holder ({} when nothing readable)."""
    try:
        text = (Path(store) / LOCK_NAME).read_text(errors="replace")
        info = json.loads(text) if text.strip() else {}
        return info if isinstance(info, dict) else {}
    except (OSError, ValueError):
        return {}


def _describe(info: dict) -> str:
    if not info:
        return "another run (it has not said which yet)"
    return (f"run {info.get('run_id', '?')} (pid {info.get('pid', '?')} on {info.get('host', '?')}, "
            f"since {info.get('since', '?')})")


def _open(path: Path) -> int:
    try:
        return os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, safe_io.file_mode())
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise UserError(f"{path}: is a symbolic link; a store's lock file must be its own. Remove "
                            "it and run again.") from None
        err = safe_io.environment_error(path, exc)
        if err is not None:
            raise err from None
        raise


@contextlib.contextmanager
def hold(store: str | Path, run_id: str, wait: bool = False,
         on_wait: Callable[[str], None] | None = None) -> Iterator[None]:
    """Hold ``store``'s run lock for the block (see the module docstring).

    wait : block until the holder ends instead of raising StoreBusy.
    on_wait : called once with the holder's description before blocking.
    """
    store = Path(store)
    key = str(store.resolve())
    with _held_guard:
        if key in _held:
            _held[key] += 1
            reentered = True
        else:
            reentered = False
    if reentered:
        try:
            yield
        finally:
            with _held_guard:
                _held[key] -= 1
        return
    safe_io.ensure_dir(store)
    path = store / LOCK_NAME
    fd = _open(path)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            who = _describe(holder(store))
            if not wait:
                raise StoreBusy(f"{store}: another run is writing this store: {who}. Wait for it to "
                                "finish and run again, pass --wait to queue behind it, or write to "
                                "another folder with -o.") from None
            if on_wait is not None:
                on_wait(who)
            fcntl.flock(fd, fcntl.LOCK_EX)
        info = {"run_id": run_id, "pid": os.getpid(), "host": socket.gethostname(),
                "since": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode(), 0)
        with _held_guard:
            _held[key] = 1
        try:
            yield
        finally:
            with _held_guard:
                _held.pop(key, None)
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
