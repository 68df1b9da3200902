"""configs/README.md's table of bundled suites gives each suite's cell count as ``raybench list``
expands it, and has a row for every bundled suite.

The counts are written by hand (a generated table would need a build step the README does not
otherwise have), so this test is what keeps them true: a suite edited without its row fails here
with the row, the table's count and the expanded one.
"""
from __future__ import annotations

import re
from pathlib import Path

from harness.run import config, runner

README = Path(__file__).resolve().parents[1] / "configs" / "README.md"
ROW = re.compile(r"^\|\s*`(?P<file>[\w.-]+\.yaml)`\s*\|.*\|\s*(?P<cells>\d+)\s*\|\s*$")


def table_counts(text: str) -> dict[str, int]:
    """``{"quick": 44, ...}`` from the rows ``| `quick.yaml` | what | 44 |`` of the bundled-suites
    table (the section "## Bundled suites" up to the next heading)."""
    section = text.split("## Bundled suites", 1)[1].split("\n## ", 1)[0]
    out = {}
    for line in section.splitlines():
        m = ROW.match(line.strip())
        if m:
            out[m["file"].removesuffix(".yaml")] = int(m["cells"])
    return out


def test_table_parser_reads_the_file_and_count_columns():
    text = ("## Bundled suites\n\n| file | what | cells |\n|---|---|---|\n"
            "| `quick.yaml` | every renderer \\| on small scenes | 44 |\n| `gate.yaml` | the gate | 6 |\n"
            "\n## Keys\n| `other.yaml` | not in the table | 1 |\n")
    assert table_counts(text) == {"quick": 44, "gate": 6}


def test_every_bundled_suite_has_a_row_with_its_expanded_cell_count():
    table = table_counts(README.read_text(encoding="utf-8"))
    bundled = config.bundled_suites()
    missing = sorted(set(bundled) - set(table))
    assert not missing, f"{README}: no row for the bundled suite(s) {', '.join(missing)}; add one per suite"
    extra = sorted(set(table) - set(bundled))
    assert not extra, f"{README}: rows for {', '.join(extra)}, which are not bundled suites"
    wrong = []
    for name, path in sorted(bundled.items()):
        cells = len(runner.expand(config.load_suite(path)).cells)
        if table[name] != cells:
            wrong.append(f"{name}.yaml: table says {table[name]}, raybench list expands {cells}")
    assert not wrong, f"{README}: cell counts differ from the suites; fix the table: " + "; ".join(wrong)
