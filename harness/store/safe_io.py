"""Writes into a store (or a report) that cannot be redirected, half-done or mis-permissioned.

Every file raybench writes into a folder it shares with other people's files goes through
``atomic_path``: the data is written to a fresh temporary file in the same folder (created with
``O_EXCL`` by ``mkstemp``, so nothing planted can stand in for it), flushed to disk, given the
mode the umask asks for, and ``os.replace``-d over the target. Hence:

- A symlink at the target is replaced, never followed: a store whose ``images/<id>.png`` links
  to someone's file gets a new file of its own, and the link's target is untouched.
- A reader sees the old file or the new one, never half of one; a write that fails (a full disk,
  a killed process) removes its temporary file and leaves the target as it was.
- Files honour the umask (``mkstemp`` alone creates them 0600, whatever the umask says), so a
  store shared through a group-readable folder stays readable by the group.
- A full disk, a quota, a read-only file system or a missing permission is the user's to fix:
  ``UserError`` naming the file and the fix (rows written so far are kept), not a traceback.

``ensure_dir`` makes the folders inside a store and refuses one that is a symbolic link (a
planted ``images -> ~/Pictures`` would otherwise redirect every image written into it). The
store folder itself may be a link: the user chose it.

Rejected: ``open(path, "wb")`` with ``O_NOFOLLOW`` (refuses a link instead of replacing it, and
still leaves a half-written file when the disk fills); writing in place and renaming nothing.
"""
from __future__ import annotations

import contextlib
import errno
import json
import os
import tempfile
import threading
from pathlib import Path
from typing import Any, Iterator

from harness.errors import UserError

TEMP_MARK = ".tmp"  # temporary names: .<name>.<random>.tmp<suffix>
# errno values that mean "the disk or the permissions", the user's to fix, not a bug.
_ENVIRONMENT_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM}
_umask_lock = threading.Lock()


def umask() -> int:
    """The process's umask. Read from /proc where it is shown (no change, no race with threads);
    elsewhere set and restored under a lock."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _umask_lock:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode ``open()`` would give a new file: 0o666 less the umask."""
    return 0o666 & ~umask()


def environment_error(path: str | Path, exc: OSError) -> UserError | None:
    """A UserError for an OSError that is the disk's or the permissions' (None for others)."""
    if exc.errno not in _ENVIRONMENT_ERRNOS:
        return None
    why = os.strerror(exc.errno) if exc.errno else str(exc)
    fix = ("free space on that disk (or raise the quota)" if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
           else "make the folder writable, or write somewhere else with -o")
    return UserError(f"{path}: cannot write ({why}). {fix[0].upper() + fix[1:]}, then run again (with "
                     "--resume for a run: rows written so far are kept).")


@contextlib.contextmanager
def atomic_path(path: str | Path, mode: int | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on a clean exit it replaces ``path`` atomically.

    The temporary name keeps ``path``'s suffix (PIL and numpy choose the format from it). The
    caller writes the temporary file by name; it already exists, empty, created by this process.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMP_MARK + path.suffix, dir=path.parent)
    try:
        os.fchmod(fd, file_mode() if mode is None else mode)
    finally:
        os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        with open(tmp, "rb") as fh:  # the data must be on disk before the rename makes it visible
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        err = environment_error(path, exc)
        if err is not None:
            raise err from None
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: str | Path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | Path, text: str) -> Path:
    return write_bytes(path, text.encode("utf-8"))


def write_json(path: str | Path, data: Any, **dump_kw) -> Path:
    dump_kw.setdefault("indent", 2)
    dump_kw.setdefault("default", str)
    return write_text(path, json.dumps(data, **dump_kw))


def save_npy(path: str | Path, array) -> Path:
    """``np.save`` through ``atomic_path`` (a plain array: never an object array, see the loaders)."""
    import numpy as np

    arr = np.asarray(array)
    if arr.dtype.hasobject:
        raise TypeError(f"{path}: refusing to store an object array (it could only be read with pickle)")
    with atomic_path(path) as tmp:
        np.save(tmp, arr, allow_pickle=False)
    return Path(path)


def ensure_dir(root: str | Path, *parts: str) -> Path:
    """``root/parts...``, created as needed; UserError where one of ``parts`` is a symlink or
    not a folder (``root`` itself may be a link: the user named it)."""
    here = Path(root)
    try:
        here.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        err = environment_error(here, exc)
        if err is not None:
            raise err from None
        raise
    for part in parts:
        here = here / part
        try:
            here.mkdir(exist_ok=True)
        except FileExistsError:
            pass
        except OSError as exc:
            err = environment_error(here, exc)
            if err is not None:
                raise err from None
            raise
        if here.is_symlink() or not here.is_dir():
            what = "a symbolic link" if here.is_symlink() else "not a folder"
            raise UserError(f"{here}: is {what}; raybench writes only into folders of its own inside a "
                            f"store. Remove {here.name} (or move it away) and run again.")
    return here


def remove_stale_temps(folder: str | Path, name: str) -> None:
    """Remove temporary files left for ``name`` by writers that were killed (callers hold the lock
    that serialises writers of ``name``, so none of these is being written now)."""
    folder = Path(folder)
    for pattern in (f".{name}.*{TEMP_MARK}", f".{name}.*{TEMP_MARK}{Path(name).suffix}"):
        for tmp in folder.glob(pattern):
            if tmp.is_file() and not tmp.is_symlink():
                try:
                    tmp.unlink()
                except OSError:
                    pass
