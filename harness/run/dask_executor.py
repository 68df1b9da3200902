"""``raybench run SUITE --executor dask``: the runner's groups of cells as tasks of a Dask cluster.

The unit of work is what the local runner measures together: one group of ``runner.group_cells``
(a scene's reference alone, then up to ``MAX_GROUP`` of its cells measured in interleaved
rounds). Each group is one ``dask.distributed`` task, and on the worker the task calls the very
same ``runner.run_group``: every cell still runs in its own ``harness.run.cell --serve``
subprocess with the same timeout and status rules. A home-made job queue over ssh was not
considered further: Dask already gives resources, placement, worker-loss detection and
SLURM/PBS launchers (dask-jobqueue).

Choices and reasons:
- Timing integrity. Every task asks for the worker resource ``bench=1``; a worker started with
  ``--resources "bench=1"`` therefore runs one timed group at a time, whatever its thread count.
  A cell whose renderer declares ``Capabilities.device == "gpu"`` for its parameters
  (``capabilities_for``, the contract's own word, read through the registry: the harness never
  imports a renderer module by name) also asks for ``gpu=1``; a scene's GPU and CPU cells form
  separate groups so CPU cells never wait for a GPU worker. A renderer whose device is chosen
  at run time (``device: auto``, Mitsuba's ``variant: auto``) is not a GPU cell: it runs
  anywhere and its row's ``device`` says what it ran on. Guessing from parameter names
  (``device: gpu``, ``variant: cuda*``) in the harness was rejected: it would be a second,
  drifting copy of each renderer's knowledge.
- The worker has its own scratch store (``$TMPDIR/raybench-dask/<client store>``): scene
  pickles are cached there between groups, and the files a cell writes (images, FLIP maps)
  travel back in the task's result, so workers need no shared file system with the client.
  Mesh files are the exception: a suite's ``file:`` scenes must exist at the same path on every
  worker (a shared file system, or the same checkout layout).
- The scene's reference group runs first; its reference data (hits, shadow rays, image: the
  ``cache/<scene>/reference-*.npz`` of the local runner) comes back to the client, is kept in
  the client's store, and is sent with each later group of that scene, so every worker traces
  the same shadow rays and compares against the same answer.
- Probes run on the worker, once per renderer per worker process. A cell ``unavailable`` on one
  worker is offered to the workers that have not tried it (and have its resources) before its
  row is stored as ``unavailable``.
- Rows are appended to the store as each task ends, in the client; the run's ``runs/<id>.json``
  lists every worker's machine facts under ``machines`` (by ``machine_id``, the fingerprint
  each row carries).
- Worker loss. The scheduler reschedules the tasks of a worker that dies; each task start is
  logged as an event, and a start that sees two earlier starts of its group does not run it
  again but returns its cells as ``lost`` (so a group is retried once elsewhere, whatever the
  scheduler's ``allowed-failures``). A ``KilledWorker`` error counts the same way. Losing the
  scheduler stops the run with a one-line error; the rows written so far are kept and
  ``--resume`` runs the rest. Ctrl-C stops the client the same way; a group already running on a
  worker finishes there unrecorded (Dask does not stop a running task), and ``--resume`` runs it
  again.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import platform
import signal
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.errors import UserError
from harness.run import config as cfg
from harness.run import runner
from harness.store import safe_io

BENCH = "bench"  # worker resource: one timed group at a time
GPU = "gpu"  # worker resource: the worker has a GPU for renderers that need one
TOPIC = "raybench"  # event topic of task starts
INSTALL_HINT = "unavailable: dask.distributed is not installed, pip install 'raybench[dask]'"
CONNECT_TIMEOUT_S = 10.0
WORKER_WAIT_S = 60.0  # how long a run waits for a first worker with the bench resource (--worker-wait)
MAX_STARTS = 2  # a group's first try and its one retry elsewhere


def import_distributed():
    try:
        import distributed
    except ImportError:
        raise UserError(INSTALL_HINT) from None
    return distributed


def needs_gpu(cell: runner.Cell) -> bool:
    """True when the cell's renderer declares a GPU device for its parameters (see the module docstring)."""
    from harness import registry

    try:
        cls = registry.load_probed(cell.renderer)
        return cls is not None and cls.capabilities_for(cell.params).device == "gpu"
    except Exception:  # an unimportable plugin is probed (and found unavailable) on a worker
        return False


# --------------------------------------------------------------------------- worker side

_WORKER_AVAIL: dict[str, Any] = {}  # renderer -> Availability, per worker process (probed once)
_WORKER_MACHINE: dict[str, Any] = {}


def _worker_machine() -> dict:
    from harness.run import machine

    if not _WORKER_MACHINE:
        facts = machine.describe(opencl=True)
        _WORKER_MACHINE.update(facts, machine_id=machine.fingerprint(facts))
    return dict(_WORKER_MACHINE)


def _scratch(store_key: str) -> Path:
    return Path(tempfile.gettempdir()) / "raybench-dask" / store_key


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    safe_io.write_bytes(path, data)


def _write_in_store(store: Path, rel: str, data: bytes) -> None:
    """A file a worker sent back, written at ``store/rel`` through ``safe_io``: ``rel`` must stay
    inside the store (no absolute path, no ``..``) and its folders must be the store's own."""
    parts = Path(rel).parts
    if not parts or Path(rel).is_absolute() or any(p in ("..", ".", "") for p in parts):
        raise UserError(f"a Dask worker sent back the file {rel!r}, which is not inside the store; "
                        "the workers run another raybench than this client: install the same one.")
    safe_io.write_bytes(safe_io.ensure_dir(store, *parts[:-1]) / parts[-1], data)


def _starts(group_id: str) -> int:
    """Starts of ``group_id`` logged so far (by earlier tries; this one's event may not be in yet)."""
    import distributed

    events = distributed.get_client().get_events(TOPIC)
    return sum(1 for _, msg in events if isinstance(msg, dict) and msg.get("group") == group_id
               and msg.get("event") == "start")


def run_group_task(payload: dict) -> dict:
    """A Dask task: run one group with the local runner in a scratch store; rows, files, reference data."""
    import distributed
    from harness import registry

    worker = distributed.get_worker()
    group_id, suite, cells = payload["group_id"], payload["suite"], payload["cells"]
    earlier = _starts(group_id) + payload.get("deaths", 0)
    worker.log_event(TOPIC, {"event": "start", "group": group_id, "worker": worker.address,
                             "cells": [c.cell_id for c in cells]})
    if earlier >= MAX_STARTS:
        return {"lost": True, "worker": worker.address, "rows": [], "files": {}, "ref": None,
                "deaths": earlier}
    mach = _worker_machine()
    store = _scratch(payload["store_key"])
    store.mkdir(parents=True, exist_ok=True)
    ref_path = runner.ref_cache_path(store, cells[0], suite)
    if cells[0].role == "reference" or payload.get("ref") is None:
        ref_path.unlink(missing_ok=True)  # never a reference left by another run
    else:
        _write_atomic(ref_path, payload["ref"])
    t0 = time.perf_counter()
    rows, files = [], {}
    ended = runner.run_group(cells, suite, store, payload["run_id"], mach["label"], _WORKER_AVAIL,
                              dict(payload.get("triangles") or {}), registry, runner.Progress())
    with contextlib.closing(ended):
        for cell, row in ended:
            row.update(runner.complete_row(row, suite, mach["machine_id"]))
            rows.append(row)
            # Images are written under images/<run_id>/ (cell.image_dir); the client keeps the same path.
            for path in sorted((store / "images" / payload["run_id"]).glob(f"{cell.cell_id}*")):
                files[str(path.relative_to(store))] = path.read_bytes()
                path.unlink()
    ref = None
    if cells[0].role == "reference" and rows and rows[0]["status"] == "ok" and ref_path.exists():
        ref = ref_path.read_bytes()
    return {"lost": False, "worker": worker.address, "machine": mach, "rows": rows, "files": files,
            "ref": ref, "seconds": time.perf_counter() - t0}


# --------------------------------------------------------------------------- client side


@dataclass
class _Group:
    cells: list[runner.Cell]
    gpu: bool
    tried: set[str] = field(default_factory=set)  # workers that answered unavailable
    deaths: int = 0  # tries lost with a worker, as counted by the client (KilledWorker)
    id: str = ""


_SCHEMES = ("tcp", "tls", "inproc", "ucx", "ws", "wss")


def check_address(address: str) -> None:
    """UserError for a scheduler address that cannot be one (before any connection is tried)."""
    import re

    fix = "give it as tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786"
    if not isinstance(address, str) or not address.strip() or any(c.isspace() for c in address):
        raise UserError(f"--scheduler {address!r}: not a Dask scheduler address; {fix}.")
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    if scheme not in _SCHEMES:
        raise UserError(f"--scheduler {address}: unknown scheme {scheme!r} (known: {', '.join(_SCHEMES)}); {fix}.")
    if scheme == "inproc":
        return
    m = re.fullmatch(r"(\[[0-9A-Fa-f:.]+\]|[^:\[\]/]+):(\d+)/?", rest)
    if m is None:
        raise UserError(f"--scheduler {address}: expected HOST:PORT after {scheme}://; {fix}.")
    port = int(m.group(2))
    if not 1 <= port <= 65535:
        raise UserError(f"--scheduler {address}: port {port} is not in 1-65535; {fix}.")


def connect(address: str | None):
    """A ``distributed.Client`` of the scheduler at ``address`` (default: Dask's ``scheduler-address``)."""
    distributed = import_distributed()
    import dask

    address = address or dask.config.get("scheduler-address", None)
    if not address:
        raise UserError("--executor dask needs a scheduler: give --scheduler tcp://HOST:8786 (start one "
                        "with `dask scheduler`, workers with `dask worker tcp://HOST:8786 --resources bench=1`).")
    check_address(address)
    try:
        return distributed.Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except ValueError as exc:  # distributed's own parse of the address
        raise UserError(f"--scheduler {address}: not a Dask scheduler address ({' '.join(str(exc).split())[:200]}); "
                        "give it as tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786.") from None
    except (OSError, TimeoutError) as exc:
        raise UserError(f"--scheduler {address}: cannot reach the Dask scheduler ({type(exc).__name__}: "
                        f"{' '.join(str(exc).split())[:200]}); start it with `dask scheduler` or fix the address.") from None


def _workers(client) -> dict[str, dict]:
    """address -> resources of the workers that can take a group (bench resource)."""
    info = client.scheduler_info(n_workers=-1) if _takes_n_workers(client) else client.scheduler_info()
    return {a: dict(w.get("resources") or {}) for a, w in info.get("workers", {}).items()
            if (w.get("resources") or {}).get(BENCH, 0) >= 1}


def _takes_n_workers(client) -> bool:
    import inspect

    return "n_workers" in inspect.signature(client.scheduler_info).parameters


def _wait_for_bench_workers(client, address: str, wait_s: float) -> dict[str, dict]:
    deadline = time.monotonic() + wait_s
    while True:
        workers = _workers(client)
        if workers:
            return workers
        if time.monotonic() > deadline:
            raise UserError(f"--scheduler {address}: no Dask worker declares the resource {BENCH} after "
                            f"{wait_s:g} s; start workers with `dask worker {address} --resources "
                            f"\"{BENCH}=1\"` (\"{BENCH}=1,{GPU}=1\" on GPU hosts), or wait longer for them "
                            f"with --worker-wait SECONDS.")
        time.sleep(1.0)


def _split_groups(todo: list[runner.Cell], suite: cfg.Suite) -> list[_Group]:
    """``runner.group_cells``, with the GPU cells of a scene in groups of their own."""
    gpu = {c.cell_id: needs_gpu(c) for c in todo}
    out = []
    for group in runner.group_cells(todo, suite):
        for flag in (False, True):
            part = [c for c in group if gpu[c.cell_id] == flag]
            if part:
                out.append(_Group(part, flag))
    return out


def _store_key(store: Path) -> str:
    return hashlib.sha256(f"{platform.node()}:{store.resolve()}".encode()).hexdigest()[:16]


def _final_row(cell: runner.Cell, suite: cfg.Suite, run_id: str, status: str, error: str) -> dict:
    return {"suite": suite.suite, "scene": cell.scene.name, "scene_source": cell.scene.source,
            "renderer": cell.renderer, "label": cell.label, "params": json.dumps(cell.params, sort_keys=True),
            "role": cell.role, "cell_id": cell.cell_id, "run_id": run_id, "started_at": runner.now_iso(),
            "width": suite.rays.primary.width, "height": suite.rays.primary.height, "repeats": suite.repeats,
            "warmup": suite.warmup, "build_repeats": suite.build_repeats, "measure": suite.measure,
            "status": status, "error": error, "notes": "",
            **({"triangles": cell.scene.expected_triangles} if cell.scene.expected_triangles is not None else {})}


def run(suite: cfg.Suite, output: str | Path | None = None, resume: bool = False,
        progress: runner.Progress | None = None, only=None, scheduler: str | None = None,
        worker_wait_s: float | None = None, wait: bool = False, on_wait=None) -> list[dict]:
    """``runner.run`` on a Dask cluster: same arguments, same store, same rows (see the module docstring).
    ``worker_wait_s``: how long to wait for a first worker with the bench resource before the
    run stops with a one-line error (default ``WORKER_WAIT_S``; a cluster whose workers are
    queued by a batch system may need far longer). The client holds the store's run lock like
    the local runner (``wait``, ``on_wait``: ``runner.run``'s)."""
    wait_s = WORKER_WAIT_S if worker_wait_s is None else float(worker_wait_s)
    if not (wait_s >= 0 and wait_s != float("inf")):
        raise UserError(f"--worker-wait {worker_wait_s}: give a number of seconds, 0 or more.")
    from harness.store import lock, results

    store = Path(output) if output is not None else suite.output_dir()
    run_id = runner.new_run_id()
    with lock.hold(store, run_id, wait=wait, on_wait=on_wait):
        results.check(store)  # an unreadable store stops here, before the cluster is asked
        return _run(suite, store, run_id, resume, progress, only, scheduler, wait_s)


def _run(suite: cfg.Suite, store: Path, run_id: str, resume: bool, progress: runner.Progress | None,
         only, scheduler: str | None, wait_s: float) -> list[dict]:
    from concurrent.futures import CancelledError

    distributed = import_distributed()
    from harness.run import machine
    from harness.store import results

    progress = progress or runner.Progress()
    plan = runner.expand(suite)
    done = results.finished_cell_ids(store) if resume else set()
    cells = [c for c in plan.cells if (only is None or only(c))]
    todo = [c for c in cells if c.cell_id not in done]
    client = connect(scheduler)
    address = client.scheduler.address
    mach = machine.describe(opencl=False)
    mach["machine_id"] = machine.fingerprint(mach)
    info = {"run_id": run_id, "suite": suite.suite, "suite_source": suite.source,
            "suite_hash": runner.suite_hash(suite), "suite_file_sha256": runner.file_sha256(suite.source),
            "suite_config": suite.model_dump(mode="json"), "started_at": runner.now_iso(), "finished_at": None,
            "status": "running", "cells_planned": len(cells), "cells_resumed": len(cells) - len(todo),
            "executor": "dask", "scheduler": address, "machine": mach, "machines": {}}
    results.write_run(store, run_id, info)
    rows: list[dict] = []
    counts: dict[str, int] = {}
    in_flight: dict[str, tuple[str, int]] = {}  # group id -> (worker, cells)
    lock = threading.Lock()
    n_workers = [0]  # updated by the main loop: the event handler runs in the client's event loop,
    # where a blocking scheduler query would deadlock

    def _show_in_flight() -> None:
        busy = {w for w, _ in in_flight.values()}
        progress.in_flight(len(busy), max(n_workers[0], len(busy)), sum(n for _, n in in_flight.values()))

    def on_event(event) -> None:
        _, msg = event
        if isinstance(msg, dict) and msg.get("event") == "start":
            with lock:
                in_flight[msg["group"]] = (msg["worker"], len(msg.get("cells") or []))
                _show_in_flight()

    status = "finished"
    previous_term = runner.term_as_interrupt()
    # Dask logs its failed reconnects as tracebacks; a lost scheduler is reported here, in one line.
    quiet = contextlib.ExitStack()
    quiet.enter_context(_quiet_logger("distributed.client"))
    store_key = _store_key(store)
    key_prefix = f"raybench-{run_id}"
    serial = iter(range(1 << 30))
    futures: dict[Any, _Group] = {}
    pending_by_scene: dict[str, list[_Group]] = {}
    ref_data: dict[str, bytes | None] = {}
    triangles: dict[str, int] = {}
    try:
        n_workers[0] = len(_wait_for_bench_workers(client, address, wait_s))
        client.subscribe_topic(TOPIC, on_event)
        progress.start(plan, len(todo))
        ac = distributed.as_completed([], loop=client.loop)

        def submit(group: _Group) -> None:
            scene = group.cells[0].scene
            group.id = f"{key_prefix}-{next(serial)}"
            resources = {BENCH: 1, **({GPU: 1} if group.gpu else {})}
            allowed = [a for a, r in _workers(client).items()
                       if a not in group.tried and all(r.get(k, 0) >= v for k, v in resources.items())]
            for c in group.cells:
                progress.cell_started(c)
            if not allowed:  # it would wait for a worker that may never come
                need = ",".join(f"{k}={v}" for k, v in resources.items())
                err = (f"unavailable: no Dask worker declares {need} — start one with "
                       f"`dask worker {address} --resources \"{need}\"`")
                store_rows([_final_row(c, suite, run_id, "unavailable", err) for c in group.cells])
                if group.cells[0].role == "reference":
                    ref_data[scene.key] = None
                    release_scene(scene.key)
                return
            payload = {"group_id": group.id, "suite": suite, "cells": group.cells, "run_id": run_id,
                       "store_key": store_key, "ref": ref_data.get(scene.key), "deaths": group.deaths,
                       "triangles": {scene.name: triangles[scene.name]} if scene.name in triangles else {}}
            fut = client.submit(run_group_task, payload, key=group.id, resources=resources, pure=False,
                                workers=allowed if group.tried else None, allow_other_workers=False)
            futures[fut] = group
            ac.add(fut)

        def store_rows(new: list[dict]) -> None:
            for row in new:
                cell = by_id[row["cell_id"]]
                results.append(store, [row])
                rows.append(row)
                counts[row["status"]] = counts.get(row["status"], 0) + 1
                if row.get("triangles") is not None:
                    triangles.setdefault(cell.scene.name, int(row["triangles"]))
                progress.cell_done(cell, row)

        def release_scene(scene_key: str) -> None:
            for g in pending_by_scene.pop(scene_key, []):
                submit(g)

        by_id = {c.cell_id: c for c in todo}
        groups = _split_groups(todo, suite)
        for sk in dict.fromkeys(c.scene.key for c in todo):
            ref = runner.ref_cache_path(store, next(c for c in todo if c.scene.key == sk), suite)
            ref_data[sk] = ref.read_bytes() if ref.exists() else None
        for g in groups:
            first = g.cells[0]
            if first.role == "reference":
                submit(g)
            elif any(h.cells[0].role == "reference" and h.cells[0].scene.key == first.scene.key for h in groups):
                pending_by_scene.setdefault(first.scene.key, []).append(g)
            else:
                submit(g)
        for fut in ac:
            group = futures.pop(fut)
            # Asked before taking the lock: the event handler takes it in the client's event loop,
            # which this blocking call needs.
            if client.status == "running":
                n_workers[0] = len(_workers(client))
            with lock:
                in_flight.pop(group.id, None)
                _show_in_flight()
            is_ref = group.cells[0].role == "reference"
            try:
                res = fut.result()
            except CancelledError:
                raise _lost_scheduler(client, address, store, len(rows)) from None
            except distributed.KilledWorker:
                group.deaths = max(group.deaths + 1, _client_starts(client, group.id) + group.deaths)
                if group.deaths < MAX_STARTS:
                    submit(group)
                    continue
                res = {"lost": True, "rows": []}
            except Exception as exc:  # the task itself broke (e.g. another raybench on the worker)
                if client.status != "running":
                    raise _lost_scheduler(client, address, store, len(rows)) from None
                err = f"dask task failed on the worker: {type(exc).__name__}: {' '.join(str(exc).split())[:300]}"
                store_rows([_final_row(c, suite, run_id, "failed", err) for c in group.cells])
                if is_ref:
                    release_scene(group.cells[0].scene.key)
                continue
            if res.get("lost"):
                err = "the Dask worker running this cell died twice (first try and one retry elsewhere)"
                store_rows([_final_row(c, suite, run_id, "lost", err) for c in group.cells])
                if is_ref:
                    release_scene(group.cells[0].scene.key)
                continue
            m = res["machine"]
            info["machines"][m["machine_id"]] = m
            for rel, data in res["files"].items():
                _write_in_store(store, rel, data)
            retry = [r for r in res["rows"] if r["status"] == "unavailable"]
            keep = [r for r in res["rows"] if r["status"] != "unavailable"]
            if retry:
                tried = group.tried | {res["worker"]}
                resources = {BENCH: 1, **({GPU: 1} if group.gpu else {})}
                others = [a for a, r in _workers(client).items()
                          if a not in tried and all(r.get(k, 0) >= v for k, v in resources.items())]
                if others:
                    again = _Group([by_id[r["cell_id"]] for r in retry], group.gpu, tried)
                    submit(again)
                    if is_ref:
                        # The reference is final only once every worker has tried it.
                        store_rows(keep)
                        continue
                else:
                    keep = res["rows"]
            store_rows(keep)
            if is_ref:
                sk = group.cells[0].scene.key
                if res.get("ref") is not None:
                    ref_path = runner.ref_cache_path(store, group.cells[0], suite)
                    _write_atomic(ref_path, res["ref"])
                    ref_data[sk] = res["ref"]
                else:
                    # Never let later cells compare against reference data of an earlier run.
                    runner.ref_cache_path(store, group.cells[0], suite).unlink(missing_ok=True)
                    ref_data[sk] = None
                release_scene(sk)
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    except UserError:
        status = "interrupted"
        raise
    except BaseException as exc:  # the record says the run stopped, and why, not "finished"
        status = "failed"
        info["error"] = " ".join(f"{type(exc).__name__}: {exc}".split())[:500]
        raise
    finally:
        if previous_term is not None:
            signal.signal(signal.SIGTERM, previous_term)
        progress.finish()
        info.update(finished_at=runner.now_iso(), status=status, counts=counts, cells_run=len(rows))
        try:
            results.write_run(store, run_id, info)
        except (OSError, UserError):
            if status == "finished":  # else the error in flight is the one to report
                raise
        with contextlib.suppress(Exception):
            client.cancel(list(futures))
        with contextlib.suppress(Exception):
            client.close(timeout=5)
        quiet.close()
    return rows


@contextlib.contextmanager
def _quiet_logger(name: str):
    import logging

    log = logging.getLogger(name)
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        log.setLevel(level)


def _client_starts(client, group_id: str) -> int:
    try:
        events = client.get_events(TOPIC)
    except Exception:
        return 0
    return sum(1 for _, msg in events if isinstance(msg, dict) and msg.get("group") == group_id
               and msg.get("event") == "start")


def _lost_scheduler(client, address: str, store: Path, n_rows: int) -> UserError:
    return UserError(f"lost the Dask scheduler at {address}: the {n_rows} rows of this run so far are in "
                     f"{store}; run again with --resume once the scheduler and workers are back.")
