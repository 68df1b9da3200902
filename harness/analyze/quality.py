"""Whether a cell's figures can be trusted: ``wrong`` (its answers disagree with the reference)
and ``noisy`` (its timings were disturbed). Both are judged per cell, from what the cell stored,
so a report, the console and the exit code of ``raybench run`` say the same thing.

Wrong is not fast
-----------------
A cell whose rays come back as NaN, or whose hit/miss or occlusion answers differ from the
reference's on more than ``tolerance`` of the rays, is ``wrong``: its ``status`` stays ``ok``
(it ran), but it is never the fastest renderer, never in a Pareto set, and ``raybench run``
exits 1. The tolerance is the suite's ``tolerance`` key (``DEFAULT_TOLERANCE``, a fraction of
the rays); suites that exist to measure error (hard cases, fronts, levels of detail) set
``tolerance: none`` and then no cell is wrong, whatever it returns.

Why ``hit_mismatch`` and ``occ_mismatch`` and not ``closest_mismatch``: a different triangle at
another distance on a closed mesh is what a level of detail or a fast mode costs by design and
is reported as error; a ray that misses what the reference hits (or a shadow ray that passes
where the reference's is blocked) is an answer no user can ship. The default, one ray in a
thousand, is far above what correct float32 renderers disagree with the float64 oracle on the
bundled scenes (ties at shared edges and vertices: about 1e-5 of the rays) and far below what a
broken traversal gives (a NaN renderer: over 0.9).

Noise
-----
Over a cell's timed repeats (its ``traverse`` samples), a cell is ``noisy`` when any of these
holds (the bounds are stated here, and each is named in ``noise_reason``):

- spread: interquartile range over median above ``SPREAD_MAX``;
- two modes: the sorted samples split at a gap of more than ``GAP_RATIO`` between neighbours,
  with at least one sample on each side (a round whose call met a busy core next to rounds that
  did not; with three to ten samples a gap is the one test of bimodality that means anything —
  Sarle's coefficient and Hartigan's dip need dozens);
- CPU steal above ``STEAL_MAX`` (``harness.run.machine.StealMeter``);
- other processes' CPU time during the timed calls above ``OTHERS_MAX`` of the machine's
  capacity (``others_cpu_frac``: the machine's busy time from ``/proc/stat`` minus the cell
  process's own), the direct measure of a neighbour's load;
- the one-minute load average above ``LOAD_MAX`` runnable tasks per core (a slow proxy of the
  same, kept because it is what a user checks first).

A noisy cell is given more repeats, up to the suite's ``max_repeats``, before it is stored as
noisy (pyperf and hyperfine calibrate the same way); its console line and the report say so.
"""
from __future__ import annotations

import math

import numpy as np

DEFAULT_TOLERANCE = 1e-3
SPREAD_MAX = 0.25
GAP_RATIO = 2.0
STEAL_MAX = 0.05
OTHERS_MAX = 0.25
LOAD_MAX = 1.5
WRONG_METRICS = ("hit_mismatch", "occ_mismatch")


def _num(v) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def wrong_reason(row: dict, tolerance: float | None) -> str | None:
    """Why the ok cell ``row`` is wrong, in one line; None when it is not (or is not ok, or the
    suite measures error: ``tolerance`` None). The reference cell is never wrong: it defines
    the answer."""
    if tolerance is None or row.get("status") != "ok" or row.get("role") == "reference":
        return None
    reasons = []
    nan = _num(row.get("nan_count"))
    if nan:
        reasons.append(f"{int(nan)} ray(s) returned NaN")
    for metric in WRONG_METRICS:
        v = _num(row.get(metric))
        if v is not None and v > tolerance:
            reasons.append(f"{metric} {v:.3g} > tolerance {tolerance:g}")
    return "; ".join(reasons) or None


def mark_wrong(row: dict, tolerance: float | None) -> dict:
    """``row`` with ``wrong`` and ``wrong_reason`` set (``wrong`` null where not judged: a cell
    that did not run ok)."""
    reason = wrong_reason(row, tolerance)
    judged = row.get("status") == "ok"
    return {**row, "wrong": (reason is not None) if judged else None, "wrong_reason": reason}


def has_gap(samples, ratio: float = GAP_RATIO) -> bool:
    """Whether the sorted samples split in two at a gap wider than ``ratio`` (see the module
    docstring)."""
    a = np.sort(np.asarray([x for x in samples if x is not None and x > 0], np.float64))
    if len(a) < 2:
        return False
    return bool(np.any(a[1:] / a[:-1] > ratio))


def spread(samples) -> float | None:
    """Interquartile range over median, None for fewer than two samples."""
    a = np.asarray([x for x in samples if x is not None and np.isfinite(x)], np.float64)
    if len(a) < 2:
        return None
    med = float(np.median(a))
    q1, q3 = np.percentile(a, [25, 75])
    return float(q3 - q1) / med if med > 0 else None


def noise_reasons(samples, steal: float | None = None, others: float | None = None,
                  load_per_core: float | None = None) -> list[str]:
    """The bounds of the module docstring that the timed repeats broke; empty when quiet."""
    out = []
    s = spread(samples)
    if s is not None and s > SPREAD_MAX:
        out.append(f"spread {s:.0%} > {SPREAD_MAX:.0%}")
    if has_gap(samples):
        out.append(f"two modes (a gap > {GAP_RATIO:g}x between samples)")
    if steal is not None and steal > STEAL_MAX:
        out.append(f"CPU steal {steal:.0%} > {STEAL_MAX:.0%}")
    if others is not None and others > OTHERS_MAX:
        out.append(f"other processes used {others:.0%} of the CPUs > {OTHERS_MAX:.0%}")
    if load_per_core is not None and load_per_core > LOAD_MAX:
        out.append(f"load {load_per_core:.2g} per core > {LOAD_MAX:g}")
    return out
