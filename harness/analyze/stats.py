"""Timing verdicts from raw samples: a median ratio beyond a factor AND a significant U test.

The rule, per compared (cell, metric) with base samples ``a`` and current samples ``b``
(seconds, lower is better):

- ``ratio = median(b) / median(a)``;
- ``p_worse`` / ``p_better``: one-sided Mann–Whitney U tests (``scipy.stats.mannwhitneyu``,
  ``alternative="greater"`` / ``"less"``) of ``b`` against ``a``, Holm-corrected over every
  comparison of the gate (``holm``), so ten cells do not give ten chances of a false alarm;
- verdict ``worse`` when ``ratio > factor`` and the corrected ``p_worse < alpha``; ``better``
  when ``ratio < 1 / factor`` and the corrected ``p_better < alpha``; ``same`` when the ratio is
  inside ``[1 / factor, factor]``; ``not significant`` when the ratio is outside but the test
  is not (too few samples, or samples too spread to tell).

Why both: the factor alone cries wolf on a shared machine whenever one run's median lands in a
noisy minute (a fixed 25 % threshold on one median was tried and failed on 2 shared cores); the
test alone flags 2 % differences that are real but irrelevant. asv uses the same pair (a factor
and a U test on raw samples); rustc-perf's Q3 + 3·IQR rule needs a history of many runs, which
a pull request does not have. The U test is rank-based, so one stalled repeat cannot drag a
verdict the way it drags a mean.

Significance must be reachable: with ``n`` samples a side the smallest one-sided exact p is
``1 / C(2n, n)`` (``min_p``); ``needed_samples`` says how many a side the Holm-corrected alpha
needs, and the gate notes when a comparison had fewer.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

ALPHA = 0.01


@dataclass(frozen=True)
class Compared:
    ratio: float  # median(current) / median(base)
    p_worse: float  # one-sided: current is slower
    p_better: float  # one-sided: current is faster
    n_base: int
    n_current: int


def compare(base, current) -> Compared:
    """Median ratio and one-sided U-test p-values of two sample sets (any positive unit)."""
    from scipy.stats import mannwhitneyu

    a = np.asarray([x for x in base if x is not None and np.isfinite(x)], np.float64)
    b = np.asarray([x for x in current if x is not None and np.isfinite(x)], np.float64)
    if len(a) == 0 or len(b) == 0:
        return Compared(float("nan"), float("nan"), float("nan"), len(a), len(b))
    ma = float(np.median(a))
    ratio = float(np.median(b)) / ma if ma > 0 else float("nan")
    if len(a) < 2 or len(b) < 2 or np.ptp(np.concatenate([a, b])) == 0:
        # One sample a side (a median from an old store) or all equal: no test is possible.
        return Compared(ratio, float("nan"), float("nan"), len(a), len(b))
    p_worse = float(mannwhitneyu(b, a, alternative="greater").pvalue)
    p_better = float(mannwhitneyu(b, a, alternative="less").pvalue)
    return Compared(ratio, p_worse, p_better, len(a), len(b))


def holm(pvalues) -> np.ndarray:
    """Holm–Bonferroni adjusted p-values (NaN stays NaN and does not count as a test)."""
    p = np.asarray(pvalues, np.float64)
    out = np.full(p.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    m = len(ok)
    if m == 0:
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out


def min_p(n_base: int, n_current: int) -> float:
    """The smallest one-sided exact Mann–Whitney p-value with these sample counts."""
    return 1.0 / math.comb(n_base + n_current, n_base)


def needed_samples(tests: int, alpha: float = ALPHA) -> int:
    """Samples a side for which a complete separation is significant after Holm over ``tests``."""
    n = 2
    while min_p(n, n) >= alpha / max(1, tests):
        n += 1
    return n


# A slowdown this large is a regression even where the samples are too few for the test: a
# 61x slower build on three samples a side is not "not significant". The paired gate fails it,
# after first taking the rounds that could decide it; there both sides ran interleaved on one
# machine, where run-to-run swings stay far below the factor. A stored baseline's few samples
# come from another run, often another machine, where cells of a millisecond can swing past it
# under load, so the stored gate only says so on the verdict line.
UNDECIDABLE_FACTOR = 4.0


def verdict(ratio: float, p_worse_adj: float, p_better_adj: float, factor: float,
            alpha: float = ALPHA) -> str:
    """better | same | worse | not significant (see the module docstring)."""
    if not np.isfinite(ratio):
        return "not significant"
    if 1.0 / factor <= ratio <= factor:
        return "same"
    if ratio > factor:
        return "worse" if np.isfinite(p_worse_adj) and p_worse_adj < alpha else "not significant"
    return "better" if np.isfinite(p_better_adj) and p_better_adj < alpha else "not significant"


def judge(comparisons: list[Compared], factor: float, alpha: float = ALPHA,
          untested_fails: bool = True) -> list[dict]:
    """One dict per comparison: ratio, raw and Holm-adjusted p (of the direction the ratio
    points to), verdict, and a note when significance was out of reach. ``untested_fails``:
    a comparison past UNDECIDABLE_FACTOR that could not reach significance is ``worse``
    (the paired gate, which first took the rounds that could decide it); otherwise it stays
    ``not significant`` and its note says how far past the factor it is."""
    adj_w = holm([c.p_worse for c in comparisons])
    adj_b = holm([c.p_better for c in comparisons])
    tests = int(np.isfinite([c.p_worse for c in comparisons]).sum())
    out = []
    for c, aw, ab in zip(comparisons, adj_w, adj_b):
        slower = np.isfinite(c.ratio) and c.ratio >= 1.0
        p, p_adj = (c.p_worse, aw) if slower else (c.p_better, ab)
        v = verdict(c.ratio, aw, ab, factor, alpha)
        note = ""
        needed = None
        if v == "not significant":
            if not np.isfinite(c.p_worse):
                note = "no samples to test (medians only)"
            elif min_p(c.n_base, c.n_current) >= alpha / max(1, tests):
                needed = needed_samples(tests, alpha)
                note = (f"{c.n_base}+{c.n_current} samples cannot reach p < {alpha:g}/{tests}; "
                        f"take {needed} a side")
            if np.isfinite(c.ratio) and c.ratio > UNDECIDABLE_FACTOR:
                if untested_fails:
                    v = "worse"
                    note = (note + "; " if note else "") + \
                        f"failed untested: {c.ratio:.3g}x is past {UNDECIDABLE_FACTOR:g}x"
                else:
                    note = (note + "; " if note else "") + \
                        (f"UNTESTED: {c.ratio:.3g}x is past {UNDECIDABLE_FACTOR:g}x on too few samples "
                         "to decide; the paired gate (raybench gate --against REV) takes the rounds that would")
        out.append({"ratio": c.ratio, "p": p, "p_holm": p_adj, "verdict": v, "note": note,
                    "n_base": c.n_base, "n_current": c.n_current, "needed": needed})
    return out
