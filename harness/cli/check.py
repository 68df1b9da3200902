"""``raybench check NAME [--params JSON|YAML]``: the conformance suite on one installed renderer.

Runs every check of ``harness.testing`` (capabilities per parameter set, through
``capabilities_for``) on a fresh instance for each, and prints a table: check, verdict, the rule
a failure broke, and its one-line reason. Exit 0 when nothing failed (pass, skip, xfail), 1 when
a check failed or an expected failure passed, 2 for unusable input (unknown renderer, bad
parameters, renderer unavailable here), as every UserError.
"""
from __future__ import annotations

import sys
from pathlib import Path

import yaml

from harness.errors import UserError

_STYLE = {"pass": "green", "fail": "red", "xpass": "red", "xfail": "yellow", "skip": "dim"}


def parse_params(text: str | None) -> dict:
    """``--params``: a JSON or YAML mapping, inline or a file's path."""
    if not text:
        return {}
    source = "--params"
    path = Path(text)
    if len(text) < 256 and "{" not in text and path.is_file():
        source, text = str(path), path.read_text(encoding="utf-8")
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise UserError(f"{source}: not valid JSON or YAML ({str(exc).splitlines()[0]}); "
                        f"write e.g. --params '{{\"robust\": true}}'.") from None
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise UserError(f"{source}: expected a mapping of parameter names to values, got "
                        f"{type(value).__name__} {value!r}; write e.g. --params '{{\"robust\": true}}'.")
    return value


def cmd_check(args) -> int:
    from rich.console import Console
    from rich.table import Table

    from harness import registry
    from harness.testing import check_renderer

    params = parse_params(args.params)
    avail = registry.probe(args.name)  # UserError for an unknown name
    if not avail.available:
        raise UserError(f"{args.name}: {avail.describe()}")
    cls = registry.load(args.name)
    renderer = cls(**params)  # UserError for a bad parameter
    label = repr(renderer)
    renderer.close()
    results = check_renderer(renderer, on_fail=None)
    table = Table(title=f"raybench check {label}", show_lines=False)
    for col in ("check", "verdict", "rule", "reason"):
        table.add_column(col, overflow="fold" if col == "reason" else None, no_wrap=col != "reason")
    for res in results:
        style = _STYLE[res.verdict]
        reason = res.reason if len(res.reason) <= 300 else res.reason[:297] + "..."
        table.add_row(res.check, f"[{style}]{res.verdict}[/{style}]", ", ".join(res.rules), reason)
    # Piped output keeps one line per check (the reason is at most 300 characters), so it greps.
    console = Console(width=480 if not sys.stdout.isatty() else None)
    console.print(table)
    failed = [r for r in results if r.failed]
    counts = {v: sum(r.verdict == v for r in results) for v in ("pass", "fail", "xfail", "xpass", "skip")}
    console.print(f"{label}: " + ", ".join(f"{n} {v}" for v, n in counts.items() if n))
    return 1 if failed else 0


def register(subparsers) -> None:
    s = subparsers.add_parser("check", help="run the conformance suite on one installed renderer")
    s.add_argument("name", metavar="NAME", help="registered renderer name (see `raybench renderers`)")
    s.add_argument("--params", metavar="JSON|YAML",
                   help="renderer parameters as a JSON/YAML mapping, or a file holding one "
                        "(e.g. --params '{\"robust\": true}')")
    s.set_defaults(func=cmd_check)
