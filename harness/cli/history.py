"""``raybench history RESULTS... -o DIR``: per-metric trends across commits and their steps
(``harness.publish.history``)."""
from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    s = sub.add_parser("history", help="draw per-metric trends across commits and mark where steps entered")
    s.add_argument("results", type=Path, nargs="+", help="results stores (all their runs are read)")
    s.add_argument("-o", "--output", type=Path, required=True, help="folder for index.html and the PNGs")
    s.add_argument("--metric", action="append",
                   help="metric to draw (repeatable; default: harness.publish.history.DEFAULT_METRICS, "
                        "traverse_s, build_s, nodes_per_ray, tris_per_ray, accel_bytes and the mismatches)")
    s.set_defaults(func=_cmd_history)


def _cmd_history(args) -> int:
    from harness.publish import history

    metrics = tuple(args.metric) if args.metric else history.DEFAULT_METRICS
    steps = history.write(args.results, args.output, metrics)
    for s in steps:
        print(f"step: {s.metric} on {s.machine}, {s.cell}: {s.old:.6g} -> {s.new:.6g} ({s.ratio:.2f}x), "
              f"entered in {s.before[:10]}..{s.after[:10]}")
    print(f"history: {len(steps)} step(s); {args.output / 'index.html'}")
    return 0
