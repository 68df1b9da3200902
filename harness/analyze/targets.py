"""Targets: the ratios a suite's runs must reach, judged from a store over its runs.

A suite's ``targets:`` (``harness.run.config.Target``) each name a ratio — ``metric`` of the
``numerator`` cell over that of the ``denominator`` cell — and a bound (``at_least`` or
``at_most``). ``raybench run SUITE --runs N`` stores N runs (each one ``run_id``, every cell in
fresh processes); ``evaluate`` takes each run's ratio (one number per run: the two cells'
stored medians), the median of those ratios and its distribution-free interval over runs
(``harness.analyze.compare.across_runs``), and a verdict (``compare.meets``): ``met`` when the
whole interval clears the bound, ``missed`` when the whole interval is on the wrong side,
``undecided`` when it straddles the bound or there are too few runs (five for 90 %).

Why runs and not repeats: on a shared machine a ratio moves most from one run to the next (the
state a fresh set of processes meets), so repeats within one run understate how far the next
run may land; ``reports/bvh`` shows one run's ratio on either side of a target for unchanged
code. Runs of several machines are judged apart (one verdict per target and machine): a
target met on one machine says nothing of another.

Only rows with status ``ok`` that are not ``wrong`` count: a fast wrong answer reaches no target.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, Iterable

import pandas as pd
from pydantic import BaseModel, ConfigDict, Field, model_validator

from harness.analyze import compare

NAME_RE = r"^[A-Za-z0-9][A-Za-z0-9_.@+-]*$"


class _Key(BaseModel):
    # As every suite model (harness.run.config): unknown keys are errors, values frozen.
    model_config = ConfigDict(extra="forbid", frozen=True)


class CellSelector(_Key):
    """One side of a target: the keys a cell must have (any key left out matches anything).
    ``params`` matches when every parameter it names has that value in the cell's resolved
    parameters; ``ray_set`` is ``primary`` for the camera-ray cells; ``metric`` overrides the
    target's metric for this side (a ratio of two columns of one cell, say)."""

    renderer: str | None = None
    label: str | None = None
    params: dict[str, Any] = Field(default_factory=dict)
    scene: str | None = None
    ray_set: str | None = None
    width: int | None = Field(default=None, ge=1)
    height: int | None = Field(default=None, ge=1)
    metric: str | None = None


class Target(_Key):
    """A named ratio the suite's runs must reach: ``metric`` of the ``numerator`` cell over that
    of the ``denominator`` cell, per run, judged over runs by ``raybench targets``
    (``harness.analyze.targets``). Exactly one of ``at_least`` and ``at_most``."""

    name: str = Field(pattern=NAME_RE)
    what: str | None = None
    metric: str | None = None
    numerator: CellSelector
    denominator: CellSelector
    at_least: float | None = Field(default=None, gt=0)
    at_most: float | None = Field(default=None, gt=0)

    @model_validator(mode="after")
    def _one_bound(self):
        if (self.at_least is None) == (self.at_most is None):
            raise ValueError(f"target {self.name!r}: give exactly one of at_least and at_most")
        from harness.store.results import COLUMNS, numeric_columns

        numeric = numeric_columns()
        for side in ("numerator", "denominator"):
            metric = getattr(self, side).metric or self.metric
            if metric is None:
                raise ValueError(f"target {self.name!r}: {side} has no metric; give the target a "
                                 "metric (or the side its own)")
            if metric not in numeric:
                known = "a column of the store" if metric not in COLUMNS else "a numeric column"
                raise ValueError(f"target {self.name!r}: {side} metric {metric!r} is not {known} "
                                 "(docs/schema.md lists them; e.g. traverse_mrays_per_s, build_s)")
        return self

    def metric_of(self, side: str) -> str:
        return getattr(self, side).metric or self.metric


def parse(entries) -> list[Target]:
    """Targets from a stored suite config's ``targets`` list (already validated when it ran)."""
    return [Target.model_validate(e) for e in entries or []]


def _params(value) -> dict:
    if isinstance(value, dict):
        return value
    if isinstance(value, str) and value:
        try:
            out = json.loads(value)
        except ValueError:
            return {}
        return out if isinstance(out, dict) else {}
    return {}


def _ray_set(value) -> str:
    return value if isinstance(value, str) and value else "primary"


def selects(selector, cell: dict) -> bool:
    """Whether ``cell`` (a store row or a planned cell, as a dict with renderer, label, params,
    scene, ray_set, width, height) has every key ``selector`` (a ``CellSelector``) gives."""
    for key in ("renderer", "label", "scene", "width", "height"):
        want = getattr(selector, key)
        if want is not None and cell.get(key) != want:
            return False
    if selector.ray_set is not None and _ray_set(cell.get("ray_set")) != selector.ray_set:
        return False
    have = _params(cell.get("params"))
    return all(k in have and have[k] == v for k, v in selector.params.items())


def _describe(selector) -> str:
    keys = {k: v for k, v in selector.model_dump().items() if v not in (None, {}) and k != "metric"}
    return ", ".join(f"{k}={json.dumps(v) if isinstance(v, dict) else v}" for k, v in keys.items()) or "any cell"


def plan_problems(targets, cells: Iterable[dict]) -> list[str]:
    """One line per target side that does not select exactly one cell of a plan (``cells``:
    dicts as for ``selects``, one per planned cell). A run checks this before any cell runs."""
    cells = list(cells)
    out = []
    for t in targets:
        for side in ("numerator", "denominator"):
            sel = getattr(t, side)
            keys = {(c.get("scene"), c.get("renderer"), json.dumps(_params(c.get("params")), sort_keys=True),
                     _ray_set(c.get("ray_set"))) for c in cells if selects(sel, c)}
            if len(keys) != 1:
                what = "no cell" if not keys else f"{len(keys)} cells"
                fix = ("check its renderer, params, scene and ray_set against `raybench list`" if not keys
                       else "add scene, params or ray_set until one cell is left")
                out.append(f"targets: {t.name}.{side} ({_describe(sel)}) selects {what} of the suite; {fix}")
    return out


@dataclass
class Verdict:
    """One target on one machine: the per-run ratios, their median and interval, the verdict."""

    name: str
    what: str
    machine: str
    bound: str  # "≥ 1.0" / "≤ 0.25"
    ratios: list[float]
    ratio: compare.Ratio
    verdict: str  # met | missed | undecided
    note: str = ""
    runs: list[str] = field(default_factory=list)

    def row(self) -> dict[str, Any]:
        r = self.ratio
        return {"target": self.name, "what": self.what, "machine": self.machine, "bound": self.bound,
                "runs": len(self.ratios), "ratios": [round(x, 4) for x in self.ratios],
                "median": None if not math.isfinite(r.median) else r.median, "lo": r.lo, "hi": r.hi,
                "confidence": r.confidence, "verdict": self.verdict, "note": self.note}


def _bound(t) -> str:
    return f"≥ {t.at_least:g}" if t.at_least is not None else f"≤ {t.at_most:g}"


def _side_value(rows: pd.DataFrame, selector, metric: str) -> tuple[float | None, str]:
    """The metric of the one row ``selector`` picks among one run's rows, or (None, why)."""
    picked = rows[[selects(selector, r) for r in rows.to_dict("records")]] if len(rows) else rows
    if len(picked) == 0:
        return None, "no ok cell"
    if len(picked) > 1:
        return None, f"{len(picked)} cells selected"
    v = picked.iloc[0].get(metric)
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None, f"no {metric}"
    return (v, "") if math.isfinite(v) else (None, f"no {metric}")


def evaluate(df: pd.DataFrame, targets, confidence: float = compare.CONFIDENCE) -> list[Verdict]:
    """Every target's verdict per machine from the store rows ``df`` (all runs)."""
    ok = df[(df["status"] == "ok")]
    if "wrong" in ok.columns:
        ok = ok[~ok["wrong"].fillna(False).astype(bool)]
    machine_col = "machine_id" if "machine_id" in ok.columns else None
    groups = ok.groupby(ok[machine_col].fillna("?")) if machine_col else [("?", ok)]
    need = compare.min_observations(confidence)
    out = []
    for t in targets:
        for machine, rows in groups:
            ratios, runs, why = [], [], []
            for run_id, run_rows in rows.groupby("run_id", sort=False):
                num, a = _side_value(run_rows, t.numerator, t.metric_of("numerator"))
                den, b = _side_value(run_rows, t.denominator, t.metric_of("denominator"))
                if num is None or den is None or den == 0:
                    why.append(f"run {run_id}: " + (a or b or "denominator is 0"))
                    continue
                ratios.append(num / den)
                runs.append(str(run_id))
            ratio = compare.across_runs(ratios, confidence)
            notes = []
            if len(ratios) < need:
                notes.append(f"{len(ratios)} run(s): {need} decide at {confidence:.0%} "
                             f"(raybench run SUITE --runs {need})")
            if why:
                notes.append(f"{len(why)} run(s) left out ({why[0]})")
            label = rows["machine"].dropna().astype(str) if "machine" in rows else pd.Series([], dtype=str)
            shown = f"{label.iloc[0]} ({machine})" if len(label) and machine != "?" else str(machine)
            out.append(Verdict(t.name, t.what or f"{t.metric_of('numerator')} ratio", shown, _bound(t),
                               ratios, ratio, compare.meets(ratio, t.at_least, t.at_most), "; ".join(notes), runs))
    return out


def table_rows(verdicts: list[Verdict]) -> list[list[str]]:
    """Text cells of the targets table (target, machine, runs, median and interval, verdict, note)."""
    rows = []
    for v in verdicts:
        r = v.ratio
        interval = f"{r.lo:.3g}–{r.hi:.3g}" if r.lo is not None and r.hi is not None else "—"
        median = f"{r.median:.3g}" if math.isfinite(r.median) else "—"
        rows.append([v.name, v.what, v.bound, v.machine, str(len(v.ratios)), median, interval, v.verdict, v.note])
    return rows


def header(confidence: float = compare.CONFIDENCE) -> list[str]:
    return ["target", "what", "bound", "machine", "runs", "median", f"{confidence:.0%} interval", "verdict", "note"]


def stored_targets(runs: dict[str, dict]) -> list[Target]:
    """The targets of the latest run record (``results.load_runs``) whose suite declares any."""
    for info in sorted(runs.values(), key=lambda i: str(i.get("started_at") or ""), reverse=True):
        entries = (info.get("suite_config") or {}).get("targets")
        if entries:
            return parse(entries)
    return []


def from_store(root, suite_targets=None, confidence: float = compare.CONFIDENCE) -> list[Verdict]:
    """Verdicts of a store's runs on ``suite_targets`` (default: the targets its runs recorded).
    Raises ``UserError`` where there is nothing to judge."""
    from harness.errors import UserError
    from harness.store import results

    df = results.load(root)
    targets = list(suite_targets) if suite_targets is not None else stored_targets(results.load_runs(root))
    if not targets:
        raise UserError(f"{root}: its runs' suite declares no targets; add `targets:` to the suite "
                        "(configs/README.md) and run it, or give one with --suite SUITE")
    return evaluate(df, targets, confidence)
