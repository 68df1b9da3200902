"""Emulated ``tmin`` for backends whose rays start at their origin (embreex, Mitsuba 3).

The origin moves to o + tmin·d (computed in float64, rounded once to float32), the far bound
becomes tmax − tmin, and the caller adds tmin back to the returned t and clamps it into
[tmin, tmax]. Shared by the embree and mitsuba plugins (plugins do not import each other; helpers are
``renderers._*`` modules).
"""
from __future__ import annotations

import numpy as np


def prepare_rays(o: np.ndarray, d: np.ndarray, tmin: np.ndarray, tmax: np.ndarray):
    """Emulate tmin for a tracer that starts every ray at t = 0 (see the module docstring).

    o, d : (K, 3) float32; tmin, tmax : (K,) float32. Returns (origins (K, 3) float32 C-contiguous,
    tfar (K,) float32 fresh array, valid (K,) bool, shifted: whether any origin moved). Rays that
    cannot hit (non-finite origin/direction/tmin, NaN tmax, tmin > tmax) are ``valid=False``.
    The common case (all tmin == 0, all finite) costs a few vector passes and no copy of o.
    """
    with np.errstate(invalid="ignore", over="ignore"):
        valid = (tmin <= tmax) & np.isfinite(tmin)   # NaN tmax compares False: invalid
        if not (np.isfinite(o).all() and np.isfinite(d).all()):
            valid &= np.isfinite(o).all(axis=1) & np.isfinite(d).all(axis=1)
        move = valid & (tmin != 0)
        if not move.any():
            return o, np.where(valid, tmax, np.float32(0)).astype(np.float32), valid, False
        org = o.copy()
        org[move] = (o[move].astype(np.float64)
                     + tmin[move, None].astype(np.float64) * d[move]).astype(np.float32)
        span = np.where(move, tmax.astype(np.float64) - tmin.astype(np.float64), tmax)
        # A shifted origin can overflow to inf for absurd tmin: such a ray cannot hit.
        valid &= ~move | np.isfinite(org).all(axis=1)
        return org, np.where(valid, span, 0.0).astype(np.float32), valid, True
