"""Dynamic scheduling of ray chunks inside a numba ``prange`` region: an atomic chunk counter.

numba's OpenMP layer splits a ``prange`` statically (one block per thread, or round-robin as
kd-cpu deals it), so the call lasts as long as its slowest thread. On a machine shared with
other processes one thread is often descheduled for a while, and the others then idle at the
end. Here each of the ``nt`` prange iterations is a worker that takes the next chunk from one
shared counter (``fetch_add``, a single LLVM ``atomicrmw``) until none is left, so a stalled
thread holds up at most one chunk (Dr.Jit's nanothread and Embree's TBB steal work for the same
reason). numba exposes no CPU atomics, hence the small intrinsic.
"""
from __future__ import annotations

from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def fetch_add(typingctx, counter, index, value):
    """``old = counter[index]; counter[index] += value`` atomically; returns ``old``.

    counter : (K,) int64 C-contiguous array; index : int; value : int64."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64 and counter.ndim == 1):
        return None
    sig = types.int64(counter, types.intp, types.int64)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = cgutils.get_item_pointer(context, builder, signature.args[0], ary, [args[1]])
        return builder.atomic_rmw("add", ptr, args[2], "monotonic")

    return sig, codegen
