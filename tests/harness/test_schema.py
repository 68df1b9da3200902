"""docs/schema.md is the store's column table: every stored column, with type, unit, phase and
clock (harness.store.schema), and nothing else."""
from __future__ import annotations

import re
from pathlib import Path

from harness.store import results, schema

DOC = Path(__file__).resolve().parents[2] / "docs" / "schema.md"


def test_schema_document_is_the_column_table():
    assert DOC.read_text(encoding="utf-8") == schema.markdown(), (
        "docs/schema.md is out of date: python -m harness.store.schema > docs/schema.md")


def test_every_column_is_documented_once_and_a_new_one_would_fail(monkeypatch):
    named = re.findall(r"^\| `([a-z0-9_]+)` \|", DOC.read_text(encoding="utf-8"), flags=re.M)
    assert named == list(results.COLUMNS)
    monkeypatch.setitem(results.COLUMNS, "planted_s", (results._F, "a column the document lacks"))
    assert "`planted_s`" in schema.markdown() and DOC.read_text(encoding="utf-8") != schema.markdown()


def test_units_phases_and_clocks_follow_the_names():
    F = results._F
    assert (schema.unit_of("traverse_s", F), schema.clock_of("traverse_s", F)) == ("s", schema.DEVICE_OR_HOST)
    assert schema.clock_of("build_s", F).startswith("host") and schema.phase_of("build_s") == "build"
    assert schema.unit_of("traverse_mrays_per_s", F) == "Mrays/s"
    assert schema.unit_of("hit_mismatch", F) == "fraction"
    assert schema.phase_of("hit_mismatch") == "agreement with the reference"
    assert schema.clock_of("traverse_wall_s", F).startswith("host")
