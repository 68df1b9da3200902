"""The runner: expand a suite into cells, run each in its own process, append rows to the store.

Choices and reasons:
- A cell is (scene, renderer, params, ray set). Sweeps (list-valued params) expand to the
  cartesian product; a ``decimate`` list expands to one scene per target.
- A ``lod`` list expands to one scene per level of detail, the full mesh (level 1, added when
  the list lacks it: every level is compared with its image) first under the entry's own
  name, then ``<name>@lod<fraction>`` from finest to coarsest. Each level is a scene of its
  own (own reference, own agreement columns: each renderer is still checked on the mesh it
  traced), and every cell of every level also compares its image with the full level's
  reference image (``lod_psnr``, ``lod_flip_mean``): that is the error the coarser mesh costs.
  Levels are decimated after the full mesh is framed, so all share its camera. The levels'
  reference cells run first (full level first), then each renderer configuration's cells
  across all levels, measured together in rounds: what a level saves is a ratio between
  levels of one renderer, so those are the cells that share the machine's drift (grouping by
  level, as other scenes are, would interleave renderers instead and time the levels apart).
- The ray set is
  ``primary`` (the camera's rays and their shadow rays: timing, image, agreement) or one of the
  suite's ``rays.sets`` (``harness.run.raysets``): every renderer traces the set's rays and is
  compared with the reference on them, with timings and counters but no shadow rays or image.
  A ray set's cells come after the scene's primary cells, with a reference cell of their own
  (its hits are the set's reference); the scene is built once and cached for all of them.
- Cells run scene by scene, the reference cell first: it writes the scene's reference data
  (hits, shadow rays, occlusion, image) to ``cache/<scene_key>/`` and every later cell of the
  scene loads it, so all renderers trace the same rays and are compared against the same answer.
  ``scene_key`` is the scene's content key (``harness.run.scene_cache.content_key``: the mesh
  file's bytes, the generator's code), so a mesh replaced under its old path is built and
  referenced afresh; a cell's ``cell_id`` keeps the recipe's key (``ScenePlan.ident``).
- A run holds its store's run lock (``harness.store.lock``) from before its first cell to its
  run record's last write: a second run into the store stops with one line naming the holder,
  or waits (``wait=True``). The store is checked readable before any work
  (``harness.store.results.check``), and the run record's ``status`` says how the run ended:
  ``finished``, ``interrupted`` or ``failed`` (with ``error``).
  If the reference renderer is not listed among the suite's renderers with default parameters,
  a reference cell is added (and stored like any other, with ``role = reference``).
- One worker process per cell (``python -m harness.run.cell --serve``), started in a process
  group of its own (``start_new_session``) so that Ctrl-C reaches only the runner and a timeout
  kills the cell's whole process group. The child's ``PYTHONPATH`` carries the runner's ``sys.path``: a cell imports exactly
  what the runner could (plugins registered from a test folder included).
- ``measure: rounds`` (the default): the cells of one scene after its reference (at most
  ``MAX_GROUP`` at a time) are set up one after the other (scene, builds, warmup — never two
  builds at once), then their timed repeats are taken in interleaved rounds, A B C A B C …,
  each worker after a ``settle_s`` pause and one untimed warm call. A ratio between two
  renderers of one run then shares every drift of the machine, as a benchmark script's does;
  the pause lets the previous worker's thread pool stop spinning (numba's, Dr.Jit's and
  Embree's pools spin for a while after a parallel region, and a call made meanwhile runs on
  busy cores). Checked by reading an idle worker's own CPU time after a call (os.times): the
  pools of kd-cpu and bvh-cpu (numba, OpenMP), Embree's and Dr.Jit's stop spinning well within
  the default pause, so passive wait policies (OMP_WAIT_POLICY, KMP_BLOCKTIME) were not set:
  they would slow the next parallel region's start for nothing. What other processes do use
  during a cell's timed repeats is stored per cell (``others_cpu_frac``), and a cell past the
  bounds of ``harness.analyze.quality`` takes extra rounds (noisy cells only, interleaved among
  themselves) up to ``max_repeats`` before it is stored ``noisy``.
  ``measure: cells`` drives one worker at a time, all its repeats in a row.
  The reference cell always runs alone and first: every other cell needs its shadow rays.
- A cell's ``timeout_s`` bounds the time its worker spends answering (setup, its repeats,
  finish), not the time it waits for the other workers of its round.
- Status: ``ok``; ``failed`` (the cell raised; error = the exception); ``crashed`` (the process
  died without a result: signal or exit code); ``timeout`` (killed after ``timeout_s``);
  ``skipped`` (scene larger than the renderer's ``max_triangles``); ``unavailable`` (the
  registry's probe said no, once per renderer per run). Every status is a row.
- Rows are appended one cell at a time, as each cell ends (``harness.store.results.append`` is atomic), so killing the
  run loses at most the cell in flight. ``resume=True`` skips every cell whose ``cell_id``
  already has a row, whatever its status; delete the rows (or the store) to retry failures.
- Ctrl-C or SIGTERM: the cell in flight is killed and not recorded, ``runs/<run_id>.json`` is
  marked ``interrupted``, and KeyboardInterrupt propagates (the CLI exits 130). If the runner is
  killed outright (SIGKILL), each cell asked Linux to kill it too (PR_SET_PDEATHSIG), so a
  hanging cell never outlives its run.
The runner knows no renderer: names come from the suite and go to the registry.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import itertools
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from harness.run import config as cfg
from harness.run import scene_cache
from harness.run.cell import CellSpec
from harness.run.environment import child_env
from scenes import library
from harness.errors import UserError

STDERR_TAIL_LINES = 30
STDERR_TAIL_CHARS = 4000
# Workers measured together in rounds. Each holds its scene and structure in memory and a
# thread pool; the cap keeps a 15-point depth sweep on a large mesh within a small machine.
MAX_GROUP = 8


@dataclass(frozen=True)
class ScenePlan:
    """One scene of the matrix: how to build it and where its triangles come from."""

    name: str
    entry: str  # the YAML scene entry it comes from (decimate targets share one)
    build: dict[str, Any]  # build_scene kwargs (+ "decimate" target)
    source: str  # scene_source column
    expected_triangles: int | None  # known before building (generator triangles, decimate target)
    key: str  # cache key: the recipe's key and what the scene is made of (scene_cache.content_key)
    lod: float | None = None  # level of detail: fraction of the entry's triangles (None: no lod)
    lod_of: str | None = None  # the entry's name: the scene whose full level every level is compared with
    lod_full_key: str | None = None  # cache key of that full level (where its reference image is)
    ident: str = ""  # hash of the build recipe and the ray set: what cell ids are made of


@dataclass(frozen=True)
class Cell:
    scene: ScenePlan
    renderer: str
    params: dict[str, Any]  # the full validated parameters (defaults filled)
    given: dict[str, Any]  # the parameters the suite set (the sweep point)
    label: str
    role: str  # "reference" | "cell"
    max_triangles: int | None
    cell_id: str
    timeout_s: float | None = None  # the renderer entry's override of the suite's timeout_s
    ray_set: dict[str, Any] | None = None  # a rays.sets entry (kind, count, seed); None = primary

    @property
    def ray_set_name(self) -> str:
        """The ``ray_set`` column: ``primary`` or the set's kind."""
        return "primary" if self.ray_set is None else str(self.ray_set["kind"])

    @property
    def title(self) -> str:
        tail = "" if self.ray_set is None else f" / {self.ray_set_name} rays"
        return f"{self.scene.name} / {self.label}{tail}"


@dataclass
class Plan:
    suite: cfg.Suite
    scenes: list[ScenePlan]
    cells: list[Cell] = field(default_factory=list)


def _hash(obj: Any, n: int = 16) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:n]


def _scene_plans(suite: cfg.Suite) -> list[ScenePlan]:
    rays = cfg.rays_key(suite.rays)
    plans = []
    for s in suite.scenes:
        recipe = {"generator": s.generator, "file": s.file, "triangles": s.triangles, "seed": s.seed,
                  "params": dict(s.params)}
        if s.file is not None:
            path = cfg.resolve_scene_file(suite, s.file)
            if path.exists():
                build = {"file": str(path), "seed": s.seed, "params": dict(s.params)}
                if suite.max_decompressed_bytes is not None:
                    build["max_decompressed_bytes"] = suite.max_decompressed_bytes
                if s.triangles is not None:  # for a file, a triangle count means decimation
                    build["decimate"] = s.triangles
                source = f"file:{s.file}"
            else:  # config validation guarantees a fallback here
                fb = s.fallback
                build = {"generator": fb.generator, "triangles": fb.triangles, "seed": fb.seed,
                         "params": dict(fb.params)}
                source = f"fallback:{fb.generator}"
                recipe["fallback"] = fb.model_dump()
        else:
            build = {"generator": s.generator, "triangles": s.triangles, "seed": s.seed,
                     "params": dict(s.params)}
            source = f"generator:{s.generator}"
        if s.lod is not None:
            plans += _lod_plans(suite, s, build, source, recipe, rays)
            continue
        targets = s.decimate or [None]
        for target in targets:
            b = dict(build, name=s.name if target is None else f"{s.name}-{target}",
                     base_dir=str(Path(suite.base_dir).resolve()))
            expected = s.triangles if (s.generator is not None or "decimate" in build) else None
            if expected is None and s.generator is not None:
                expected = library.fixed_triangles(s.generator)
            if target is not None:
                if source.startswith("fallback:"):
                    # A stand-in of the same size: the generator makes ``target`` triangles.
                    b["triangles"] = b["triangles"] or target
                else:
                    b["decimate"] = target
                expected = target
            if source.startswith("fallback:") and target is None:
                expected = b.get("triangles")
            ident = _hash({"recipe": recipe, "source": source, "target": target, "rays": rays})
            plans.append(ScenePlan(b["name"], s.name, b, source, expected, scene_cache.content_key(ident, b),
                                   ident=ident))
    return plans


def lod_scene_name(entry: str, fraction: float) -> str:
    """``dragon`` for the full level, ``dragon@lod0.25`` for the others."""
    return entry if fraction == 1.0 else f"{entry}@lod{fraction:g}"


def _lod_plans(suite: cfg.Suite, s: cfg.SceneSpec, build: dict, source: str, recipe: dict,
               rays: dict) -> list[ScenePlan]:
    """The levels of detail of scene entry ``s``: full mesh first, then finest to coarsest."""
    levels = sorted(set(s.lod) | {1.0}, reverse=True)
    full = build.get("triangles") if source.startswith(("generator:", "fallback:")) else None
    plans: list[ScenePlan] = []
    full_ident = _hash({"recipe": recipe, "source": source, "lod": 1.0, "rays": rays})
    full_key = scene_cache.content_key(full_ident, build)
    for f in levels:
        b = dict(build, name=lod_scene_name(s.name, f), base_dir=str(Path(suite.base_dir).resolve()))
        if f < 1.0:
            b["lod"] = f  # decimated inside the cell, after the full mesh is built and framed
        ident = full_ident if f == 1.0 else _hash({"recipe": recipe, "source": source, "lod": f, "rays": rays})
        key = full_key if f == 1.0 else scene_cache.content_key(ident, b)
        expected = None if full is None else max(1, round(f * full))
        plans.append(ScenePlan(b["name"], s.name, b, source, expected, key, f, s.name, full_key, ident))
    return plans


def _sweep(params: dict[str, Any]) -> list[dict[str, Any]]:
    keys = list(params)
    values = [v if isinstance(v, list) else [v] for v in params.values()]
    return [dict(zip(keys, combo)) for combo in itertools.product(*values)]


def _full_params(name: str, given: dict[str, Any]) -> dict[str, Any]:
    from harness import contract, registry

    cls = registry.load_probed(name)
    if cls is None:  # an unimportable plugin: its cells are recorded as unavailable
        return dict(given)
    return contract.validate_params(name, cls.PARAMS, given)


def _label(name: str, given: dict[str, Any]) -> str:
    """``kd-cpu[split=median,max_depth=8]``: the renderer and the parameters the suite set."""
    if not given:
        return name
    return name + "[" + ",".join(f"{k}={v}" for k, v in given.items()) + "]"


def expand(suite: cfg.Suite) -> Plan:
    """The cell matrix of ``suite``, in run order (per scene: reference first)."""
    plan = Plan(suite, _scene_plans(suite))
    rays = cfg.rays_key(suite.rays)
    entries = []  # (renderer, given params, label, max_triangles, timeout_s, scene entries or None)
    for spec in suite.renderers:
        swept = [k for k, v in spec.params.items() if isinstance(v, list)]
        for point in _sweep(spec.params):
            label = spec.label if spec.label and not swept else (
                f"{spec.label}[" + ",".join(f"{k}={point[k]}" for k in swept) + "]" if spec.label
                else _label(spec.name, point))
            entries.append((spec.name, point, label, spec.max_triangles, spec.timeout_s, spec.scenes))
    ref = suite.reference
    ref_index = next((i for i, e in enumerate(entries)
                      if ref is not None and e[0] == ref and not e[1] and e[5] is None), None)
    if ref is not None and ref_index is None:
        entries.insert(0, (ref, {}, ref, None, None, None))
        ref_index = 0
    elif ref_index is not None:
        entries.insert(0, entries.pop(ref_index))
        ref_index = 0
    base = {"suite": suite.suite, "rays": rays, "repeats": suite.repeats, "warmup": suite.warmup,
            "reference": ref}
    full = {}
    ray_sets = [None] + [s.model_dump() for s in suite.rays.sets]
    for sp in plan.scenes:
        for ray_set in ray_sets:
            for i, (name, given, label, max_tris, timeout, only) in enumerate(entries):
                if only is not None and sp.entry not in only:
                    continue
                key = (name, json.dumps(given, sort_keys=True))
                if key not in full:
                    full[key] = _full_params(name, given)
                role = "reference" if i == ref_index else "cell"
                ident = dict(base, scene=sp.ident, renderer=name, params=given)
                if ray_set is not None:  # primary cells keep the ids they had before ray sets
                    ident["ray_set"] = ray_set
                plan.cells.append(Cell(sp, name, full[key], given, label, role, max_tris, _hash(ident),
                                       timeout, ray_set))
    plan.cells = _lod_order(plan.cells)
    ids = [c.cell_id for c in plan.cells]
    if len(set(ids)) != len(ids):
        dup = next(c for c in plan.cells if ids.count(c.cell_id) > 1)
        raise UserError(f"{suite.source}: the cell {dup.title} appears twice (same renderer and parameters "
                        "listed more than once). Remove the duplicate entry.")
    check_targets(plan)  # every executor and `raybench list` expand the plan: all of them check
    return plan


def _lod_order(cells: list[Cell]) -> list[Cell]:
    """Cells of each scene entry with levels of detail reordered: every level's reference cell
    (full level first), then per renderer configuration its cells from the full level to the
    coarsest (see the module docstring). Other cells keep their order."""
    out: list[Cell] = []
    i = 0
    while i < len(cells):
        full = cells[i].scene.lod_full_key
        j = i + 1
        while full is not None and j < len(cells) and cells[j].scene.lod_full_key == full:
            j += 1
        block = cells[i:j]
        configs = list(dict.fromkeys(_config_key(c) for c in block))
        levels = list(dict.fromkeys(c.scene.key for c in block))
        out += [c for c in block if c.role == "reference"]
        out += sorted((c for c in block if c.role != "reference"),
                      key=lambda c: (configs.index(_config_key(c)),
                                     levels.index(c.scene.key)))
        i = j
    return out


def _config_key(cell: Cell) -> tuple[str, str]:
    """A renderer configuration as the suite gave it: the renderer and its given parameters."""
    return cell.renderer, json.dumps(cell.given, sort_keys=True)


def _group_key(cell: Cell) -> tuple:
    """Cells measured together share this: their scene, or for a level of detail its scene
    entry and renderer configuration (one renderer across the levels)."""
    if cell.scene.lod_full_key is not None:
        return ("lod", cell.scene.lod_full_key, *_config_key(cell))
    return ("scene", cell.scene.key)


# --------------------------------------------------------------------------- running one cell


def _json_default(x):
    if isinstance(x, CellSpec):
        return x.as_dict()
    return str(x)


def _tail(text: str) -> str:
    lines = text.strip().splitlines()[-STDERR_TAIL_LINES:]
    return "\n".join(lines)[-STDERR_TAIL_CHARS:]


def _signal_name(code: int) -> str:
    try:
        return signal.Signals(-code).name
    except ValueError:
        return f"signal {-code}"


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait()


def run_cell_process(spec: CellSpec, timeout_s: float) -> dict:
    """Run one cell in a worker process, all steps in a row; its result dict plus status fields."""
    worker = Worker(spec, timeout_s)
    try:
        out = worker.request({"cmd": "setup", "spec": spec})
        if not out.get("done"):
            worker.request({"cmd": "repeat", "n": spec.repeats})
            out = worker.request({"cmd": "finish"})
        return worker.close(out["result"])
    except CellOver as over:
        return worker.close(over.result)
    except BaseException:
        worker.kill()
        raise


class CellOver(Exception):
    """A worker that will answer no more: its cell's final result (failed, crashed, timeout)."""

    def __init__(self, result: dict):
        super().__init__(result.get("error", ""))
        self.result = result


class Worker:
    """One cell's worker process and its request/answer pipe (see ``harness.run.cell``).

    ``budget_s`` bounds the seconds the worker may spend answering, summed over its requests;
    past it the worker's process group is killed and the cell is ``timeout``. ``env`` and
    ``cwd`` (default: the runner's import path, the runner's folder) let a paired gate start a
    worker on another source tree.
    """

    def __init__(self, spec: CellSpec, budget_s: float, env: dict | None = None, cwd: str | None = None):
        import queue

        self.budget_s, self.used_s = float(budget_s), 0.0
        self.log = tempfile.TemporaryFile()
        self.t0 = time.perf_counter()
        self.proc = subprocess.Popen([sys.executable, "-m", "harness.run.cell", "--serve"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log,
                                     env=env if env is not None else child_env(), cwd=cwd,
                                     start_new_session=True, text=True, bufsize=1)
        self.answers: "queue.Queue[str | None]" = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.answers.put(line)
        self.answers.put(None)

    def request(self, msg: dict) -> dict:
        """Send one request; its answer. Raises CellOver when the cell ended otherwise than ok."""
        import queue

        t0 = time.perf_counter()
        try:
            self.proc.stdin.write(json.dumps(msg, default=_json_default) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            pass  # the worker died: its end of file below says how
        try:
            line = self.answers.get(timeout=max(0.0, self.budget_s - self.used_s))
        except queue.Empty:
            self.kill()
            raise CellOver({"status": "timeout",
                            "error": f"cell ran past timeout_s = {self.budget_s:g} s and was killed"}) from None
        finally:
            self.used_s += time.perf_counter() - t0
        if line is None:
            code = self.proc.wait()
            if code < 0:
                err = f"cell process killed by {_signal_name(code)}"
            else:
                err = f"cell process exited with status {code} without a result"
            raise CellOver({"status": "crashed", "error": err})
        answer = json.loads(line)
        if not answer.get("ok"):
            raise CellOver(answer["result"])
        return answer

    def kill(self) -> None:
        _kill_group(self.proc)

    def close(self, result: dict) -> dict:
        """End the worker; ``result`` with the cell's wall time and stderr tail added."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            pass
        self.kill()
        self.log.seek(0)
        out = dict(result)
        out["wall_s"] = time.perf_counter() - self.t0
        out["stderr_tail"] = _tail(self.log.read().decode(errors="replace"))
        self.log.close()
        return out


# --------------------------------------------------------------------------- running a suite


def now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def new_run_id() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ") + "-" + uuid.uuid4().hex[:6]


def file_sha256(path: str) -> str | None:
    p = Path(path)
    return hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None


def suite_hash(suite: cfg.Suite) -> str:
    """Hash of the validated suite (defaults filled), so equivalent YAML spellings agree."""
    dump = suite.model_dump(mode="json")
    dump["rays"] = cfg.rays_key(suite.rays)  # no ray sets: the hash it had before they existed
    # Keys added later leave the hash a suite had before them while they keep their defaults.
    for key, default in cfg.HASH_NEUTRAL_DEFAULTS.items():
        if dump.get(key, default) == default:
            dump.pop(key, None)
    return _hash(dump, 64)


@dataclass
class Progress:
    """Callbacks the CLI uses to show progress; the API passes none."""

    start: Callable[[Plan, int], None] = lambda plan, todo: None
    cell_started: Callable[[Cell], None] = lambda cell: None
    cell_done: Callable[[Cell, dict], None] = lambda cell, row: None
    finish: Callable[[], None] = lambda: None
    # busy workers, workers, cells in flight (the Dask executor only)
    in_flight: Callable[[int, int, int], None] = lambda busy, workers, cells: None


def check_targets(plan: Plan) -> None:
    """Every side of every target selects exactly one cell of the whole plan (filters aside: a
    ``--renderer`` run still belongs to the suite its targets name); ``expand`` calls it, so it
    holds before any cell of any executor runs."""
    from harness.analyze import targets
    from harness.errors import UserError

    w, h = plan.suite.rays.primary.width, plan.suite.rays.primary.height
    cells = [{"renderer": c.renderer, "label": c.label, "params": c.params, "scene": c.scene.name,
              "ray_set": c.ray_set_name, "width": w, "height": h} for c in plan.cells]
    problems = targets.plan_problems(plan.suite.targets, cells)
    if problems:
        raise UserError(f"{plan.suite.source}: {problems[0]}")


def run(suite: cfg.Suite, output: str | Path | None = None, resume: bool = False,
        progress: Progress | None = None, only: Callable[[Cell], bool] | None = None,
        wait: bool = False, on_wait: Callable[[str], None] | None = None) -> list[dict]:
    """Run every cell of ``suite``; append a row per cell to the store; return this run's rows.

    output : store folder (default: the suite's ``output``, else results/<suite>)
    resume : skip cells whose cell_id already has a row in the store
    only : optional filter; cells it rejects are neither run nor recorded
    wait : when another run holds the store, wait for it (else UserError naming it);
        ``on_wait(holder)`` is called once before waiting
    """
    from harness.run import bounds
    from harness.store import lock, results

    store = Path(output) if output is not None else suite.output_dir()
    plan = expand(suite)
    cells = [c for c in plan.cells if (only is None or only(c))]
    bounds.check_cells(suite, cells)  # before the store is touched: nothing to clean up
    run_id = new_run_id()
    with lock.hold(store, run_id, wait=wait, on_wait=on_wait):
        results.check(store)  # an unreadable store stops here, not after the first cell
        return _run(suite, plan, cells, store, run_id, resume, progress)


def _run(suite: cfg.Suite, plan: Plan, cells: list[Cell], store: Path, run_id: str, resume: bool,
         progress: Progress | None) -> list[dict]:
    from harness.run import machine
    from harness import registry
    from harness.store import results

    progress = progress or Progress()
    done = results.finished_cell_ids(store) if resume else set()
    todo = [c for c in cells if c.cell_id not in done]
    mach = machine.describe(opencl=False)
    mach["machine_id"] = machine.fingerprint(mach)
    # OpenCL enumeration takes a second or more (a subprocess importing the driver): overlap it
    # with the first cells instead of delaying the run.
    opencl: dict[str, Any] = {}
    enum = threading.Thread(target=lambda: opencl.update(devices=machine.opencl_devices()), daemon=True)
    enum.start()
    info = {"run_id": run_id, "suite": suite.suite, "suite_source": suite.source, "suite_hash": suite_hash(suite),
            "suite_file_sha256": file_sha256(suite.source), "suite_config": suite.model_dump(mode="json"), "started_at": now_iso(), "finished_at": None,
            "status": "running", "cells_planned": len(cells), "cells_resumed": len(cells) - len(todo),
            "executor": "local", "machine": mach, "machines": {mach["machine_id"]: mach}}
    results.write_run(store, run_id, info)

    # Probes are subprocesses that import each backend (seconds each): run them side by side.
    from concurrent.futures import ThreadPoolExecutor

    names = list(dict.fromkeys(c.renderer for c in todo))
    with ThreadPoolExecutor(max_workers=max(1, min(8, len(names)))) as pool:
        avail_cache: dict[str, Any] = dict(zip(names, pool.map(registry.probe, names)))
    triangles: dict[str, int] = {}  # scene name -> count seen by an earlier cell
    rows: list[dict] = []
    counts: dict[str, int] = {}
    progress.start(plan, len(todo))
    status = "finished"
    previous_term = term_as_interrupt()
    try:
        for group in group_cells(todo, suite):
            ended = run_group(group, suite, store, run_id, mach["label"], avail_cache, triangles,
                               registry, progress)
            with contextlib.closing(ended):  # closed on Ctrl-C too: its workers are killed
                for cell, row in ended:
                    if cell.role == "reference" and row["status"] != "ok":
                        # Never let later cells compare against reference data of an earlier run.
                        ref_cache_path(store, cell, suite).unlink(missing_ok=True)
                    row.update(complete_row(row, suite, mach["machine_id"]))
                    results.append(store, [row])
                    rows.append(row)
                    counts[row["status"]] = counts.get(row["status"], 0) + 1
                    if row.get("triangles") is not None:
                        triangles.setdefault(cell.scene.name, int(row["triangles"]))
                    progress.cell_done(cell, row)
    except KeyboardInterrupt:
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
        enum.join(timeout=0 if status == "interrupted" else 120)
        mach["opencl_devices"] = opencl.get("devices")
        info.update(finished_at=now_iso(), status=status, counts=counts, cells_run=len(rows))
        try:
            results.write_run(store, run_id, info)
        except (OSError, UserError):
            if status == "finished":  # else the error in flight is the one to report
                raise
    return rows


def complete_row(row: dict, suite: cfg.Suite, machine_id: str | None) -> dict:
    """The columns every executor adds to a cell's row once it ended, before it is stored: the
    machine it ran on and whether its answers are ``wrong`` (``harness.analyze.quality``)."""
    from harness.analyze import quality

    done = quality.mark_wrong(row, suite.tolerance)
    return {"machine_id": machine_id, "wrong": done["wrong"], "wrong_reason": done["wrong_reason"]}


def term_as_interrupt():
    """SIGTERM (a cancelled CI job, ``kill``) stops the run like Ctrl-C: the cell in flight is
    killed and the rows so far are kept. Returns the previous handler (None off the main thread)."""
    import threading as _threading

    if _threading.current_thread() is not _threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, handler)


def group_cells(cells: list[Cell], suite: cfg.Suite) -> list[list[Cell]]:
    """Cells measured together: per scene (``_group_key``; levels of detail per renderer
    configuration across their levels) and ray set, the reference alone, then the others in
    chunks of ``MAX_GROUP`` (``measure: rounds``), or every cell alone (``measure: cells``)."""
    if suite.measure == "cells":
        return [[c] for c in cells]
    groups: list[list[Cell]] = []
    for cell in cells:
        last = groups[-1] if groups else None
        if (cell.role == "reference" or last is None or last[0].role == "reference"
                or _group_key(last[0]) != _group_key(cell) or last[0].ray_set_name != cell.ray_set_name
                or len(last) >= MAX_GROUP):
            groups.append([cell])
        else:
            last.append(cell)
    return groups


def run_group(group: list[Cell], suite: cfg.Suite, store: Path, run_id: str, machine_label: str,
               avail_cache: dict, triangles: dict, registry, progress: "Progress"):
    """Run the cells of one group; yields (cell, row) as each cell ends (see the module docstring)."""
    live: list[tuple[Cell, dict, Worker]] = []
    try:
        for cell in group:
            progress.cell_started(cell)
            row, spec = prepare_row(cell, suite, store, run_id, machine_label, avail_cache, triangles, registry)
            if spec is None:
                yield cell, row
                continue
            worker = Worker(spec, cell.timeout_s or suite.timeout_s)
            try:
                answer = worker.request({"cmd": "setup", "spec": spec})
            except CellOver as over:
                yield cell, {**row, **worker.close(over.result)}
                continue
            if answer.get("done"):  # skipped once the scene was built
                yield cell, {**row, **worker.close(answer["result"])}
                continue
            live.append((cell, row, worker))
        if len(live) == 1 or suite.measure == "cells":
            plan = [(entry, suite.repeats, 0) for entry in list(live)]
        else:
            plan = [(entry, 1, suite.round_warmup) for _ in range(suite.repeats) for entry in list(live)]
        noisy: dict[int, bool] = {}  # id(entry) -> the worker's word on its samples so far

        def steps():
            yield from plan
            # Noisy cells get one more repeat a round, up to the suite's cap (harness.analyze.quality):
            # the extra rounds interleave only the noisy cells, as the planned ones interleave all.
            for _ in range(max(0, suite.repeat_cap - suite.repeats)):
                loud = [e for e in live if noisy.get(id(e))]
                if not loud:
                    return
                yield from ((e, 1, suite.round_warmup) for e in loud)

        for entry, n, warm in steps():
            if not any(e is entry for e in live):  # ended in an earlier round
                continue
            if len(live) > 1 and suite.settle_s:
                time.sleep(suite.settle_s)
            cell, row, worker = entry
            try:
                noisy[id(entry)] = bool(worker.request({"cmd": "repeat", "n": n, "warm": warm}).get("noisy"))
            except CellOver as over:
                live[:] = [e for e in live if e is not entry]
                yield cell, {**row, **worker.close(over.result)}
        while live:
            cell, row, worker = live.pop(0)
            try:
                result = worker.request({"cmd": "finish"})["result"]
            except CellOver as over:
                result = over.result
            yield cell, {**row, **worker.close(result)}
    finally:  # Ctrl-C or an error: the cells in flight die with the run and are not recorded
        for _, _, worker in live:
            worker.kill()


def prepare_row(cell: Cell, suite: cfg.Suite, store: Path, run_id: str, machine_label: str,
                 avail_cache: dict, triangles: dict, registry) -> tuple[dict, "CellSpec | None"]:
    """The cell's row so far and its worker spec; spec None when the row is already final."""
    row: dict[str, Any] = {
        "suite": suite.suite, "scene": cell.scene.name, "scene_source": cell.scene.source,
        "renderer": cell.renderer, "label": cell.label, "params": json.dumps(cell.params, sort_keys=True),
        "role": cell.role, "cell_id": cell.cell_id, "run_id": run_id, "machine": machine_label,
        "ray_set": cell.ray_set_name,
        "started_at": now_iso(), "width": suite.rays.primary.width, "height": suite.rays.primary.height,
        "repeats": suite.repeats, "warmup": suite.warmup, "build_repeats": suite.build_repeats,
        "measure": suite.measure, "error": "", "notes": "",
    }
    if cell.scene.lod is not None:
        row.update(lod=cell.scene.lod, lod_of=cell.scene.lod_of)
    if cell.renderer not in avail_cache:
        avail_cache[cell.renderer] = registry.probe(cell.renderer)
    avail = avail_cache[cell.renderer]
    known = triangles.get(cell.scene.name, cell.scene.expected_triangles)
    if known is not None:
        row["triangles"] = known
    if not avail.available:
        row.update(status="unavailable", error=f"{cell.renderer}: {avail.describe()}")
        return row, None
    if cell.max_triangles is not None and known is not None and known > cell.max_triangles:
        row.update(status="skipped", error=f"{known} triangles > max_triangles {cell.max_triangles} "
                                           "for this renderer")
        return row, None
    cache = store / "cache" / cell.scene.key
    ref_note = None
    if cell.role != "reference" and suite.reference is not None:
        ref_avail = avail_cache.get(suite.reference)
        if ref_avail is not None and not ref_avail.available:
            ref_note = f"reference {suite.reference} {ref_avail.describe()}"
    elif suite.reference is None:
        ref_note = "the suite sets no reference"
    spec = CellSpec(
        cell_id=cell.cell_id, role=cell.role, store=str(store.resolve()),
        scene=cell.scene.build, scene_cache=str((cache / scene_cache.SCENE_DIR).resolve()), run_id=run_id,
        ref_cache=str(ref_cache_path(store, cell, suite)),
        width=suite.rays.primary.width, height=suite.rays.primary.height,
        shadow=suite.rays.shadow, offset=suite.rays.offset,
        renderer=cell.renderer, params=cell.params, repeats=suite.repeats, warmup=suite.warmup,
        build_repeats=suite.build_repeats, max_triangles=cell.max_triangles, probe_detail=avail.detail or "",
        reference_note=ref_note, parent_pid=os.getpid(), ray_set=cell.ray_set,
        energy=suite.energy, energy_min_s=suite.energy_min_s,
        lod_ref_cache=str(_lod_ref_cache(store, cell, suite) or ""))
    return row, spec


def _ref_path(store: Path, scene_key: str, suite: cfg.Suite, tail: str = "") -> Path:
    return (store / "cache" / scene_key / f"reference-{suite.reference}{tail}.npz").resolve()


def ref_cache_path(store: Path, cell: Cell, suite: cfg.Suite) -> Path:
    return _ref_path(store, cell.scene.key, suite, "" if cell.ray_set is None else f"-{cell.ray_set_name}")


def _lod_ref_cache(store: Path, cell: Cell, suite: cfg.Suite) -> Path | None:
    """The full level's reference data, which every level's image is compared with."""
    if cell.scene.lod_full_key is None or suite.reference is None:
        return None
    return _ref_path(store, cell.scene.lod_full_key, suite)


def list_cells(plan: Plan) -> list[dict]:
    """One dict per cell for ``raybench list`` (nothing is run or probed)."""
    return [{"scene": c.scene.name, "source": c.scene.source,
             "triangles": c.scene.expected_triangles, "renderer": c.renderer, "label": c.label,
             "role": c.role, "ray_set": c.ray_set_name, "max_triangles": c.max_triangles,
             "skip": (c.max_triangles is not None and c.scene.expected_triangles is not None
                      and c.scene.expected_triangles > c.max_triangles),
             "cell_id": c.cell_id} for c in plan.cells]

