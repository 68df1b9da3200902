"""``raybench warmup [SUITE]``: compile every kernel a suite needs, once per machine, ahead of a run.

    raybench warmup [SUITE] [--renderer R ...] [--jobs N]   SUITE: a path or bundled name (default quick)

For each renderer configuration of the suite (renderer + swept parameters, as ``raybench list``
labels them) that is available here, one ``build`` + ``intersect`` (also with counters, where
the renderer has them) + ``occluded`` on a tiny Cornell box, with the rays a cell uses
(``harness.pipeline``). Each backend keeps what it compiled on disk: numba in its cache folder
(``renderers.numba_cache_dir``), Dr.Jit in ``~/.cache/raybench/drjit``, PoCL in its kernel cache,
so the run's cells, each a fresh process, load kernels instead of compiling them and ``build_s``
measures the build. numba compiles a function for argument types, not sizes, so a 32x32 image
of a 32-triangle scene compiles the same code as the suite's scenes. The OpenCL renderers are
warmed too: opencl-kd builds its tree with the numba KD builder. One progress line per
configuration (seconds it took: long the first time, short once cached).

``--jobs N`` warms in N processes at once, each a ``raybench warmup SUITE --renderer ...`` of
its own share of the renderers (dealt out in suite order), their lines prefixed ``[job i]``:
compiling is single-threaded, so on a machine with spare cores this is the same work in less
time. A renderer's configurations stay in one process, where they share what they compile; two
renderers that share a builder (opencl-kd uses kd-cpu's) may both compile it, which costs CPU
time, not correctness: numba writes each cache entry whole.
"""
from __future__ import annotations

import subprocess
import sys
import threading
import time

WARMUP_SIZE = 32


def deal(names: list[str], jobs: int) -> list[list[str]]:
    """``names`` dealt round-robin into at most ``jobs`` non-empty shares, order kept."""
    return [share for share in (names[i::jobs] for i in range(max(1, jobs))) if share]


def _parallel(suite: str, shares: list[list[str]]) -> int:
    """One ``raybench warmup`` child per share, output relayed line by line with a ``[job i]``
    prefix; the worst exit status of the children."""
    t0 = time.perf_counter()
    print(f"warmup: {len(shares)} processes: " + "; ".join(", ".join(s) for s in shares), flush=True)
    lock = threading.Lock()

    def relay(i, proc):
        for line in proc.stdout:
            with lock:
                print(f"[job {i}] {line.rstrip()}", flush=True)

    procs, threads = [], []
    for i, share in enumerate(shares, 1):
        cmd = [sys.executable, "-m", "harness.cli", "warmup", suite]
        for name in share:
            cmd += ["--renderer", name]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(proc)
        threads.append(threading.Thread(target=relay, args=(i, proc), daemon=True))
        threads[-1].start()
    codes = [proc.wait() for proc in procs]
    for t in threads:
        t.join()
    print(f"warmup: all {len(shares)} processes done in {time.perf_counter() - t0:.0f} s"
          + ("" if not any(codes) else f", exit statuses {codes}"), flush=True)
    return max(codes)


def cmd_warmup(args) -> int:
    from harness import pipeline, registry
    from harness.errors import UserError
    from harness.run import config, runner
    from scenes import library

    suite = config.load_suite(args.suite)
    configs: dict[str, tuple[str, dict]] = {}
    for cell in runner.expand(suite).cells:
        if not args.renderer or cell.renderer in args.renderer:
            configs.setdefault(cell.label, (cell.renderer, cell.params))
    unknown = sorted(set(args.renderer or []) - {r for r, _ in configs.values()})
    if unknown:
        names = ", ".join(sorted({r for r, _ in configs.values()})) or "none"
        raise UserError(f"--renderer {unknown[0]}: not a renderer of suite {suite.suite} (its renderers: {names}).")
    if args.jobs < 1:
        raise UserError(f"--jobs {args.jobs}: expected a positive number of processes (1 warms in this one).")
    names = list(dict.fromkeys(r for r, _ in configs.values()))
    if args.jobs > 1 and len(names) > 1:
        return _parallel(args.suite, deal(names, args.jobs))
    scene = library.build_scene(generator="cornell", width=WARMUP_SIZE, height=WARMUP_SIZE)
    n, t_all, failed = len(configs), time.perf_counter(), 0
    print(f"warmup: {n} renderer configuration{'' if n == 1 else 's'} of {suite.suite} on {scene.name} "
          f"({scene.n_triangles} triangles, {WARMUP_SIZE}x{WARMUP_SIZE})", flush=True)
    for i, (label, (name, params)) in enumerate(configs.items(), 1):
        avail = registry.probe(name)
        if not avail.available:
            print(f"[{i}/{n}] {label}: skipped, {avail.describe()}", flush=True)
            continue
        t0 = time.perf_counter()
        try:
            renderer = registry.create(name, params)
            renderer.build(scene)
            t1 = time.perf_counter()
            pipeline.render(scene, renderer)  # intersect(primary) + occluded(shadow rays)
            if type(renderer).capabilities_for(renderer.params).counters:
                renderer.intersect(pipeline.primary_rays(scene.camera), counters=True)
            renderer.close()
        except Exception as exc:  # noqa: BLE001 - a broken renderer is reported, the others still warm
            failed += 1
            print(f"[{i}/{n}] {label}: failed after {time.perf_counter() - t0:.1f} s "
                  f"({type(exc).__name__}: {str(exc).splitlines()[0][:160] if str(exc) else ''})", flush=True)
            continue
        t2 = time.perf_counter()
        print(f"[{i}/{n}] {label}: build {t1 - t0:.2f} s, trace {t2 - t1:.2f} s", flush=True)
    print(f"warmup: done in {time.perf_counter() - t_all:.0f} s"
          + (f", {failed} failed" if failed else ""), flush=True)
    return 1 if failed else 0


def register(subparsers) -> None:
    s = subparsers.add_parser("warmup", help="compile a suite's kernels ahead (once per machine) on a tiny scene")
    s.add_argument("suite", metavar="SUITE", nargs="?", default="quick",
                   help="suite YAML path or bundled suite name (default: quick)")
    s.add_argument("--renderer", action="append", help="warm only this renderer (repeatable)")
    s.add_argument("--jobs", "-j", type=int, default=1, metavar="N",
                   help="warm in N processes at once, the renderers dealt out among them (default 1)")
    s.set_defaults(func=cmd_warmup)
