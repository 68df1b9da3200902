"""``raybench run | list | show``: the main job and its two companions.

    raybench run [SUITE] [-o OUT] [--resume | --runs N] [-q] [--strict] [--scene S] [--renderer R] [--meshes DIR]
                 [--wait] [--max-decompressed-mb MB]
                 [--executor local|dask] [--scheduler tcp://HOST:8786] [--worker-wait SECONDS]
    raybench list SUITE [--max-decompressed-mb MB]   the expanded cell matrix and its size, nothing run
    raybench show RESULTS [--format table|csv|json] [--all] [--columns a,b,...]

SUITE is a YAML path or a bundled suite's name (``quick``, ``paper``, ...; ``raybench suites``);
``run`` without one runs ``quick``, wherever it is started.

``run`` shows a rich progress bar (cell name, ETA, live status counts; with ``--executor dask``
also the busy workers and the cells in flight); ``-q`` prints one plain line per cell instead,
for CI logs. ``--executor dask`` runs the groups of cells on a Dask cluster
(``harness.run.dask_executor``, docs/distributed.md). ``show`` prints the latest row per cell unless ``--all``.

A run holds its store's lock: a second ``run`` into the same store exits 2 naming the run that
holds it, or with ``--wait`` waits for it. A compressed mesh may inflate to at most
``--max-decompressed-mb`` (default 1024), and ``run`` and ``list`` refuse a suite whose largest
cell cannot fit this machine's memory, before any cell runs (``harness.run.bounds``). After a
run, every scene that float32 rounding damages gets one ``precision:`` line (its degenerate
triangle count and offset-to-extent ratio, also the store's ``degenerate_f32`` and
``offset_extent`` columns).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from harness.cli.show import SHOW_COLUMNS, STATUS_STYLE, cmd_show  # noqa: F401  (show's home)
from harness.cli.show import fmt as _fmt


def _where(row: dict) -> str:
    rays = row.get("ray_set") or "primary"
    return f"{row['scene']} / {row['label']}" + ("" if rays == "primary" else f" / {rays} rays")


def _flags(row: dict) -> str:
    """``WRONG (...)`` and ``noisy (...)`` for a cell's console line, or ''."""
    out = []
    if row.get("wrong") is True:
        out.append(f"WRONG ({row.get('wrong_reason')})")
    if row.get("noisy") is True:
        out.append(f"noisy ({row.get('noise_reason')})")
    return "  ".join(out)


def _cell_line(i: int, n: int, row: dict) -> str:
    parts = [f"[{i}/{n}]", _where(row), row["status"]]
    if row["status"] == "ok":
        phases = ""
        if row.get("traverse_occluded_mrays_per_s"):
            phases = (f" (camera {row.get('traverse_intersect_mrays_per_s') or 0:.3g}, "
                      f"shadow {row['traverse_occluded_mrays_per_s']:.3g})")
        parts.append(f"trace {row.get('trace_s', 0):.4g} s, {row.get('mrays_per_s') or 0:.3g} Mrays/s, "
                     f"traverse {row.get('traverse_mrays_per_s') or 0:.3g} Mrays/s{phases}, "
                     f"build {row.get('build_s', 0):.3g} s")
        if row.get("hit_mismatch") is not None:
            parts.append(f"hit_mismatch {row['hit_mismatch']:.3g}")
        if _flags(row):
            parts.append(_flags(row))
    elif row.get("error"):
        parts.append(str(row["error"])[:200])
    return "  ".join(parts)


class _Quiet:
    def __init__(self):
        self.i = self.n = 0

    def start(self, plan, todo):
        self.i, self.n = 0, todo  # each run of --runs counts its own cells
        print(f"{plan.suite.suite}: {todo} cells to run ({len(plan.cells)} in the matrix)", flush=True)

    def cell_started(self, cell):
        pass

    def in_flight(self, busy, workers, cells):
        pass  # one line per finished cell is the whole log

    def cell_done(self, cell, row):
        self.i += 1  # cells measured in rounds end in their own order, not the order they started
        print(_cell_line(self.i, self.n, row), flush=True)

    def finish(self):
        pass


class _Rich:
    def __init__(self):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
            TimeRemainingColumn

        self.progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                                 TextColumn("{task.fields[counts]}"), transient=False)
        self.counts: dict[str, int] = {}
        self.task = None
        self.flight = ""

    def _counts(self) -> str:
        return " ".join(f"[{STATUS_STYLE.get(k, '')}]{k} {v}[/]" for k, v in sorted(self.counts.items()))

    def start(self, plan, todo):
        self.progress.start()
        self.counts = {}  # each run of --runs has its own bar and counts
        self.task = self.progress.add_task(plan.suite.suite, total=todo, counts="")

    def cell_started(self, cell):
        from rich.markup import escape

        self.progress.update(self.task, description=escape(self.flight + cell.title))

    def in_flight(self, busy, workers, cells):
        self.flight = f"{busy}/{workers} workers, {cells} cells in flight · "
        self.progress.update(self.task, description=self.flight.rstrip(" ·"))

    def cell_done(self, cell, row):
        self.counts[row["status"]] = self.counts.get(row["status"], 0) + 1
        from rich.markup import escape

        if row["status"] not in ("ok", "skipped", "unavailable"):
            style = STATUS_STYLE.get(row["status"], "")
            self.progress.console.print(f"[{style}]{row['status']}[/] "
                                        + escape(f"{cell.title}: {str(row.get('error'))[:160]}"))
        elif _flags(row):
            style = "red" if row.get("wrong") is True else "yellow"
            self.progress.console.print(f"[{style}]{escape(cell.title)}[/]: " + escape(_flags(row)[:200]))
        self.progress.update(self.task, advance=1, counts=self._counts())

    def finish(self):
        self.progress.update(self.task, description="done")
        self.progress.stop()


def max_decompressed_bytes(args) -> int | None:
    """``--max-decompressed-mb`` in bytes (None: the default cap); UserError when not positive."""
    mb = getattr(args, "max_decompressed_mb", None)
    if mb is None:
        return None
    import math

    if not (mb > 0 and math.isfinite(mb)):
        from harness.errors import UserError

        raise UserError(f"--max-decompressed-mb {mb:g}: give the most a compressed mesh may inflate to, "
                        "in MB, above 0 (default 1024).")
    return int(mb * 2**20)


def _precision_lines(rows: list[dict]) -> list[str]:
    """One ``precision:`` line per scene whose float32 rounding is worth a warning."""
    from scenes.validate import precision_warning

    seen: dict[str, str] = {}
    for r in rows:
        lost, ratio, n = r.get("degenerate_f32"), r.get("offset_extent"), r.get("triangles")
        if r["scene"] in seen or lost is None or ratio is None or n is None:
            continue
        text = precision_warning(int(lost), int(n), float(ratio))
        if text:
            seen[r["scene"]] = f"precision: {r['scene']}: {text} (degenerate_f32 {int(lost)}, offset_extent {float(ratio):.3g})"
    return list(seen.values())


def _check_filters(args, suite) -> None:
    """``--scene`` and ``--renderer`` name a scene and a renderer of the suite (a misspelt one
    would run nothing, or only the references, and exit 0)."""
    from harness.errors import UserError
    from harness.run import runner

    if args.scene:
        plans = runner.expand(suite).scenes
        names = list(dict.fromkeys(n for sp in plans for n in (sp.name, sp.entry)))
        for s in args.scene:
            if s not in names:
                raise UserError(f"--scene {s}: not a scene of {suite.source} (its scenes: {', '.join(names)}).")
    if args.renderer:
        names = list(dict.fromkeys([r.name for r in suite.renderers] + ([suite.reference] if suite.reference else [])))
        for r in args.renderer:
            if r not in names:
                raise UserError(f"--renderer {r}: not a renderer of {suite.source} (its renderers: "
                                f"{', '.join(names)}).")


def cmd_run(args) -> int:
    from harness.run import config, runner
    from harness.store import results

    suite = config.load_suite(args.config, meshes=args.meshes, max_decompressed_bytes=max_decompressed_bytes(args))
    only = None
    _check_filters(args, suite)
    if args.scene or args.renderer:
        # A level of detail is compared with its full mesh's reference image: that cell runs too.
        fulls = {sp.lod_of for sp in runner.expand(suite).scenes if sp.lod_of and sp.name in (args.scene or ())}

        def only(cell):
            if cell.role == "reference" and cell.scene.lod == 1.0 and cell.scene.lod_of in fulls:
                return True
            return ((not args.scene or cell.scene.name in args.scene)
                    and (not args.renderer or cell.renderer in args.renderer or cell.role == "reference"))
    ui = _Quiet() if args.quiet or not sys.stdout.isatty() and not args.progress else _Rich()
    prog = runner.Progress(start=ui.start, cell_started=ui.cell_started, cell_done=ui.cell_done,
                           finish=ui.finish, in_flight=ui.in_flight)
    out = Path(args.output) if args.output else suite.output_dir()
    t0 = time.perf_counter()
    from harness.errors import UserError

    if args.runs > 1 and args.resume:
        raise UserError("--runs and --resume: a resumed run completes one run; give one of them")
    if args.executor != "dask":
        for flag, value in (("--scheduler", args.scheduler), ("--worker-wait", args.worker_wait)):
            if value is not None:
                raise UserError(f"{flag} is for --executor dask; add --executor dask, or drop {flag} "
                                "to run here.")
    # --runs N: N whole runs one after the other into one store, one run_id each; each cell of
    # each run starts its own processes, so the runs are the independent samples a target's
    # interval is taken over (harness.analyze.targets).
    rows = []
    for i in range(args.runs):
        if args.runs > 1:
            print(f"{suite.suite}: run {i + 1} of {args.runs}", flush=True)
        if args.executor == "dask":
            from harness.run import dask_executor

            rows += dask_executor.run(suite, output=out, resume=args.resume, progress=prog, only=only,
                                      scheduler=args.scheduler, worker_wait_s=args.worker_wait,
                                      wait=args.wait, on_wait=_on_wait)
        else:
            rows += runner.run(suite, output=out, resume=args.resume, progress=prog, only=only, wait=args.wait,
                               on_wait=_on_wait)
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    wrong = [r for r in rows if r.get("wrong") is True]
    noisy = [r for r in rows if r.get("noisy") is True]
    summary = ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) or "nothing to run"
    if wrong:
        summary += f" ({len(wrong)} of them wrong)"
    if noisy:
        summary += f", {len(noisy)} noisy"
    print(f"{suite.suite}: {summary} in {time.perf_counter() - t0:.0f} s -> {results.cells_path(out)}")
    for r in wrong:
        print(f"wrong: {_where(r)}: {r.get('wrong_reason')}")
    for line in _precision_lines(rows):
        print(line)
    if args.strict:  # the renderers that make --strict fail, each with its reason
        unavailable = {r["renderer"]: r.get("error") for r in rows if r["status"] == "unavailable"}
        for name, why in unavailable.items():
            print(f"unavailable (--strict): {why or name}")
    return run_exit_code(counts, len(wrong), args.strict)


def _on_wait(holder: str) -> None:
    print(f"waiting: the store is held by {holder}", file=sys.stderr, flush=True)


def run_exit_code(counts: dict[str, int], wrong: int, strict: bool) -> int:
    """0 when every cell is ok (and not wrong), skipped or unavailable; 1 when any failed,
    crashed, timed out, was lost or is wrong, and with ``strict`` also when any is unavailable
    (unusable input never gets here: it is exit 2 before any cell runs)."""
    broken = sum(counts.get(k, 0) for k in ("failed", "crashed", "timeout", "lost"))
    if broken or wrong:
        return 1
    return 1 if strict and counts.get("unavailable", 0) else 0


def cmd_list(args) -> int:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from harness.run import config, runner

    from harness.run import bounds

    suite = config.load_suite(args.config, meshes=args.meshes, max_decompressed_bytes=max_decompressed_bytes(args))
    plan = runner.expand(suite)
    bounds.check_cells(suite, plan.cells)  # a cell that cannot fit here is refused before a run is tried
    cells = runner.list_cells(plan)
    if args.format == "json":
        import json

        print(json.dumps(cells, indent=1))
        return 0
    configs = len({(c["renderer"], c["label"]) for c in cells})
    table = Table(title=escape(f"{suite.suite}: {len(cells)} cells ({len(plan.scenes)} scenes, "
                               f"{configs} renderer configurations)"))
    sets = any(c["ray_set"] != "primary" for c in cells)  # the column only where a suite has ray sets
    for col in ("scene", "source", "triangles", "label") + (("rays",) if sets else ()) + ("role", "note"):
        table.add_column(col)
    for c in cells:
        note = f"skipped (> max_triangles {c['max_triangles']})" if c["skip"] else (
            f"max_triangles {c['max_triangles']}" if c["max_triangles"] else "")
        table.add_row(*map(escape, (c["scene"], c["source"], _fmt(c["triangles"]) or "?", c["label"])
                           + ((c["ray_set"],) if sets else ())
                           + (c["role"], note)))
    Console(width=200 if not sys.stdout.isatty() else None).print(table)
    print(f"{len(cells)} cells")
    return 0


def _quiet_broken_pipe(func):
    """``raybench show ... | head`` closes the pipe early: that is not an error."""
    def wrapper(args):
        try:
            return func(args)
        except BrokenPipeError:
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
    return wrapper


MESHES_HELP = ("folder searched first, by file name, for the mesh files a suite names (default: "
               "$RAYBENCH_MESHES); the bundled suites' real meshes, e.g. dragon_res2.ply.gz")
DECOMPRESSED_HELP = ("the most a compressed mesh (.gz) may inflate to, in MB (default 1024): a larger one "
                     "is refused before it is read whole")


def _positive_int(text: str) -> int:
    import argparse

    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number ≥ 1, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number ≥ 1, got {n}")
    return n


def register(subparsers) -> None:
    s = subparsers.add_parser("run", help="run a suite: every cell in its own process, rows to the store")
    s.add_argument("config", metavar="SUITE", nargs="?", default="quick",
                   help="suite YAML path or bundled suite name (default: quick, the main job; "
                        "`raybench suites` lists the bundled ones)")
    s.add_argument("-o", "--output", help="store folder (default: the suite's output, else results/<suite>)")
    s.add_argument("--resume", action="store_true", help="skip cells that already have a row in the store")
    s.add_argument("--runs", type=_positive_int, default=1, metavar="N",
                   help="run the whole suite N times into the store, one run_id each, every cell in "
                        "fresh processes (the runs `raybench targets` judges over; default 1)")
    s.add_argument("-q", "--quiet", action="store_true", help="one plain line per cell (CI logs)")
    s.add_argument("--progress", action="store_true", help="force the progress bar even without a terminal")
    s.add_argument("--strict", action="store_true",
                   help="also exit 1 when a renderer is unavailable here (exit codes: 0 every cell ok, "
                        "skipped or unavailable; 1 a cell failed, crashed, timed out or is wrong; "
                        "2 unusable input)")
    s.add_argument("--scene", action="append", help="run only this scene (repeatable)")
    s.add_argument("--renderer", action="append",
                   help="run only this renderer (repeatable; the reference cells still run)")
    s.add_argument("--meshes", metavar="DIR", help=MESHES_HELP)
    s.add_argument("--max-decompressed-mb", metavar="MB", type=float, help=DECOMPRESSED_HELP)
    s.add_argument("--wait", action="store_true",
                   help="when another run is writing the store, wait for it to finish (default: exit 2 "
                        "naming it)")
    s.add_argument("--executor", choices=["local", "dask"], default="local",
                   help="where cells run: here (local, the default) or on a Dask cluster (dask; "
                        "pip install 'raybench[dask]', docs/distributed.md)")
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help="the Dask scheduler for --executor dask, e.g. tcp://host:8786 (default: Dask's "
                        "scheduler-address setting, $DASK_SCHEDULER_ADDRESS)")
    s.add_argument("--worker-wait", metavar="SECONDS", type=float, default=None,
                   help="with --executor dask: how long to wait for a first worker with the bench "
                        "resource before stopping (default 60)")
    s.set_defaults(func=cmd_run)

    s = subparsers.add_parser("list", help="show a suite's expanded cell matrix without running it")
    s.add_argument("config", metavar="SUITE", help="suite YAML path or bundled suite name")
    s.add_argument("--format", choices=["table", "json"], default="table")
    s.add_argument("--meshes", metavar="DIR", help=MESHES_HELP)
    s.add_argument("--max-decompressed-mb", metavar="MB", type=float, help=DECOMPRESSED_HELP)
    s.set_defaults(func=_quiet_broken_pipe(cmd_list))

    s = subparsers.add_parser("show", help="print the cells of a results store")
    s.add_argument("results", type=Path, help="store folder (or its cells.parquet)")
    s.add_argument("--format", choices=["table", "csv", "json"], default="table")
    s.add_argument("--all", action="store_true", help="every row of every run, not only the latest per cell")
    s.add_argument("--columns", help="comma-separated columns to print")
    s.set_defaults(func=_quiet_broken_pipe(cmd_show))
