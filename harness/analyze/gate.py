"""Regression gate: compare current results with a baseline; fail on a slower or less correct cell.

    raybench gate RESULTS --baseline FILE_OR_STORE     a stored baseline (harness.analyze.baseline)
    raybench gate --against REV [SUITE]                 paired: base and head traced side by side

Both forms end in ``evaluate``, which compares two baseline dicts (a store becomes one through
``harness.analyze.baseline.from_store``), cell by cell. Cells are matched by what they measure —
what they measure (``baseline.measure_key``), not by label or ``cell_id``.

A matched cell regresses when
- it was ``ok`` in the baseline and is not ``ok`` now (a crash or timeout is the worst slowdown);
- a deterministic metric (hits, occlusions, nodes and triangles per ray, tree bytes, mismatch
  and leak fractions, NaN count; ``baseline.DETERMINISTIC``) differs by more than the tolerance
  the baseline stores for it — in either direction: the tolerances are exact for the harness's
  own renderers, so an improvement also means the committed baseline is stale and must be
  rewritten (the output names the command);
- ``traverse_s`` or ``build_s`` (gated separately, from raw samples) is ``worse`` by the rule of
  ``harness.analyze.stats``: median ratio beyond a factor AND a Holm-corrected one-sided
  Mann–Whitney U test below ``alpha``.

The factor depends on how the timings were taken:
- ``PAIRED_FACTOR`` for a paired run (base and head interleaved in rounds on one machine; see
  ``harness.run.paired``): both sides share every drift of the machine;
- ``STORED_FACTOR`` against a stored baseline of the same machine class (same ``machine``
  label): runs minutes or days apart differ by more than the interleaved sides of one run;
- against a baseline of another machine, only normalised ratios are compared: each cell's
  samples divided by the median of the anchor renderer's (``--anchor``) on the same scene and
  machine in the same run, with ``STORED_FACTOR``; the output says so. Absolute times from two
  machines are never compared. The machine is decided per cell (its row's ``machine`` label),
  since the cells of a distributed run ran on several; a gate where only some cells moved
  machine is ``mixed``.
Cells are matched by what they measure (``baseline.measure_key``: scene and triangle count, ray
set, resolution, renderer and its resolved parameters), never by label or ``cell_id``. A cell
only in the results is ``new``; a baseline cell missing from the results is ``missing`` and fails
the gate unless ``allow_missing`` (``--allow-missing``: gating a slice of a suite). A baseline of
another suite, a gate with no matched cell, or a baseline of another format is unusable input
(exit 2), never a vacuous pass. A timing whose samples cannot reach significance but whose
median ratio passes ``stats.UNDECIDABLE_FACTOR`` fails (``worse``, with a note saying how many
samples would decide); the paired gate first takes that many rounds of such cells
(``harness.run.paired.paired_gate``).
Exit codes (``harness.cli.gate``): 0 pass, 1 regression, 2 unusable input.

Like report, the gate reads stored results only and never imports the runner.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from harness.analyze import baseline as bl
from harness.analyze import stats
from harness.errors import UserError

KEY = bl.KEY
# The smallest change worth a red build, not a noise bound: in A/A runs of configs/gate.yaml on
# a loaded shared 2-core machine (reports/gate/README.md) half of the unchanged cells' median
# traversal ratios fell outside 1/1.1..1.1, so the factor alone would cry wolf in most runs;
# what keeps unchanged code passing there is the Holm-corrected U test, which never came near
# alpha. A wider factor (1.15, 1.2) was rejected: it only hides slowdowns the test can prove on
# a quieter machine.
PAIRED_FACTOR = 1.10
# Run-to-run medians of one suite on a shared 2-core machine move by 10-20 %; 1/(1-0.25)
# keeps the old ``--max-slowdown 0.25`` meaning (a quarter less throughput).
STORED_FACTOR = 1.0 / (1.0 - 0.25)
UPDATE_HINT = "raybench baseline RESULTS -o {baseline}"


@dataclass(frozen=True)
class Thresholds:
    """Kept for callers of the first gate: ``max_slowdown`` is the throughput drop allowed
    against a stored baseline (factor 1 / (1 - max_slowdown)); ``max_error_increase`` is added
    to every mismatch fraction's stored tolerance."""

    max_slowdown: float = 0.25
    max_error_increase: float = 0.0


@dataclass
class Outcome:
    passed: bool
    cells: pd.DataFrame  # one row per cell on either side: verdict ok | regressed | new | gone
    metrics: pd.DataFrame  # one row per compared (cell, metric)
    notes: list[str] = field(default_factory=list)
    mode: str = "stored"
    first_flagged: list[str] = field(default_factory=list)  # paired: cells re-run after a first "worse"

    @property
    def matched(self) -> int:
        return int(self.cells["verdict"].isin(["ok", "regressed"]).sum())

    def count(self, verdict: str) -> int:
        return int((self.cells["verdict"] == verdict).sum())

    def flagged(self) -> list[str]:
        """Keys of cells whose timing verdict is worse (what a paired gate re-runs)."""
        m = self.metrics
        if m.empty:
            return []
        return sorted(set(m.loc[(m["kind"] == "timing") & (m["verdict"] == "worse"), "key"]))

    def undecided(self, factor: float) -> dict[str, int]:
        """Cells slower than ``factor`` whose samples could not reach significance: key -> samples
        a side that would decide (what a paired gate takes more rounds of)."""
        m = self.metrics
        if m.empty:
            return {}
        t = m[(m["kind"] == "timing") & (m["verdict"] == "not significant") & (m["ratio"] > factor)
              & m["needed"].notna()]
        out: dict[str, int] = {}
        for key, n in zip(t["key"], t["needed"]):
            out[key] = max(out.get(key, 0), int(n))
        return out


def _machine_label(data: dict) -> str | None:
    label = (data.get("machine") or {}).get("label")
    if label:
        return label
    labels = {c.get("machine") for c in data["cells"].values() if c.get("machine")}
    return next(iter(labels)) if len(labels) == 1 else None


def _cell_machine(cell: dict, data: dict) -> str | None:
    """The machine class of one cell: its own row's label (cells of a distributed run ran on
    several machines), else the side's."""
    return cell.get("machine") or _machine_label(data)


def default_anchor(*sides: dict) -> str | None:
    """The renderer that normalises timings across machines when ``--anchor`` is not given: the
    suite's reference (the renderer of the cells stored with role ``reference``), the baseline's
    first. None where no cell says (baseline files written before cells kept their role)."""
    for data in sides:
        refs = [c["renderer"] for c in data["cells"].values() if c.get("role") == "reference"]
        if refs:
            return max(set(refs), key=refs.count)
    return None


def _anchor_medians(data: dict, anchor: str | None) -> dict[tuple, dict[str, float]]:
    out = {}
    for c in data["cells"].values():
        if c["renderer"] == anchor and c["status"] == "ok":
            where = (c["scene"], c["triangles"], c["width"], c["height"], _cell_machine(c, data))
            out.setdefault(where, {m: float(np.median(c["timing"][m])) if c["timing"].get(m) else np.nan
                                   for m in bl.TIMING})
    return out


def _det_row(metric: str, b, c, tol: float) -> dict | None:
    if b is None and c is None:
        return None
    if b is None:
        return {"baseline": None, "current": c, "verdict": "new", "fails": False,
                "note": "not in the baseline"}
    if c is None:
        return {"baseline": b, "current": None, "verdict": "changed", "fails": True,
                "note": "missing now"}
    diff = float(c) - float(b)
    if abs(diff) <= tol:
        return {"baseline": b, "current": c, "verdict": "same", "fails": False, "note": ""}
    if metric in bl.UNSIGNED:
        v = "changed"
    else:
        v = "worse" if diff > 0 else "better"
    note = f"differs by {diff:+.6g} (tolerance {tol:g})"
    if v == "better":
        note += "; better, but the baseline is exact: update it"
    return {"baseline": b, "current": c, "verdict": v, "fails": True, "note": note}


# Above this share of CPU time taken by the hypervisor during a cell's timed repeats, its timing
# says more about the host's other guests than about the code (harness.run.machine.cpu_times);
# the report names such cells too.
STEAL_WARN = 0.05


def _steal(cell: dict | None) -> float | None:
    v = (cell or {}).get("steal_frac")
    return float(v) if isinstance(v, (int, float)) and np.isfinite(v) else None


def _steal_notes(cur_cells: dict, base_cells: dict, bad_timing: dict) -> list[str]:
    """Notes on cells timed while the host took more than STEAL_WARN of the CPU time: each
    slower cell measured so (a re-run on a quiet machine decides it; the verdict stands), and a
    count of the others. Stores without the column give none."""
    notes, others = [], []
    for key in sorted(set(cur_cells) | set(base_cells)):
        sides = [(name, _steal(cells.get(key))) for name, cells in (("baseline", base_cells), ("now", cur_cells))]
        busy = [(name, v) for name, v in sides if v is not None and v > STEAL_WARN]
        if not busy:
            continue
        where = ", ".join(f"{v:.0%} {name}" for name, v in busy)
        if key in bad_timing:
            notes.append(f"{key}: slower, but timed under CPU steal ({where}): the host's other work "
                         "slows a cell without any change of its own; re-run it on a quiet machine "
                         "before trusting the verdict.")
        else:
            others.append(max(v for _, v in busy))
    if others:
        notes.append(f"{len(others)} other cell(s) were timed under more than {STEAL_WARN:.0%} CPU steal "
                     f"(up to {max(others):.0%}); their timings are less certain.")
    return notes


def _match(cur: dict, base: dict) -> tuple[dict, dict]:
    """Both sides' cells under one name per measured cell (``baseline.measure_key``: scene,
    triangles, ray set, resolution, renderer and resolved parameters), the current side's key
    naming it where both have it: two labels of the same parameters are one cell."""
    by_cur = {bl.measure_key(c, k): k for k, c in cur.items()}
    by_base = {bl.measure_key(c, k): k for k, c in base.items()}
    names = {mk: by_cur.get(mk) or by_base[mk] for mk in set(by_cur) | set(by_base)}
    seen: dict[str, int] = {}
    for name in names.values():
        seen[name] = seen.get(name, 0) + 1
    # one label on two parameter sets (a renderer's defaults changed): the parameters tell them apart
    names = {mk: (n if seen[n] == 1 else f"{n} {mk[-1]}") for mk, n in names.items()}
    return ({names[mk]: cur[k] for mk, k in by_cur.items()}, {names[mk]: base[k] for mk, k in by_base.items()})


def evaluate(current: dict, base: dict, th: Thresholds = Thresholds(), *, factor: float | None = None,
             alpha: float = stats.ALPHA, anchor: str | None = None, paired: bool = False,
             allow_missing: bool = False) -> Outcome:
    """Compare two baseline dicts (``harness.analyze.baseline``): the current one and the base."""
    cs, bs = current.get("suite"), base.get("suite")
    if cs and bs and cs != bs:
        raise UserError(f"{base.get('source') or 'the baseline'} is of suite {bs!r}, the results of {cs!r}: a gate "
                        "compares runs of one suite. Give a baseline of the same suite (raybench baseline "
                        "RESULTS -o FILE).")
    cur_cells, base_cells = _match(current["cells"], base["cells"])
    notes: list[str] = []
    same_machine = paired or (_machine_label(current) == _machine_label(base)
                              and _machine_label(base) is not None)
    if factor is None:
        factor = PAIRED_FACTOR if paired else 1.0 / (1.0 - th.max_slowdown)
    mode = "paired" if paired else ("stored" if same_machine else "normalised")
    anchor = anchor or default_anchor(base, current)
    anchors_b, anchors_c = _anchor_medians(base, anchor), _anchor_medians(current, anchor)
    n_same = n_other = 0
    other_pairs: set[tuple] = set()
    cell_rows, det_rows, timing = [], [], []  # timing: (key, metric, label, scene, base samples, cur samples, normalised)
    for key in sorted(set(cur_cells) | set(base_cells)):
        c, b = cur_cells.get(key), base_cells.get(key)
        ref = c or b
        out = {"key": key, "scene": ref["scene"], "label": ref.get("label") or ref["renderer"],
               "verdict": "ok", "reasons": ""}
        if b is None or c is None:
            out["verdict"] = "new" if b is None else "missing"
            cell_rows.append(out)
            continue
        reasons = []
        if b["status"] == "ok" and c["status"] != "ok":
            reasons.append(f"status {b['status']} -> {c['status']}")
        if b["status"] == "ok" and c["status"] == "ok":
            tol = dict(b.get("tolerance") or {})
            for metric in bl.DETERMINISTIC:
                t = float(tol.get(metric, 0.0))
                if metric in bl.FRACTIONS:
                    t += th.max_error_increase
                r = _det_row(metric, b["metrics"].get(metric), c["metrics"].get(metric), t)
                if r is None:
                    continue
                if paired and r["fails"]:
                    # Base and head are two commits: a changed count is the change under review,
                    # gated against the committed baseline, not here.
                    r = dict(r, fails=False, note=r["note"].split(";")[0] + "; informational in a paired run")
                det_rows.append({"key": key, "scene": ref["scene"], "label": out["label"], "metric": metric,
                                 "kind": "exact", "ratio": np.nan, "p": np.nan, **r})
                if r["fails"]:
                    reasons.append(f"{metric} {r['baseline']} -> {r['current']} ({r['verdict']})")
            # Per cell, not per store: a distributed run's cells ran on several machines.
            mb, mc = _cell_machine(b, base), _cell_machine(c, current)
            normalised = not paired and not (mb is not None and mb == mc)
            if normalised:
                n_other += 1
                other_pairs.add((mb, mc))
            else:
                n_same += 1
            for metric in bl.TIMING:
                sb, sc = list(b["timing"].get(metric) or []), list(c["timing"].get(metric) or [])
                if not sb or not sc:
                    continue
                if normalised:
                    where = (ref["scene"], ref["triangles"], ref["width"], ref["height"])
                    if ref["renderer"] == anchor:
                        continue
                    ab = anchors_b.get(where + (mb,), {}).get(metric)
                    ac = anchors_c.get(where + (mc,), {}).get(metric)
                    if not ab or not ac or not np.isfinite(ab) or not np.isfinite(ac):
                        notes.append(f"{key}: {metric} not compared: no {anchor or 'anchor'} cell on this "
                                     "scene and machine on both sides" + ("" if anchor else
                                     " (no reference cell names one: give --anchor RENDERER)"))
                        continue
                    sb, sc = [x / ab for x in sb], [x / ac for x in sc]
                timing.append((key, metric, out["label"], ref["scene"], sb, sc, normalised))
        elif b["status"] != "ok" and c["status"] == "ok":
            out["reasons"] = f"now ok (was {b['status']})"
        out["_reasons"] = reasons
        cell_rows.append(out)

    if not paired and n_other:
        mode = "normalised" if not n_same else "mixed"
        pairs = ", ".join(f"{b!r} in the baseline, {c!r} now" for b, c in sorted(other_pairs, key=str))
        notes.append(f"machines differ ({pairs}) for {n_other} of {n_same + n_other} cells: their timings "
                     f"are compared only as ratios to {anchor}'s time on the same scene and machine in "
                     "the same run, never as absolute seconds.")
    elif not paired and n_same:
        mode = "stored"
    judged = stats.judge([stats.compare(sb, sc) for *_, sb, sc, _ in timing], factor, alpha,
                         untested_fails=paired)
    time_rows = []
    for (key, metric, label, scene, sb, sc, normalised), j in zip(timing, judged):
        unit = "" if normalised else " s"
        time_rows.append({"key": key, "scene": scene, "label": label, "metric": metric + (" / anchor" if normalised else ""),
                          "kind": "timing", "baseline": float(np.median(sb)), "current": float(np.median(sc)),
                          "ratio": j["ratio"], "p": j["p_holm"], "verdict": j["verdict"],
                          "fails": j["verdict"] == "worse", "note": j["note"], "unit": unit,
                          "n": f"{j['n_base']}+{j['n_current']}", "needed": j.get("needed")})
    bad_timing = {}
    for r in time_rows:
        if r["fails"]:
            bad_timing.setdefault(r["key"], []).append(
                f"{r['metric']} {r['ratio']:.2f}x slower (p = {r['p']:.2g})")
    notes += _steal_notes(cur_cells, base_cells, bad_timing)
    for out in cell_rows:
        reasons = out.pop("_reasons", None)
        if reasons is None:
            continue
        reasons = reasons + bad_timing.get(out["key"], [])
        if reasons:
            out["verdict"] = "regressed"
            out["reasons"] = "; ".join(reasons)
    cells = pd.DataFrame(cell_rows, columns=["key", "scene", "label", "verdict", "reasons"])
    metrics = pd.DataFrame(det_rows + time_rows,
                           columns=["key", "scene", "label", "metric", "kind", "baseline", "current", "ratio",
                                    "p", "verdict", "fails", "note", "unit", "n", "needed"])
    matched = int(cells["verdict"].isin(["ok", "regressed"]).sum())
    if matched == 0:
        raise UserError(f"{current.get('source') or 'the results'} and {base.get('source') or 'the baseline'} "
                        "share no cell (same scene, renderer, params and resolution); gate against a "
                        "baseline of the same suite.")
    missing = int((cells["verdict"] == "missing").sum())
    passed = bool((cells["verdict"] != "regressed").all()) and (allow_missing or missing == 0)
    if missing and not allow_missing:
        notes.append(f"{missing} baseline cell(s) of the same suite are missing from the results: a cell that "
                     "no longer runs is a regression the timings cannot show. Run the whole suite, or pass "
                     "--allow-missing to gate a part of it.")
    both_ok = sum(1 for k in set(cur_cells) & set(base_cells)
                  if cur_cells[k]["status"] == "ok" and base_cells[k]["status"] == "ok")
    if passed and both_ok == 0:
        raise UserError("no cell ran ok on both sides (every matched cell failed, was skipped or is "
                        "unavailable), so nothing was compared; check the renderers with `raybench renderers`.")
    if not time_rows:
        notes.append("no timing was compared (no ok cell with samples on both sides).")
    return Outcome(passed, cells, metrics, notes, mode)


def compare(current: pd.DataFrame, base: pd.DataFrame, th: Thresholds = Thresholds()) -> pd.DataFrame:
    """One row per cell on either side: verdict (ok | regressed | new | missing) and reasons."""
    return evaluate(bl.from_frame(current), bl.from_frame(base), th).cells


def gate(current: str | Path, baseline: str | Path, th: Thresholds = Thresholds(),
         anchor: str | None = None) -> tuple[bool, pd.DataFrame]:
    """(passed, per-cell table) for a current store and a baseline (JSON file or store folder)."""
    out = gate_outcome(current, baseline, th, anchor=anchor)
    return out.passed, out.cells


def gate_outcome(current: str | Path, baseline: str | Path, th: Thresholds = Thresholds(),
                 anchor: str | None = None) -> Outcome:
    cur = bl.from_store(current)
    base = bl.load(baseline)
    return evaluate(cur, base, th, anchor=anchor)


def _fmt(v, unit: str = "") -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return ""
    if unit == " s":
        return f"{float(v) * 1e3:.4g} ms"
    if isinstance(v, (int, np.integer)) or (isinstance(v, float) and float(v).is_integer() and abs(v) >= 1):
        return f"{int(v)}"
    return f"{float(v):.6g}"


def print_outcome(out: Outcome, title: str, update_hint: str | None = None, show_same_exact: bool = False) -> None:
    """The table of every compared metric, then one summary line (what a CI log shows)."""
    from rich.console import Console
    from rich.table import Table

    console = Console(width=200)
    t = Table(title=title)
    for col in ("scene", "cell", "metric", "baseline", "current", "ratio", "p (Holm)", "verdict", "note"):
        t.add_column(col)
    styles = {"worse": "red", "changed": "red", "better": "green", "same": "", "not significant": "yellow",
              "new": "yellow"}
    m = out.metrics
    hidden = 0
    for _, r in m.iterrows():
        if r["kind"] == "exact" and r["verdict"] == "same" and not show_same_exact:
            hidden += 1
            continue
        st = styles.get(r["verdict"], "")
        verdict = f"[{st}]{r['verdict']}[/{st}]" if st else r["verdict"]
        unit = r["unit"] if isinstance(r["unit"], str) else ""
        t.add_row(str(r["scene"]), str(r["label"]), str(r["metric"]), _fmt(r["baseline"], unit),
                  _fmt(r["current"], unit), "" if not np.isfinite(r["ratio"]) else f"{r['ratio']:.3f}",
                  "" if not np.isfinite(r["p"]) else f"{r['p']:.2g}", verdict, str(r["note"] or ""))
    console.print(t)
    exact = m[m["kind"] == "exact"]
    if hidden:
        print(f"{hidden} exact metrics of {exact['key'].nunique()} cells are the same as the baseline "
              "(--all lists them).")
    for _, c in out.cells.iterrows():
        if c["verdict"] in ("new", "missing"):
            print(f"{c['verdict']}: {c['key']}")
        elif c["verdict"] == "regressed":
            print(f"REGRESSED {c['scene']} / {c['label']}: {c['reasons']}")
    for note in out.notes:
        print(f"note: {note}")
    n_bad = int((out.cells["verdict"] == "regressed").sum())
    timing = m[m["kind"] == "timing"]
    counts = ", ".join(f"{k} {v}" for k, v in timing["verdict"].value_counts().items())
    undecided = int(((timing["verdict"] == "not significant") & (timing["note"].astype(str) != "")).sum()) \
        if len(timing) else 0
    tail = f"; {undecided} timing(s) could not be judged: see their notes" if undecided else ""
    print(f"gate ({out.mode}): {'passed' if out.passed else 'FAILED'} ({n_bad} regressed of {out.matched} "
          f"matched cells, {out.count('new')} new, {out.count('missing')} missing; timing: {counts or 'none'}"
          f"{tail})")
    if update_hint and (exact["fails"].any() if len(exact) else False):
        print(f"If the change is intended, update the baseline: {update_hint}")
