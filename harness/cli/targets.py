"""``raybench targets STORE``: the suite's targets judged over the store's runs.

    raybench targets STORE [--suite SUITE] [--confidence 0.9] [--format table|json|markdown]

Per target (and machine): the ratio of every run, their median, the distribution-free interval
of that median over runs, and ``met`` / ``missed`` / ``undecided``
(``harness.analyze.targets``). The targets are the ones the store's latest run recorded from its
suite, or those of ``--suite``. Exit 0 when every target is met, 1 when any is missed or
undecided, 2 for unusable input (no store, no targets).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path


def register(sub) -> None:
    s = sub.add_parser("targets", help="judge a suite's targets over the runs of a store (met / missed / undecided)")
    s.add_argument("results", type=Path, help="store folder (raybench run SUITE --runs N -o STORE)")
    s.add_argument("--suite", help="judge this suite's targets instead of those the runs recorded")
    s.add_argument("--confidence", type=float, default=0.9,
                   help="confidence of the interval over runs (default 0.9: five runs decide)")
    s.add_argument("--format", choices=["table", "json", "markdown"], default="table")
    s.add_argument("--meshes", metavar="DIR", help="with --suite: the folder its mesh files are found in")
    s.set_defaults(func=cmd_targets)


def markdown(verdicts, confidence: float) -> str:
    from harness.analyze import targets

    head = targets.header(confidence)
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for cells in targets.table_rows(verdicts):
        lines.append("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")
    return "\n".join(lines) + "\n"


def cmd_targets(args) -> int:
    from harness.analyze import targets
    from harness.errors import UserError

    if not 0.5 <= args.confidence < 1:
        raise UserError(f"--confidence: expected a fraction in [0.5, 1), got {args.confidence}")
    suite_targets = None
    if args.suite:
        from harness.run import config

        suite_targets = config.load_suite(args.suite, meshes=args.meshes).targets
    verdicts = targets.from_store(args.results, suite_targets, args.confidence)
    if args.format == "json":
        print(json.dumps([v.row() for v in verdicts], indent=1, ensure_ascii=False))
    elif args.format == "markdown":
        sys.stdout.write(markdown(verdicts, args.confidence))
    else:
        from rich.console import Console
        from rich.markup import escape
        from rich.table import Table

        table = Table(title=escape(f"targets of {args.results}"))
        for h in targets.header(args.confidence):
            table.add_column(h, overflow="fold")
        style = {"met": "green", "missed": "red", "undecided": "yellow"}
        for cells in targets.table_rows(verdicts):
            cells = [escape(c) for c in cells]
            cells[7] = f"[{style.get(cells[7], '')}]{cells[7]}[/]"
            table.add_row(*cells)
        Console(width=200 if not sys.stdout.isatty() else None).print(table)
    counts = {k: sum(v.verdict == k for v in verdicts) for k in ("met", "missed", "undecided")}
    print(f"targets: {counts['met']} met, {counts['missed']} missed, {counts['undecided']} undecided "
          f"of {len(verdicts)}", file=sys.stderr)
    return 0 if verdicts and counts["met"] == len(verdicts) else 1
