"""harness.store.safe_io and harness.store.lock: writes that cannot be redirected, the run lock."""
from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from harness.errors import UserError
from harness.store import lock, safe_io

ROOT = Path(__file__).resolve().parents[2]


def test_a_write_replaces_a_symlink_at_its_target_and_leaves_the_link_target_alone(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("theirs")
    link = tmp_path / "out.json"
    link.symlink_to(victim)
    safe_io.write_json(link, {"a": 1})
    assert victim.read_text() == "theirs"
    assert not link.is_symlink() and json.loads(link.read_text()) == {"a": 1}


def test_files_honour_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        path = safe_io.write_text(tmp_path / "x.txt", "x")
        npy = safe_io.save_npy(tmp_path / "a.npy", np.arange(3))
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o640
    assert npy.stat().st_mode & 0o777 == 0o640


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    target = safe_io.write_text(tmp_path / "r.json", "old")

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(UserError, match=r"r\.json: cannot write \(No space left on device\)\. Free space"):
        safe_io.write_text(target, "new")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]


def test_object_arrays_are_never_stored(tmp_path):
    with pytest.raises(TypeError, match="object array"):
        safe_io.save_npy(tmp_path / "o.npy", np.array([object()], dtype=object))


def test_ensure_dir_refuses_a_symlinked_folder_inside_the_store(tmp_path):
    store = tmp_path / "store"
    store.mkdir()
    (tmp_path / "elsewhere").mkdir()
    (store / "images").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(UserError, match=r"images: is a symbolic link; raybench writes only into folders of its own"):
        safe_io.ensure_dir(store, "images", "run")
    linked = tmp_path / "linked-store"
    linked.symlink_to(store)  # the store itself may be a link: the user named it
    assert safe_io.ensure_dir(linked, "runs").is_dir()


def test_the_run_lock_is_reentrant_here_and_names_its_holder_to_another_process(tmp_path):
    code = ("import sys; from harness.store import lock\n"
            "try:\n    lock.hold(sys.argv[1], 'second').__enter__()\n"
            "except lock.StoreBusy as e:\n    print(e); sys.exit(3)\n")
    with lock.hold(tmp_path, "20990101T000000Z-a"):
        with lock.hold(tmp_path, "nested"):  # re-entrant: no deadlock on itself
            assert lock.holder(tmp_path)["run_id"] == "20990101T000000Z-a"
        proc = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                              env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=60)
    assert proc.returncode == 3, proc.stderr
    assert f"run 20990101T000000Z-a (pid {os.getpid()} on " in proc.stdout
    # Released: the next holder gets it at once, and the file says nothing stale.
    assert lock.holder(tmp_path) == {}
    with lock.hold(tmp_path, "b"):
        assert lock.holder(tmp_path)["run_id"] == "b"


def test_a_planted_symlink_as_the_lock_file_is_refused(tmp_path):
    (tmp_path / "victim").write_text("x")
    (tmp_path / lock.LOCK_NAME).symlink_to(tmp_path / "victim")
    with pytest.raises(UserError, match="is a symbolic link; a store's lock file must be its own"):
        with lock.hold(tmp_path, "r"):
            pass
    assert (tmp_path / "victim").read_text() == "x"
