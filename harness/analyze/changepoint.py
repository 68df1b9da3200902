"""Steps in a metric's history across commits, by penalised change-point detection.

``steps(values)`` returns the indices where a piecewise-constant fit of the series changes
level. The fit is ``ruptures.Pelt`` (exact optimal partitioning with pruning) with the ``l2``
cost on the log of the values, so a step is relative (a 1.3x slowdown of a 2 ms cell and of a
2 s cell look alike), fitted to the series after a running median of 3 (one noisy run is not a
level), with a penalty of ``PENALTY * sigma^2 * log n``, where ``sigma`` is the series' own
noise, estimated robustly from the raw first differences (MAD / 0.6745 / sqrt 2) and floored
at ``noise_floor`` (relative). BIC's factor 2 was tried first: on simulated 15-run histories
with 5 % noise it marked steps in pure noise and around single spikes; 8 rarely does and still
finds a 1.2x step in the middle. A pairwise diff of neighbours
was rejected: on noisy timings it flags every noisy commit, and it cannot tell a step (the level
stays moved) from a spike (one bad run). Deterministic metrics get a tiny floor, so any lasting
change of a count is a step.

A step at index ``i`` entered between commit ``i - 1`` and commit ``i`` of the series; when
not every commit was measured, that is the commit range to bisect.
"""
from __future__ import annotations

import numpy as np

TIMING_NOISE_FLOOR = 0.02  # relative: steps below a few per cent are not worth a mark
EXACT_NOISE_FLOOR = 1e-9
PENALTY = 8.0


def noise(logs: np.ndarray) -> float:
    """Robust standard deviation of a series' point noise from its first differences."""
    if len(logs) < 3:
        return 0.0
    d = np.diff(logs)
    return float(np.median(np.abs(d - np.median(d))) / 0.6745 / np.sqrt(2.0))


def steps(values, noise_floor: float = TIMING_NOISE_FLOOR, min_size: int = 3) -> list[int]:
    """Indices ``i`` (1 <= i < n) where the level changes between values[i-1] and values[i].

    values : (n,) positive floats in commit order (NaN entries are left out of the fit and the
    indices refer to the original positions). Zeros (an exact count of 0) are shifted with the
    rest by a small constant before the log.
    ``min_size``: shortest segment. 3 keeps a one- or two-run spike (a noisy CI run) from being
    a pair of steps (2 was tried: a single 1.6x spike in 5 % noise came out as two steps); the
    price is that a step is marked only once three runs after it are in the history — the
    gate, not the history, is what catches the newest commit.
    """
    import ruptures

    v = np.asarray(values, np.float64)
    keep = np.flatnonzero(np.isfinite(v))
    if len(keep) < 2 * min_size:
        return []
    x = v[keep]
    shift = 1.0 if (x <= 0).any() else 0.0
    logs = np.log(x + shift)
    sigma = max(noise(logs), noise_floor)
    pen = PENALTY * sigma ** 2 * np.log(len(logs))
    smooth = logs.copy()
    if len(logs) >= 3:
        smooth[1:-1] = np.median(np.c_[logs[:-2], logs[1:-1], logs[2:]], axis=1)
    algo = ruptures.Pelt(model="l2", min_size=min_size, jump=1).fit(smooth.reshape(-1, 1))
    # ruptures' l2 cost is the sum of squared deviations; the penalty is per change point.
    bkps = algo.predict(pen=pen)
    return [int(keep[b]) for b in bkps[:-1]]


def segments(values, breaks: list[int]) -> list[tuple[int, int, float]]:
    """(start, stop, median) of each constant piece between ``breaks``."""
    v = np.asarray(values, np.float64)
    edges = [0] + list(breaks) + [len(v)]
    return [(a, b, float(np.nanmedian(v[a:b]))) for a, b in zip(edges[:-1], edges[1:])]
