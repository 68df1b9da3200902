"""``raybench report RESULTS... -o reports/<name> [--force]``: the report subcommand (see harness.publish.report).

The output folder keeps every file the report did not write: the report lists its own in
``.raybench-report.json`` and removes only those it no longer writes; a folder that is not empty
and holds no such list is refused (exit 2) unless ``--force``; a results store is always refused.
"""
from __future__ import annotations

from pathlib import Path


def cmd_report(args) -> int:
    from harness.publish import report

    out = args.output or Path("reports") / Path(args.results[0]).name
    index = report.build_report(args.results, out, title=args.title, force=args.force, linked=args.linked)
    print(f"report: {index} and {index.parent / 'README.md'}")
    return 0


def register(subparsers) -> None:
    s = subparsers.add_parser(
        "report", help="Markdown + HTML report (paper tables, charts, images) from result stores")
    s.add_argument("results", nargs="+", metavar="RESULTS",
                   help="result store folder(s) (each holds cells.parquet); several machines merge "
                        "into one column group each")
    s.add_argument("-o", "--output", type=Path,
                   help="output folder (default: reports/<name of the first store>)")
    s.add_argument("--title", help="report title (default: from the suite names)")
    s.add_argument("--linked", action="store_true",
                   help="index.html links its charts and images (charts/, images/) instead of embedding them")
    s.add_argument("--force", action="store_true",
                   help="write into a folder that is not empty and holds no raybench report (its other files "
                        "are kept; a results store is refused even so)")
    s.set_defaults(func=cmd_report)
