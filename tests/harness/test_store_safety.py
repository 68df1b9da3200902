"""What a store, a mesh or a plugin cannot do to the user running raybench (docs/security.md).

One test (or a few) per case of the table in docs/security.md, each through the command line a
user types: a planted pickle in a copied store is never executed, a changed mesh is traced
afresh, ``report -o`` removes only its own files, writes replace planted symlinks, a plugin that
exits or crashes at import cannot silence a run, corrupt stores are one line and exit 2 with a
truthful run record, bounds are checked before any work, a second run into a store stops (or
waits), images are named per run with the umask's modes, and float32 damage far from the origin
is reported. Every run is the oracle on an 8x8 cornell box, so each costs a few seconds.
"""
from __future__ import annotations

import errno
import gzip
import hashlib
import json
import os
import pickle
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from harness import cli
from harness.run import config, runner
from harness.store import lock, results

ROOT = Path(__file__).resolve().parents[2]

SUITE = """\
suite: safety
repeats: 1
warmup: 0
build_repeats: 1
reference: oracle
rays: {primary: {width: 8, height: 8}}
scenes: [SCENES]
renderers: [RENDERERS]
"""


def write_suite(folder: Path, scenes: str = "{name: c, generator: cornell}", renderers: str = "{name: oracle}",
                name: str = "s.yaml") -> Path:
    path = folder / name
    path.write_text(SUITE.replace("SCENES", scenes).replace("RENDERERS", renderers))
    return path


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def one_line_error(err: str) -> str:
    """The CLI's one line for a UserError (and nothing else on stderr)."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("raybench: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def base_store(tmp_path_factory):
    """One finished run of the tiny suite; tests copy it (``copied``) and change the copy."""
    folder = tmp_path_factory.mktemp("base")
    suite = write_suite(folder)
    store = folder / "store"
    assert cli.main(["run", str(suite), "-o", str(store), "-q"]) == 0
    return suite, store


@pytest.fixture
def copied(base_store, tmp_path):
    suite, store = base_store
    dst = tmp_path / "store"
    shutil.copytree(store, dst, symlinks=True)
    (dst / lock.LOCK_NAME).unlink(missing_ok=True)
    return write_suite(tmp_path), dst


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# --------------------------------------------------------------------------- case 1: no code from a store


class Planted:
    """Unpickling this runs ``touch MARKER``: what a hostile scene.pkl in a shared store does."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_planted_pickle_in_a_copied_store_is_never_executed(base_store, tmp_path, capsys):
    suite_path, store = base_store
    assert not list(store.rglob("*.pkl")), "the scene cache holds no pickle"
    assert list(store.glob("cache/*/scene/vertices.npy")), "the cache is .npy arrays"
    copy = tmp_path / "copy"
    shutil.copytree(store, copy)
    (copy / lock.LOCK_NAME).unlink(missing_ok=True)
    marker = tmp_path / "pwned"
    evil = pickle.dumps(Planted(marker))
    suite = config.load_suite(suite_path)
    for sp in runner.expand(suite).scenes:
        # Where raybench before content keys read its pickled scene, and where it reads now.
        for key in {sp.key, sp.ident}:
            (copy / "cache" / key).mkdir(parents=True, exist_ok=True)
            (copy / "cache" / key / "scene.pkl").write_bytes(evil)
    for folder in copy.glob("cache/*/scene"):
        for name in ("vertices", "faces", "albedo"):  # object arrays: loading them means unpickling
            np.save(folder / f"{name}.npy", np.array([Planted(marker)], dtype=object), allow_pickle=True)
    for ref in copy.glob("cache/*/reference-*.npz"):
        np.savez(ref, t=np.array([Planted(marker)], dtype=object))
    # --resume keeps the reference row, so naive's new cell reads the planted reference data too.
    two = write_suite(tmp_path, renderers="{name: oracle}, {name: naive}")
    rc, out, err = run_cli(capsys, "run", two, "-o", copy, "--resume", "-q")
    assert rc == 0, out + err
    assert not marker.exists(), "a planted pickle ran"
    row = results.latest(results.load(copy)).set_index("renderer").loc["naive"]
    assert row["status"] == "ok" and row["triangles"] == 30  # the scene was built again, not read
    assert "does not read as reference data" in row["notes"]


# --------------------------------------------------------------------------- case 2: keyed by content


def test_a_mesh_replaced_under_its_path_is_traced_afresh(tmp_path, capsys):
    mesh = tmp_path / "m.ply"
    mesh.write_bytes(trimesh.creation.icosphere(1).export(file_type="ply"))  # 80 triangles
    suite = write_suite(tmp_path, scenes="{name: m, file: m.ply}")
    store = tmp_path / "st"
    assert run_cli(capsys, "run", suite, "-o", store, "-q")[0] == 0
    mesh.write_bytes(trimesh.creation.icosphere(2).export(file_type="ply"))  # 320 triangles, same path
    assert run_cli(capsys, "run", suite, "-o", store, "-q")[0] == 0  # no --resume
    df = results.load(store).sort_values("started_at")
    assert df["triangles"].tolist() == [80, 320]
    assert len(list(store.glob("cache/*/scene"))) == 2  # one cache entry per content


# --------------------------------------------------------------------------- case 3: reports own their files


def test_report_into_a_folder_that_is_not_its_own_refuses_and_deletes_nothing(copied, tmp_path, capsys, monkeypatch):
    _, store = copied
    here = tmp_path / "here"
    (here / "images").mkdir(parents=True)
    (here / "charts").mkdir()
    (here / "images" / "holiday.jpg").write_bytes(b"jpeg")
    (here / "charts" / "q3.csv").write_text("q3\n")
    (here / "README.md").write_text("mine\n")
    monkeypatch.chdir(here)
    rc, _, err = run_cli(capsys, "report", store, "-o", ".")
    assert rc == 2
    assert "not empty and holds no raybench report" in one_line_error(err) and "--force" in err
    assert (here / "images" / "holiday.jpg").read_bytes() == b"jpeg"
    assert (here / "charts" / "q3.csv").read_text() == "q3\n" and (here / "README.md").read_text() == "mine\n"
    assert not (here / "index.html").exists()
    # --force writes the report beside them and still removes nothing that is not its own ...
    assert run_cli(capsys, "report", store, "-o", ".", "--force")[0] == 0
    assert (here / "images" / "holiday.jpg").exists() and (here / "charts" / "q3.csv").exists()
    assert (here / "index.html").exists()
    # ... and regenerating it, now a report of its own, still keeps them.
    assert run_cli(capsys, "report", store, "-o", ".")[0] == 0
    assert (here / "images" / "holiday.jpg").exists() and (here / "charts" / "q3.csv").exists()


def test_report_never_writes_into_a_store(copied, capsys):
    _, store = copied
    before = {p: digest(p) for p in store.rglob("*") if p.is_file()}
    for out in (store, store / "images"):
        for force in ((), ("--force",)):
            rc, _, err = run_cli(capsys, "report", store, "-o", out, *force)
            assert rc == 2 and "a report never writes into a store" in one_line_error(err)
    assert {p: digest(p) for p in store.rglob("*") if p.is_file()} == before


# --------------------------------------------------------------------------- case 4: writes are not redirected


def test_store_writes_replace_planted_symlinks_instead_of_following_them(copied, tmp_path, capsys, monkeypatch):
    suite, store = copied
    victims = tmp_path / "victims"
    victims.mkdir()
    row = results.load(store).iloc[-1]
    targets = []
    fixed = "20990101T000000Z-fixed0"
    monkeypatch.setattr(runner, "new_run_id", lambda: fixed)
    # The image paths a run writes: this run's folder, and the flat layout raybench used to write.
    for folder in (store / "images" / fixed, store / "images"):
        folder.mkdir(exist_ok=True)
        for suffix in (".png", ".npy", "_flip.png", "_flip.npy"):
            victim = victims / f"{folder.name}{suffix}"
            victim.write_bytes(b"someone else's file")
            link = folder / f"{row['cell_id']}{suffix}"
            link.unlink(missing_ok=True)
            link.symlink_to(victim)
            targets.append((link, victim))
    run_record = victims / "run.json"
    run_record.write_text("{}")
    (store / "runs" / f"{fixed}.json").symlink_to(run_record)
    rc, out, err = run_cli(capsys, "run", suite, "-o", store, "-q")
    assert rc == 0, out + err
    for _, victim in targets:
        assert victim.read_bytes() == b"someone else's file"
    assert run_record.read_text() == "{}"
    assert not (store / "runs" / f"{fixed}.json").is_symlink()
    new = results.load(store).iloc[-1]
    assert (store / new["image"]).is_file() and not (store / new["image"]).is_symlink()


def test_a_store_folder_that_is_a_symlink_is_refused_before_any_work(copied, tmp_path, capsys):
    suite, store = copied
    elsewhere = tmp_path / "pictures"
    elsewhere.mkdir()
    shutil.rmtree(store / "images")
    (store / "images").symlink_to(elsewhere)
    rc, _, err = run_cli(capsys, "run", suite, "-o", store, "-q")
    assert rc == 2 and "images: is a symbolic link" in one_line_error(err)
    assert list(elsewhere.iterdir()) == []
    assert len(results.load(store)) == 1  # no cell ran


# --------------------------------------------------------------------------- case 5: plugins cannot silence a run


def _cli_subprocess(*argv, extra: str = "", timeout: float = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), RAYBENCH_EXTRA_RENDERERS=extra)
    return subprocess.run([sys.executable, "-m", "harness.cli", *map(str, argv)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


PLUGINS = ("exits=tests.harness.plugin_exits_at_import:ExitsAtImport;"
           "segv=tests.harness.plugin_segfaults_at_import:SegfaultsAtImport")


def test_a_plugin_that_exits_or_crashes_at_import_is_unavailable_and_the_run_goes_on(tmp_path):
    suite = write_suite(tmp_path, renderers="{name: oracle}, {name: exits}, {name: segv}")
    store = tmp_path / "st"
    proc = _cli_subprocess("run", suite, "-o", store, "-q", "--strict", extra=PLUGINS)
    assert proc.returncode == 1, proc.stdout + proc.stderr  # --strict: unavailable renderers fail the run
    assert "Traceback" not in proc.stderr
    rows = results.load(store).set_index("renderer")
    assert rows.loc["oracle", "status"] == "ok"
    assert rows.loc["exits", "status"] == "unavailable" and rows.loc["segv", "status"] == "unavailable"
    assert "import exited (SystemExit: 0)" in rows.loc["exits", "error"]
    assert "crashed while importing the plugin (killed by SIGSEGV" in rows.loc["segv", "error"]
    named = [ln for ln in proc.stdout.splitlines() if ln.startswith("unavailable (--strict): ")]
    assert len(named) == 2 and any("exits:" in ln for ln in named) and any("segv:" in ln for ln in named)
    # The same suite without --strict: the run goes on and exits 0.
    assert _cli_subprocess("run", suite, "-o", tmp_path / "st2", "-q", extra=PLUGINS).returncode == 0


def test_renderers_lists_a_plugin_that_exits_at_import_with_its_reason():
    proc = _cli_subprocess("renderers", "-v", extra=PLUGINS)
    assert proc.returncode == 0, proc.stderr
    assert "exits" in proc.stdout and "import exited" in proc.stdout
    assert "segv" in proc.stdout and "SIGSEGV" in proc.stdout
    assert "oracle" in proc.stdout  # the rest of the table is there


# --------------------------------------------------------------------------- case 6: corrupt stores


def _damage(store: Path, how: str) -> None:
    path = store / results.CELLS
    if how == "truncated":
        path.write_bytes(path.read_bytes()[:100])
    else:
        path.write_bytes(b"garbage " * 64)


@pytest.mark.parametrize("how", ["truncated", "garbage"])
def test_a_corrupt_store_is_one_line_and_exit_2_from_every_command(copied, tmp_path, capsys, how):
    suite, store = copied
    good = tmp_path / "good"
    shutil.copytree(store, good)
    _damage(store, how)
    records = sorted((store / "runs").iterdir())
    for argv in (["show", store], ["report", store, "-o", tmp_path / "rep"],
                 ["gate", store, "--baseline", good], ["gate", good, "--baseline", store],
                 ["baseline", store, "-o", tmp_path / "b.json"], ["run", suite, "-o", store, "-q"]):
        rc, _, err = run_cli(capsys, *argv)
        assert rc == 2, (argv, err)
        assert f"{store / results.CELLS}: not a readable results table" in one_line_error(err), argv
    assert sorted((store / "runs").iterdir()) == records  # the refused run wrote no record


def test_a_full_disk_mid_run_is_one_line_and_the_run_record_says_failed(copied, capsys, monkeypatch):
    suite, store = copied

    def full(table, where, *a, **k):
        Path(where).write_bytes(b"half")  # what a full disk leaves: part of the file
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(results.pq, "write_table", full)
    before = digest(store / results.CELLS)
    rc, _, err = run_cli(capsys, "run", suite, "-o", store, "-q")
    assert rc == 2 and "cannot write (No space left on device)" in one_line_error(err)
    assert digest(store / results.CELLS) == before  # the table is the one before the run
    records = [json.loads(p.read_text()) for p in (store / "runs").glob("*.json")]
    last = max(records, key=lambda r: r["started_at"])
    assert last["status"] == "failed" and "No space left on device" in last["error"]
    assert last["cells_run"] == 0
    assert not [p for p in store.rglob("*") if ".tmp" in p.name]  # no half-written temporaries


# --------------------------------------------------------------------------- case 7: bounds before work


def test_a_compressed_mesh_past_the_cap_is_refused_before_any_cell(tmp_path, capsys):
    body = "# padding\n" * (400 << 10) + trimesh.creation.box().export(file_type="obj")
    (tmp_path / "bomb.obj.gz").write_bytes(gzip.compress(body.encode(), compresslevel=9))
    suite = write_suite(tmp_path, scenes="{name: b, file: bomb.obj.gz}")
    rc, _, err = run_cli(capsys, "run", suite, "-o", tmp_path / "st", "-q", "--max-decompressed-mb", "1")
    assert rc == 2
    assert "bomb.obj.gz: inflates to 4 MiB (its gzip trailer), more than the cap on a compressed mesh (1 MiB)" \
        in one_line_error(err)
    assert not (tmp_path / "st" / results.CELLS).exists()
    assert run_cli(capsys, "run", suite, "-o", tmp_path / "st", "-q", "--max-decompressed-mb", "8")[0] == 0


@pytest.mark.parametrize("rays, scenes, what", [
    ("{primary: {width: 100000, height: 100000}}", "{name: c, generator: cornell}", "10,000,000,000 rays"),
    ("{primary: {width: 8, height: 8}}", "{name: b, generator: blob, triangles: 100000000000}",
     "100,000,000,000 triangles"),
])
def test_a_cell_that_cannot_fit_in_memory_is_refused_by_list_and_run(tmp_path, capsys, rays, scenes, what):
    suite = write_suite(tmp_path, scenes=scenes)
    suite.write_text(suite.read_text().replace("{primary: {width: 8, height: 8}}", rays))
    for argv in (["list", suite], ["run", suite, "-o", tmp_path / "st", "-q"]):
        rc, _, err = run_cli(capsys, *argv)
        assert rc == 2 and what in one_line_error(err) and "available" in err, argv
    assert not (tmp_path / "st").exists()


@pytest.mark.timeout(60)
def test_a_mesh_that_is_not_a_regular_file_is_refused_before_any_cell(tmp_path, capsys):
    os.mkfifo(tmp_path / "pipe.ply")
    suite = write_suite(tmp_path, scenes="{name: p, file: pipe.ply}")
    rc, _, err = run_cli(capsys, "run", suite, "-o", tmp_path / "st", "-q")
    assert rc == 2 and "pipe.ply: is a FIFO, not a regular mesh file" in one_line_error(err)


# --------------------------------------------------------------------------- case 8: one run at a time


def test_a_second_run_into_a_held_store_exits_2_naming_the_holder(copied, capsys):
    suite, store = copied
    with lock.hold(store, "20990101T000000Z-holder"):
        # The lock is re-entrant within one process; a second process is what it stops.
        proc = _cli_subprocess("run", suite, "-o", store, "-q", timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    line = one_line_error(proc.stderr)
    assert f"pid {os.getpid()}" in line and "run 20990101T000000Z-holder" in line and "--wait" in line
    assert len(results.load(store)) == 1


def test_run_wait_queues_behind_the_holder(copied):
    suite, store = copied
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    held = threading.Event()
    release = threading.Event()

    def holder():
        with lock.hold(store, "20990101T000000Z-first"):
            held.set()
            release.wait(120)

    t = threading.Thread(target=holder)
    t.start()
    held.wait(10)
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "run", str(suite), "-o", str(store), "-q",
                             "--wait"], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()  # said before it blocks
        assert line.startswith("waiting: the store is held by run 20990101T000000Z-first"), line
        time.sleep(0.5)
        assert proc.poll() is None  # still waiting
        release.set()
        out, err = proc.communicate(timeout=120)
    finally:
        release.set()
        t.join()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out + err
    assert len(results.load(store)) == 2


# --------------------------------------------------------------------------- case 9: images per run, modes


def test_each_row_keeps_the_image_its_run_wrote_and_files_honour_the_umask(tmp_path, capsys):
    suite = write_suite(tmp_path)
    store = tmp_path / "st"
    old = os.umask(0o022)
    try:
        assert run_cli(capsys, "run", suite, "-o", store, "-q")[0] == 0
        first = results.load(store).iloc[0]
        kept = digest(store / first["image"])
        assert run_cli(capsys, "run", suite, "-o", store, "-q")[0] == 0
    finally:
        os.umask(old)
    df = results.load(store)
    assert df["cell_id"].nunique() == 1 and df["run_id"].nunique() == 2
    assert df["image"].nunique() == 2  # one image per run
    assert digest(store / first["image"]) == kept  # the first row's image is still the one it measured
    for row in df.itertuples():
        assert Path(row.image).parts[:2] == ("images", row.run_id)
    for path in [store / results.CELLS, *store.glob("runs/*.json"), *store.glob("images/*/*.png")]:
        assert path.stat().st_mode & 0o777 == 0o644, path


# --------------------------------------------------------------------------- case 10: precision is reported


def test_a_mesh_far_from_the_origin_says_what_float32_rounding_did(tmp_path, capsys):
    suite = write_suite(tmp_path, scenes="{name: far, generator: 'hardcase:sphere_t1e7'}")
    rc, out, err = run_cli(capsys, "run", suite, "-o", tmp_path / "st", "-q")
    assert rc == 0, out + err
    row = results.load(tmp_path / "st").iloc[0]
    assert row["degenerate_f32"] > 0 and row["offset_extent"] > 1e4
    assert "float32 precision:" in row["notes"]
    lines = [ln for ln in out.splitlines() if ln.startswith("precision: far: ")]
    assert len(lines) == 1 and f"{int(row['degenerate_f32'])} of {int(row['triangles'])} triangles" in lines[0]


def test_the_hard_case_suite_has_a_far_from_origin_family():
    suite = config.load_suite(ROOT / "configs" / "hardcases.yaml")
    far = [s.name for s in suite.scenes if s.generator and s.generator.startswith("hardcase:sphere_t1e")]
    assert {"sphere_t1e3", "sphere_t1e5", "sphere_t1e7"} <= set(far)


# --------------------------------------------------------------------------- every input, one line


@pytest.mark.parametrize("argv, expected", [
    (["run", "SUITE", "--scene", "nope"], "--scene nope: not a scene of"),
    (["run", "SUITE", "--renderer", "nope"], "--renderer nope: not a renderer of"),
    (["run", "SUITE", "--max-decompressed-mb", "0"], "--max-decompressed-mb 0: give the most"),
    (["run", "SUITE", "--max-decompressed-mb", "nan"], "--max-decompressed-mb nan: give the most"),
    (["run", "SUITE", "--executor", "dask", "--scheduler", "tcp://127.0.0.1:99999"], "port 99999 is not in 1-65535"),
    (["run", "SUITE", "--executor", "dask", "--scheduler", "udp://x:1"], "unknown scheme 'udp'"),
    (["render", "--scene", "cornell", "--width", "0", "-o", "x.png"], "--width 0: give a number of pixels"),
    (["gate", "STORE", "--baseline", "STORE", "--alpha", "2"], "--alpha: expected a significance level"),
])
def test_every_option_and_input_file_out_of_range_is_one_line(tmp_path, capsys, argv, expected):
    pytest.importorskip("distributed") if "dask" in argv else None
    suite = write_suite(tmp_path)
    (tmp_path / "b.json").write_bytes(b"\xff\xfe not utf-8")
    subs = {"SUITE": suite, "STORE": tmp_path / "st", "BASELINE": tmp_path / "b.json"}
    rc, _, err = run_cli(capsys, *[subs.get(a, a) for a in argv])
    assert rc == 2 and expected in one_line_error(err)
    assert not (tmp_path / "st" / results.CELLS).exists()


@pytest.mark.parametrize("content, expected", [
    (b"\xff\xfe not utf-8", "not a baseline JSON file"),
    (b'{"format": 1, "cells": []}', "'cells' is list, not an object of cells"),
    (b'{"format": 1, "cells": {"x": {"status": "ok", "timing": {"trace_s": ["fast"]}}}}',
     "cell 'x': timing 'trace_s' is not a list of seconds"),
])
def test_a_baseline_file_that_raybench_did_not_write_is_one_line(copied, tmp_path, capsys, content, expected):
    _, store = copied
    (tmp_path / "b.json").write_bytes(content)
    rc, _, err = run_cli(capsys, "gate", store, "--baseline", tmp_path / "b.json")
    assert rc == 2 and expected in one_line_error(err)
