"""Ratios with their uncertainty: every "A is 1.5x B" raybench states comes from here.

Two sources of a ratio between two cells that traced the same rays:

- **within one run** (``within_run``): the per-repeat samples of two cells measured in the same
  interleaved rounds (``measure: rounds``) are paired by round — sample k of each was taken in
  round k, one right after the other, so both met the same state of the machine — and the
  ratio of each pair is one observation. Cells not measured in rounds (``measure: cells``, or
  rows of different runs) are not paired: each side's median gets its own distribution-free
  95 % interval and the ratio's interval is made of their ends (Bonferroni: at least 90 %
  together), which is wider, as it should be.
- **across runs** (``across_runs``): one paired ratio per run (each run a fresh set of processes,
  ``raybench run --runs N``), and the interval over those per-run ratios. A run is the unit
  that varies most on a shared machine (``reports/bvh``: a single run's ratio lands on either
  side of a target from one run to the next), so where a store holds several runs of both
  cells this is the interval a verdict uses.

The interval of a median is the distribution-free one of ``scipy.stats.quantile_test`` (order
statistics, a sign-test interval): it assumes nothing of how timings are distributed, which on
a drifting machine they are not in any known way. A percentile bootstrap was rejected: with five
to ten observations its intervals come out too narrow. Too few observations for the confidence
asked (five for 90 %) give no interval, and the comparison is ``undecided``.

``decide`` turns an interval into a verdict: ``faster`` / ``slower`` when it excludes 1 (a tie),
``undecided`` when it spans it; ``meets`` checks a target (``at_least`` / ``at_most``) the same
way: ``met`` when the whole interval is on the right side, ``missed`` when the whole interval is
on the wrong side, ``undecided`` otherwise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

CONFIDENCE = 0.90


@dataclass(frozen=True)
class Ratio:
    """A median ratio, its interval (None where too few observations), how it was made."""

    median: float
    lo: float | None
    hi: float | None
    n: int  # observations behind it: paired rounds, or runs
    method: str  # "paired rounds" | "unpaired medians" | "runs"
    confidence: float = CONFIDENCE

    def text(self, digits: int = 2) -> str:
        """``1.53× (1.41–1.66)`` or ``1.53× (no interval: 3 paired rounds)``."""
        if not np.isfinite(self.median):
            return "–"
        head = f"{self.median:.{digits}f}×"
        if self.method == "stored medians":
            return f"{head} (medians only: no interval)"
        if self.lo is None or self.hi is None:
            return f"{head} (no interval: {self.n} {self.method})"
        return f"{head} ({self.lo:.{digits}f}–{self.hi:.{digits}f})"


def _clean(x) -> np.ndarray:
    if x is None:
        return np.zeros(0)
    a = np.asarray([float(v) for v in x if v is not None and np.isfinite(float(v)) and float(v) > 0], np.float64)
    return a


def median_interval(x, confidence: float = CONFIDENCE) -> tuple[float | None, float | None]:
    """The distribution-free interval of the median of ``x``; (None, None) when ``x`` has too
    few values for ``confidence``."""
    from scipy.stats import quantile_test

    a = np.asarray([v for v in x if v is not None and np.isfinite(v)], np.float64)
    if len(a) < 2:
        return None, None
    ci = quantile_test(a, q=float(np.median(a)), p=0.5).confidence_interval(confidence_level=confidence)
    lo, hi = float(ci.low), float(ci.high)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None, None
    return lo, hi


def min_observations(confidence: float = CONFIDENCE) -> int:
    """The fewest observations whose extremes bound the median at ``confidence``."""
    n = 2
    while 1.0 - 2.0 * 0.5 ** n < confidence:
        n += 1
    return n


def within_run(slow, fast, paired: bool = True, confidence: float = CONFIDENCE) -> Ratio:
    """How many times faster ``fast`` is than ``slow``: their time samples (seconds, same rays),
    ratio slow / fast. ``paired``: sample k of each was taken in the same round."""
    a, b = _clean(slow), _clean(fast)
    if len(a) == 0 or len(b) == 0:
        return Ratio(float("nan"), None, None, 0, "paired rounds" if paired else "unpaired medians", confidence)
    if paired:
        n = min(len(a), len(b))
        r = a[:n] / b[:n]
        lo, hi = median_interval(r, confidence)
        return Ratio(float(np.median(r)), lo, hi, n, "paired rounds", confidence)
    # Each median's interval at sqrt(confidence)-ish (Bonferroni: 1 - (1 - c) / 2 each).
    each = 1.0 - (1.0 - confidence) / 2.0
    (alo, ahi), (blo, bhi) = median_interval(a, each), median_interval(b, each)
    med = float(np.median(a) / np.median(b))
    if None in (alo, ahi, blo, bhi) or blo <= 0 or bhi <= 0:
        return Ratio(med, None, None, min(len(a), len(b)), "unpaired medians", confidence)
    return Ratio(med, alo / bhi, ahi / blo, min(len(a), len(b)), "unpaired medians", confidence)


def across_runs(ratios, confidence: float = CONFIDENCE) -> Ratio:
    """The median of per-run ratios and its interval over runs."""
    r = _clean(ratios)
    if len(r) == 0:
        return Ratio(float("nan"), None, None, 0, "runs", confidence)
    lo, hi = median_interval(r, confidence)
    return Ratio(float(np.median(r)), lo, hi, len(r), "runs", confidence)


def decide(r: Ratio) -> str:
    """``faster`` (the interval lies above 1), ``slower`` (below), else ``undecided``."""
    if r.lo is None or r.hi is None or not math.isfinite(r.median):
        return "undecided"
    if r.lo > 1.0:
        return "faster"
    if r.hi < 1.0:
        return "slower"
    return "undecided"


def meets(r: Ratio, at_least: float | None = None, at_most: float | None = None) -> str:
    """``met`` / ``missed`` / ``undecided`` for a target on the ratio (see the module docstring)."""
    if r.lo is None or r.hi is None or not math.isfinite(r.median):
        return "undecided"
    if at_least is not None:
        if r.lo >= at_least:
            return "met"
        if r.hi < at_least:
            return "missed"
        return "undecided"
    if at_most is not None:
        if r.hi <= at_most:
            return "met"
        if r.lo > at_most:
            return "missed"
        return "undecided"
    raise ValueError("meets: give at_least or at_most")
