"""``raybench gate`` and ``raybench baseline``: the regression gate's command line.

    raybench baseline RESULTS -o configs/baselines/quick.json      write a baseline file
    raybench gate RESULTS --baseline FILE_OR_STORE                   stored gate (exact metrics + timing)
    raybench gate --against REV [SUITE]                              paired timing gate (default SUITE:
                                                                     configs/gate.yaml)

The rules live in ``harness.analyze.gate`` (verdicts) and ``harness.run.paired`` (how the paired
run is taken); this module parses flags, runs, re-runs flagged cells once, prints the table and
returns the exit code: 0 pass, 1 regression, 2 unusable input (``UserError``).

The paired gate re-runs every cell flagged ``worse`` once, with fresh workers on both sides,
and fails only when the re-run's samples still say ``worse`` (with Holm over all comparisons
again): one noisy minute on a shared runner then costs a re-run, not a red build.
"""
from __future__ import annotations

import json
import tempfile
from pathlib import Path

from harness.analyze import baseline as bl
from harness.analyze import gate as g
from harness.analyze import stats
from harness.errors import UserError
from harness.run.paired import MAX_ROUNDS, paired_gate  # noqa: F401  (their home; kept importable here)

DEFAULT_GATE_SUITE = Path("configs/gate.yaml")


def register(sub) -> None:
    s = sub.add_parser("gate", help="fail (exit 1) when results are slower or less correct than a baseline "
                                    "or than another commit traced side by side")
    s.add_argument("target", nargs="?", type=Path,
                   help="with --baseline: the results store; with --against: the suite (default "
                        f"{DEFAULT_GATE_SUITE})")
    s.add_argument("--baseline", type=Path, help="baseline JSON file (raybench baseline) or results store")
    s.add_argument("--against", metavar="REV", help="paired gate: trace REV's code and this tree's side by side")
    s.add_argument("--base-tree", type=Path,
                   help="with --against: an existing checkout of REV to use instead of a temporary worktree")
    s.add_argument("--renderer", action="append", help="with --against: gate only this renderer (repeatable)")
    s.add_argument("--scene", action="append", help="with --against: gate only this scene (repeatable)")
    s.add_argument("--repeats", type=int, help="with --against: timed repeats per side (default: the suite's)")
    s.add_argument("-o", "--output", type=Path, help="with --against: keep both sides' stores here "
                                                     "(OUT/base, OUT/head); default a temporary folder")
    s.add_argument("--threads", type=int, default=1,
                   help="with --against: threads per worker (numba, OpenMP, pocl); 0 keeps the renderers' "
                        "defaults (default %(default)s: see harness.run.paired.THREAD_VARS)")
    s.add_argument("--no-rerun", action="store_true", help="with --against: fail on the first measurement")
    s.add_argument("--factor", type=float,
                   help=f"slowdown factor a median must pass (default {g.PAIRED_FACTOR} paired, "
                        f"{g.STORED_FACTOR:.3g} stored)")
    s.add_argument("--alpha", type=float, default=stats.ALPHA,
                   help="family-wise significance level of the U tests (Holm; default %(default)s)")
    s.add_argument("--anchor", default=None,
                   help="renderer whose time normalises timings against another machine's baseline "
                        "(default: the suite's reference, the renderer of its role-reference cells)")
    s.add_argument("--max-slowdown", type=float, default=g.Thresholds.max_slowdown,
                   help="stored gate: allowed throughput drop as a fraction, factor 1/(1-x) (default %(default)s)")
    s.add_argument("--max-error-increase", type=float, default=0.0,
                   help="added to every mismatch fraction's stored tolerance (default %(default)s)")
    s.add_argument("--allow-missing", action="store_true",
                   help="do not fail when baseline cells of the suite are missing from the results (gating "
                        "a slice of a suite)")
    s.add_argument("--all", action="store_true", help="also list exact metrics that are the same")
    s.add_argument("--json", type=Path, help="also write the metric table as JSON here")
    s.set_defaults(func=_cmd_gate)

    s = sub.add_parser("baseline", help="write a results store's cells as a baseline JSON file for `gate`")
    s.add_argument("results", type=Path)
    s.add_argument("-o", "--output", type=Path, required=True, help="baseline file to write")
    s.add_argument("--loose", action="append",
                   help="renderer whose hit counts and fractions get a small tolerance (repeatable; "
                        f"default: {', '.join(bl.LOOSE_DEFAULT)})")
    s.set_defaults(func=_cmd_baseline)


def _cmd_baseline(args) -> int:
    data = bl.from_store(args.results, tuple(args.loose) if args.loose else bl.LOOSE_DEFAULT)
    path = bl.write(data, args.output)
    ok = sum(c["status"] == "ok" for c in data["cells"].values())
    print(f"baseline: {len(data['cells'])} cells ({ok} ok) of {args.results} "
          f"(commit {data.get('git_commit') or '?'}, machine {data['machine'].get('label')}) -> {path}")
    return 0


def _finish(out: g.Outcome, title: str, args, hint: str | None) -> int:
    g.print_outcome(out, title, hint, show_same_exact=args.all)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(out.metrics.to_json(orient="records", indent=1))
    return 0 if out.passed else 1


def _check_ranges(args) -> None:
    """Every numeric option in its range, one line naming the first that is not (NaN included)."""
    if not 0 < args.alpha < 1:
        raise UserError(f"--alpha: expected a significance level in (0, 1), e.g. 0.01, got {args.alpha}")
    if not 0 <= args.max_error_increase <= 1:
        raise UserError(f"--max-error-increase: expected a fraction in [0, 1], got {args.max_error_increase}")
    if args.threads < 0:
        raise UserError(f"--threads: expected 0 (the renderers' defaults) or more threads, got {args.threads}")


def _cmd_gate(args) -> int:
    _check_ranges(args)
    if not 0 <= args.max_slowdown < 1:
        raise UserError(f"--max-slowdown: expected a fraction in [0, 1), got {args.max_slowdown}")
    if args.factor is not None and not args.factor > 1:
        raise UserError(f"--factor: expected a ratio above 1 (e.g. 1.1), got {args.factor}")
    if (args.baseline is None) == (args.against is None):
        raise UserError("gate: give either RESULTS --baseline FILE (stored gate) or --against REV [SUITE] "
                        "(paired gate).")
    th = g.Thresholds(args.max_slowdown, args.max_error_increase)
    if args.baseline is not None:
        if args.target is None:
            raise UserError("gate --baseline: give the results store to check (raybench gate RESULTS --baseline FILE).")
        out = g.evaluate(bl.from_store(args.target), bl.load(args.baseline), th, factor=args.factor,
                         alpha=args.alpha, anchor=args.anchor, allow_missing=args.allow_missing)
        hint = g.UPDATE_HINT.format(baseline=args.baseline).replace("RESULTS", str(args.target))
        return _finish(out, f"raybench gate: {args.target} vs {args.baseline}", args, hint)
    return _paired(args, th)


def _paired(args, th: g.Thresholds) -> int:
    import contextlib

    from harness.run import config as cfg
    from harness.run import paired

    suite_path = args.target or DEFAULT_GATE_SUITE
    suite = cfg.load_suite(suite_path)
    if args.repeats is not None:
        if args.repeats < 2:
            raise UserError(f"--repeats: a U test needs at least 2 samples a side, got {args.repeats}")
        suite = suite.model_copy(update={"repeats": args.repeats})
    head_commit = paired.resolve("HEAD") or ""

    def only(cell) -> bool:
        return ((not args.renderer or cell.renderer in args.renderer)
                and (not args.scene or cell.scene.entry in args.scene or cell.scene.name in args.scene))

    with contextlib.ExitStack() as stack:
        if args.base_tree is not None:
            if not (args.base_tree / "harness" / "run" / "cell.py").exists():
                raise UserError(f"--base-tree {args.base_tree}: no harness/run/cell.py there; give a checkout "
                                "of raybench.")
            tree, sha = args.base_tree, paired.resolve("HEAD", args.base_tree) or args.against
        else:
            tree, sha = stack.enter_context(paired.checkout(args.against))
        output = args.output or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="raybench-gate-")))
        threads = args.threads or None
        base = paired.Side("base", Path(tree), sha, threads=threads)
        head = paired.Side("head", paired.HEAD_ROOT, head_commit, threads=threads)
        print(f"paired gate: base {args.against} ({sha[:10]}) vs head ({head_commit[:10] or 'working tree'}, "
              f"with uncommitted changes if any), suite {suite_path}, {suite.repeats} rounds, on this machine")
        out = paired_gate(suite, base, head, output, only, th, factor=args.factor, alpha=args.alpha,
                          rerun=not args.no_rerun, log=lambda s: print("  " + s, flush=True))
        if args.output is not None:
            (output / "gate.json").write_text(json.dumps({"against": args.against, "base_commit": sha,
                                                          "head_commit": head_commit}, indent=1))
        return _finish(out, f"raybench gate --against {args.against}: base {sha[:10]} vs head", args, None)
