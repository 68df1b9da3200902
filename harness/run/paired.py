"""Paired ("duet") timing runs: base and head code on one suite, interleaved on this machine.

    raybench gate --against REV [SUITE]      (harness.cli.gate drives this module)

``checkout`` puts REV in a temporary ``git worktree add --detach`` and removes it afterwards;
the head's numba cache is copied in for the files REV has unchanged (``share_jit_cache``).
``run`` then traces every cell of the suite twice, once with each side's code: a side is a
source tree, and its workers run ``python -m harness.run.cell --serve`` with that tree first on
``PYTHONPATH`` and as working directory (``-m`` puts the working directory first on the path).
Both sides use this venv's interpreter and installed packages, so a change of dependencies (or
of the renderer entry points in pyproject.toml) needs a fresh venv on each side and is out of
what this gate measures.

How a scene is measured, and why:
- the reference cell runs once, with the head's code, and writes the scene's shared rays and
  reference answer; both sides' cells read them, so both trace the very same rays;
- every other cell gets two workers (base, head), set up one after the other (the order swaps
  from cell to cell) with one build each, the one that pays compilation; then
  ``build_repeats - 1`` timed builds are taken in rounds, base then head, like the traversal
  repeats below (a base tree whose worker cannot rebuild on request gets its builds in a row at
  setup). Builds in a row were tried first: a side's block of builds then met one state of
  the machine and the other side's another, and an A/A run flagged a 1.2x build difference;
- the timed repeats are taken in rounds, each cell's two workers back to back, base then head
  (A B A B ...), every call after ``settle_s`` and the round warm-up. Alternating A B / B A was
  tried and rejected: at a round's edge one worker then traces twice in a row, and on a loaded
  2-core machine a worker that traced last is many times faster than one whose thread pool
  slept through another worker's call, so samples split into two modes and the test lost its
  power; in strict alternation every call follows the other side's. Drift of a
  shared machine then hits both sides of a pair alike (Bulej et al., ICPE 2020: interleaved
  "duet" runs of base and head are far more accurate than a comparison with a stored figure).
  Comparing with a figure stored by an earlier CI run was rejected for timing: on shared runners
  the machine changes between runs by more than the slowdowns worth catching.
Each side's rows go to a store of their own (``OUT/base``, ``OUT/head``), so ``raybench show``
and ``raybench report`` read them like any run.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

from harness.analyze import baseline as bl
from harness.analyze import gate as g
from harness.analyze import stats
from harness.errors import UserError
from harness.run import config as cfg
from harness.run import runner
from harness.run import environment

HEAD_ROOT = Path(__file__).resolve().parents[2]  # the tree this harness is imported from
# Thread-pool sizes of the backends the gated renderers use: numba (kd-cpu), OpenMP under it,
# and pocl's CPU device (opencl-kd). The gate runs every worker on one thread by default: on a
# shared 2-core machine a parallel call waits at each barrier for its slowest thread, and one
# thread descheduled by a neighbour's process stretches a call 10-100x, so multi-threaded
# samples split into a fast and a slow mode that no test can compare; one thread turns the
# neighbour's load into a proportional slowdown that both sides share.
THREAD_VARS = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "POCL_MAX_PTHREAD_COUNT", "POCL_CPU_MAX_CU_COUNT")


@dataclass(frozen=True)
class Side:
    """One side of a paired run: its name (``base`` / ``head``), source tree and commit.

    ``params`` overrides renderer parameters on this side only ({renderer: {key: value}}): an
    A/B of a parameter on one tree (the gate's own tests slow one side down with it).
    """

    name: str
    tree: Path
    commit: str = ""
    params: dict = field(default_factory=dict)
    threads: int | None = None  # worker threads of the renderers' pools (None: their defaults)

    def env(self) -> dict[str, str]:
        env = environment.child_env()
        if self.threads:
            env.update({k: str(self.threads) for k in THREAD_VARS})
        tree = Path(self.tree).resolve()
        if tree == HEAD_ROOT:
            return env
        # The other tree first; entries of the head's tree dropped so no module falls through to it.
        rest = [p for p in env["PYTHONPATH"].split(os.pathsep)
                if p and Path(p).resolve() != HEAD_ROOT and HEAD_ROOT not in Path(p).resolve().parents]
        env["PYTHONPATH"] = os.pathsep.join([str(tree)] + rest)
        env["RAYBENCH_COMMIT"] = self.commit or env.get("RAYBENCH_COMMIT", "")
        return env

    def cwd(self) -> str | None:
        return None if Path(self.tree).resolve() == HEAD_ROOT else str(Path(self.tree).resolve())


def git(repo: Path, *args: str) -> str:
    proc = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise UserError(f"git {' '.join(args)} in {repo} failed: {proc.stderr.strip().splitlines()[-1:] or ['?']}")
    return proc.stdout.strip()


def resolve(rev: str, repo: Path = HEAD_ROOT) -> str | None:
    """The commit ``rev`` names in ``repo``, or None when there is none (HEAD~1 of a root commit
    or of a shallow clone)."""
    proc = subprocess.run(["git", "-C", str(repo), "rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}"],
                          capture_output=True, text=True)
    return proc.stdout.strip() if proc.returncode == 0 and proc.stdout.strip() else None


def share_jit_cache(src: Path, dst: Path) -> int:
    """Copy numba's on-disk cache (``__pycache__/*.nbi``, ``*.nbc``) from ``src`` to the same
    places in ``dst`` for every source file whose bytes are the same in both trees, and give
    that file in ``dst`` the source's modification time (numba's index checks it). Returns the
    files copied.

    A fresh worktree has no cache, and compiling kd-cpu's kernels cold takes minutes on a
    shared 2-core machine, longer than the whole measurement; a kernel whose file the change
    did not touch compiles to the same code, so reusing the head's cache changes no timing
    (the compiling first build and first call are not gated anyway). A file that differs keeps
    an empty cache and compiles from its own source.
    """
    copied = 0
    same: dict[Path, bool] = {}
    tops = [p for p in Path(src).iterdir() if p.is_dir() and not p.name.startswith(".")]  # not .venv, .git
    for cache in (c for top in tops for c in top.rglob("__pycache__/*.nb[ic]")):
        rel = cache.relative_to(src)
        source = cache.parent.parent / (cache.name.split(".", 1)[0] + ".py")
        target = Path(dst) / source.relative_to(src)
        if source not in same:
            same[source] = source.exists() and target.exists() and source.read_bytes() == target.read_bytes()
            if same[source]:
                st = source.stat()
                os.utime(target, ns=(st.st_atime_ns, st.st_mtime_ns))
        if same[source]:
            out = Path(dst) / rel
            out.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(cache, out)
            copied += 1
    return copied


@contextlib.contextmanager
def checkout(rev: str, repo: Path = HEAD_ROOT) -> Iterator[tuple[Path, str]]:
    """(tree, commit) of ``rev`` in a temporary detached worktree, removed on exit."""
    sha = resolve(rev, repo)
    if sha is None:
        raise UserError(f"{rev}: not a commit of {repo}. Give a commit, branch or tag (a shallow CI clone "
                        "needs fetch-depth: 2 for HEAD~1).")
    tmp = Path(tempfile.mkdtemp(prefix="raybench-base-"))
    tree = tmp / "tree"
    git(repo, "worktree", "add", "--detach", "--quiet", str(tree), sha)
    try:
        cell = tree / "harness" / "run" / "cell.py"
        if not cell.exists() or "--serve" not in cell.read_text():
            raise UserError(f"{rev} ({sha[:10]}) predates the cell worker protocol (harness/run/cell.py "
                            "--serve); gate against a newer commit.")
        share_jit_cache(HEAD_ROOT, tree)
        yield tree, sha
    finally:
        subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(tree)],
                       capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)
        subprocess.run(["git", "-C", str(repo), "worktree", "prune"], capture_output=True)


@dataclass
class _Live:
    cell: runner.Cell
    side: Side
    row: dict
    worker: runner.Worker


def interleaves_builds(tree: Path) -> bool:
    """Whether the tree's cell worker answers ``build`` (one more timed build)."""
    cell = Path(tree) / "harness" / "run" / "cell.py"
    return cell.exists() and 'cmd == "build"' in cell.read_text()


def _spec_for(side: Side, cell: runner.Cell, spec, store: Path, build_rounds: bool):
    """The cell's spec for one side: its own store, one build in setup when builds go in rounds,
    the side's parameter overrides."""
    import dataclasses

    changes = {"store": str(store.resolve())}
    if build_rounds:  # the compiling build in setup; the timed ones in rounds
        changes["build_repeats"] = 1
    if side.params.get(cell.renderer):
        changes["params"] = {**spec.params, **side.params[cell.renderer]}
    return dataclasses.replace(spec, **changes)


def run(suite: cfg.Suite, base: Side, head: Side, output: Path,
        only: Callable[[runner.Cell], bool] | None = None,
        log: Callable[[str], None] = lambda line: None) -> tuple[Path, Path]:
    """Trace every (filtered) cell of ``suite`` with both sides; returns (base store, head store)."""
    from harness import registry
    from harness.run import machine
    from harness.store import results

    plan = runner.expand(suite)
    output = Path(output)
    stores = {base.name: output / base.name, head.name: output / head.name}
    for s in stores.values():
        s.mkdir(parents=True, exist_ok=True)
    mach = machine.describe(opencl=False)
    run_ids = {}
    for side in (base, head):
        run_ids[side.name] = runner.new_run_id()
        results.write_run(stores[side.name], run_ids[side.name], {
            "run_id": run_ids[side.name], "suite": suite.suite, "suite_source": suite.source,
            "suite_hash": runner.suite_hash(suite), "started_at": runner.now_iso(), "status": "running",
            "paired": {"side": side.name, "tree": str(side.tree), "commit": side.commit},
            "machine": dict(mach, git_commit=side.commit or mach.get("git_commit"))})
    cells = [c for c in plan.cells if c.role == "reference" or only is None or only(c)]
    names = list(dict.fromkeys(c.renderer for c in cells))
    avail = {n: registry.probe(n) for n in names}
    triangles: dict[str, int] = {}
    by_scene: dict[str, list[runner.Cell]] = {}
    for c in cells:
        by_scene.setdefault(c.scene.key, []).append(c)
    group_size = max(1, runner.MAX_GROUP // 2)
    build_rounds = suite.build_repeats > 1 and interleaves_builds(base.tree) and interleaves_builds(head.tree)
    if suite.build_repeats > 1 and not build_rounds:
        log(f"the base tree's worker cannot rebuild on request: builds are taken {suite.build_repeats} in a row "
            "per side, not interleaved")
    status = "finished"
    try:
        for scene_cells in by_scene.values():
            ref = [c for c in scene_cells if c.role == "reference"]
            rest = [c for c in scene_cells if c.role != "reference"]
            if not rest:
                continue
            for c in ref:
                row, spec = runner.prepare_row(c, suite, stores[head.name], run_ids[head.name], mach["label"],
                                                avail, triangles, registry)
                if spec is not None:
                    row = {**row, **runner.run_cell_process(spec, c.timeout_s or suite.timeout_s)}
                log(f"{c.title}: reference {row['status']}")
                if row.get("triangles") is not None:
                    triangles.setdefault(c.scene.name, int(row["triangles"]))
            for i in range(0, len(rest), group_size):
                for side_name, row in _measure(rest[i:i + group_size], suite, base, head, stores, run_ids,
                                               mach["label"], avail, triangles, registry, log, build_rounds):
                    results.append(stores[side_name], [row])
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    finally:
        for side in (base, head):
            info = results.load_runs(stores[side.name]).get(run_ids[side.name], {})
            info.update(finished_at=runner.now_iso(), status=status)
            results.write_run(stores[side.name], run_ids[side.name], info)
    return stores[base.name], stores[head.name]


def _measure(group, suite, base, head, stores, run_ids, machine_label, avail, triangles, registry, log,
             build_rounds):
    """Set up both sides of every cell of ``group``, take the paired rounds, finish; yields
    (side name, row) per worker."""
    live: list[_Live] = []
    try:
        for i, cell in enumerate(group):
            sides = (base, head) if i % 2 == 0 else (head, base)
            for side in sides:
                row, spec = runner.prepare_row(cell, suite, stores[head.name], run_ids[side.name], machine_label,
                                                avail, triangles, registry)
                if spec is None:
                    yield side.name, row
                    continue
                spec = _spec_for(side, cell, spec, stores[side.name], build_rounds)
                worker = runner.Worker(spec, cell.timeout_s or suite.timeout_s, env=side.env(), cwd=side.cwd())
                try:
                    answer = worker.request({"cmd": "setup", "spec": spec})
                except runner.CellOver as over:
                    yield side.name, {**row, **worker.close(over.result)}
                    continue
                if answer.get("done"):
                    yield side.name, {**row, **worker.close(answer["result"])}
                    continue
                live.append(_Live(cell, side, row, worker))
        pairs: dict[str, list[_Live]] = {}
        for e in live:
            pairs.setdefault(e.cell.cell_id, []).append(e)
        requests = [{"cmd": "build"}] * ((suite.build_repeats - 1) if build_rounds else 0) + \
            [{"cmd": "repeat", "n": 1, "warm": suite.round_warmup}] * suite.repeats
        for req in requests:
            for entries in pairs.values():
                for e in sorted(entries, key=lambda e: e.side.name != base.name):
                    if not any(x is e for x in live):
                        continue
                    if suite.settle_s:
                        time.sleep(suite.settle_s)
                    try:
                        e.worker.request(req)
                    except runner.CellOver as over:
                        live[:] = [x for x in live if x is not e]
                        yield e.side.name, {**e.row, **e.worker.close(over.result)}
        while live:
            e = live.pop(0)
            try:
                result = e.worker.request({"cmd": "finish"})["result"]
            except runner.CellOver as over:
                result = over.result
            row = {**e.row, **e.worker.close(result)}
            log(f"{e.cell.title} [{e.side.name}]: {row['status']}, traverse {row.get('traverse_s') or float('nan'):.4g} s")
            yield e.side.name, row
    finally:
        for e in live:
            e.worker.kill()


# --------------------------------------------------------------------------- the paired gate

# Rounds a paired re-run may take for cells whose samples could not decide: enough for Holm over a
# few hundred comparisons at alpha 0.01 (stats.needed_samples), few enough for a CI job.
MAX_ROUNDS = 24


def paired_gate(suite, base, head, output: Path, only=None, th: g.Thresholds = g.Thresholds(), *,
                factor: float | None = None, alpha: float = stats.ALPHA, rerun: bool = True,
                log=lambda line: None) -> g.Outcome:
    """Paired run of ``suite`` (``harness.run.paired.run``), its verdicts, and one re-run of the
    cells flagged worse (fresh workers on both sides, stores under OUT/rerun); the outcome uses
    the re-run's samples for those cells, with Holm over every comparison again."""
    output = Path(output)
    b_store, h_store = run(suite, base, head, output, only, log=log)
    b, h = bl.from_store(b_store), bl.from_store(h_store)
    first = g.evaluate(h, b, th, factor=factor, alpha=alpha, paired=True)
    used = factor if factor is not None else g.PAIRED_FACTOR
    flagged = first.flagged() if rerun else []
    # Cells slower than the factor whose samples could not decide: the rounds that would, capped.
    undecided = first.undecided(used) if rerun else {}
    rounds = min(MAX_ROUNDS, max([suite.repeats] + list(undecided.values())))
    todo = sorted(set(flagged) | set(undecided))
    first.first_flagged = list(flagged)
    if not todo:
        return first
    if undecided:
        log(f"{len(undecided)} slower cell(s) could not be judged on {suite.repeats} rounds: taking {rounds} "
            f"(cap {MAX_ROUNDS}) of them and of the {len(flagged)} flagged worse")
    else:
        log(f"re-running {len(flagged)} flagged cell(s) once: {', '.join(flagged)}")
    keys = set(todo)
    # The re-run's suite has other repeats, so its cells have other cell_ids: find each one's
    # first-run cell by scene, label and ray set (unique within a suite), then its key.
    first_ids = {(c.scene.name, c.label, c.ray_set_name): c.cell_id for c in runner.expand(suite).cells}
    rb, rh = run(suite.model_copy(update={"repeats": rounds}), base, head, output / "rerun",
                 lambda c: (only is None or only(c))
                 and key_of(first_ids.get((c.scene.name, c.label, c.ray_set_name)), b) in keys, log=log)
    rb, rh = bl.from_store(rb), bl.from_store(rh)
    for k in todo:
        if k in rb["cells"] and k in rh["cells"]:
            b["cells"][k], h["cells"][k] = rb["cells"][k], rh["cells"][k]
    out = g.evaluate(h, b, th, factor=factor, alpha=alpha, paired=True)
    out.first_flagged = list(flagged)
    out.notes.append(f"{len(todo)} cell(s) were re-run with {rounds} rounds ({len(flagged)} flagged worse, "
                     f"{len(undecided)} slower but undecided); their rows use the re-run.")
    left = out.undecided(used)
    if left:
        need = max(left.values())
        why = (f"they would need {need} a side" if need > rounds
               else "their samples overlap too much for a rank test to decide")
        out.notes.append(f"{len(left)} cell(s) are still slower than {used:g}x without significance after "
                         f"{rounds} rounds (cap {MAX_ROUNDS}); {why}. They pass unless past "
                         f"{stats.UNDECIDABLE_FACTOR:g}x: re-run on a quieter machine.")
    return out


def key_of(cell_id: str | None, data: dict) -> str | None:
    """The baseline key of the cell stored under ``cell_id`` in ``data`` (the first run's rows)."""
    for k, c in data["cells"].items():
        if cell_id is not None and c.get("cell_id") == cell_id:
            return k
    return None
