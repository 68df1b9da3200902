"""Helpers of the numba packet kernels' lane loops (kd-cpu, bvh-cpu).

``unmasked(x)``: ``x`` bit for bit, written so that a lane update ``a[i] = unmasked(y if c else
a[i])`` compiles to a plain vector store. Without it LLVM sees a select between a new value and
the value already at that address, keeps only the "changed" half as a conditional store, and
vectorises that into a masked store (``vmaskmovps``). On Intel cores such a store is cheap; on
AMD Zen it is microcoded and far slower than a blend and a store, and the packet loops hold one
per updated row, so the same source ran markedly slower on Zen than on Intel. ``x + 0`` would
also hide the select but turns -0 into +0 (a changed bit in a hit's t or u); ``x + copysign(0,
x)`` is x exactly (-0 + -0 = -0, NaN stays NaN), and LLVM does not fold it away."""
from __future__ import annotations

import numba as nb
import numpy as np

_F0 = np.float32(0.0)


@nb.njit(inline="always", error_model="numpy", fastmath=False, cache=True)
def unmasked(x):
    """``x``, bit for bit, as a value LLVM does not turn into a masked store (module docstring)."""
    return x + np.copysign(_F0, x)
