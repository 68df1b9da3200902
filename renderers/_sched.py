"""Threads for the numba traversal kernels: ``nt`` workers that take ray chunks from one atomic
counter.

Each traversal kernel is a plain ``@njit(nogil=True)`` function whose last argument is a
two-element int64 array, the chunk counter and the thread count: it sizes its chunks with
``chunking`` and loops ``c = fetch_add(counter, 0, 1)`` until ``c`` passes its last chunk.
``run_workers`` calls it on ``nt`` threads at once, so the work is shared dynamically and a
thread that the OS deschedules on a shared machine holds up at most one chunk (Dr.Jit's
nanothread and Embree's TBB steal work for the same reason; numba's ``prange`` splits a loop
statically).

How the ``nt`` threads are started. Each kernel module declares, through
``parallel_launchers``, a launcher per kernel: an ``@njit(parallel=True, nogil=True)``
function whose body is only ``for _ in prange(counter[1]): kernel(*args, counter)``, so numba's
threading layer (TBB or OpenMP) starts the workers in native code. The fallback, used where no
thread-safe layer loads (or in a process forked from one that started OpenMP, which GNU OpenMP
does not survive), is a persistent Python thread pool calling the kernel ``nt`` times. The pool
was the only path first, and it does not scale: every helper thread must take the GIL in turn
to enter the kernel (numba checks and unboxes the arguments under it), so the helpers start one
after another and a call's fixed cost grows with the thread count, which on a many-core machine
was a large part of a camera image's trace (``reports/bvh``); through the threading layer the
fixed cost stays flat. On two cores the two paths trace equally fast.

Setting ``RAYBENCH_THREAD_POOL=1`` in the environment makes every kernel use the pool, to
compare the two paths or to step around a threading layer that misbehaves.

Why the launcher is a separate function and not the kernel itself (``parallel=True`` with
``prange(nt)`` around the worker loop, as these kernels had first): that compiles much more
slowly, because numba's parfor passes analyse and then re-lower the whole inlined traversal
body, and on a cold cache (a fresh clone, a CI runner) kernel compilation is most of the cost
of a first run. The launcher's parfor holds nothing but a call. It is generated per kernel,
with the kernel as a module global of the kernel's own module, because that is what numba's
disk cache keeps: a launcher taking the kernel as an argument, or capturing it in a closure, is
compiled afresh in every process (a dispatcher's type and pickled form carry a per-process
identity), and a launcher defined here would be keyed on this file alone, so an edited kernel
module would load stale machine code (see ``renderers/__init__``).

Chunk size (``chunking``): as large as leaves every thread ``CHUNKS_PER_THREAD`` chunks, between
``MIN_CHUNK_RAYS`` and ``MAX_CHUNK_RAYS`` rays. A fixed 64 rays (four 4×4 tiles) made two
threads take turns group by group across the image, and longer runs traced a little faster on
two threads and the same on one. Two reasons are likely, neither measured apart: neighbouring
rays reach the same nodes, which then stay in one core's caches, and a camera packet's prefetch
of the tile a few packets ahead lands in the chunk the same thread traces. The upper bound keeps
the last chunks short, so the threads end together and a descheduled thread holds up little.

numba exposes no CPU atomics, hence the small ``fetch_add`` intrinsic.
"""
from __future__ import annotations

import contextlib
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numba as nb
import numpy as np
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


_lock = threading.Lock()
_pool: ThreadPoolExecutor | None = None
_pool_key: tuple[int, int] = (0, 0)


def _submit(n: int, kernel, args: tuple) -> list:
    """``kernel(*args)`` submitted ``n`` times to the pool of helper threads. The pool is made
    again after a fork (a forked child inherits the pool object but none of its threads) or when
    more threads are asked for; the smaller pool of this process is then shut down, so its
    threads do not linger. Submitting under the lock keeps another thread's shutdown from
    falling between taking the pool and submitting to it (work already submitted still runs)."""
    global _pool, _pool_key
    with _lock:
        if _pool is None or _pool_key[0] != os.getpid() or _pool_key[1] < n:
            if _pool is not None and _pool_key[0] == os.getpid():
                _pool.shutdown(wait=False)
            _pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="raybench-trace")
            _pool_key = (os.getpid(), n)
        return [_pool.submit(kernel, *args) for _ in range(n)]


CACHE_LINE = 64
MIN_CHUNK_RAYS = 64  # a multiple of 64: chunk outputs fill whole cache lines (``worker_output``)
MAX_CHUNK_RAYS = 1024
CHUNKS_PER_THREAD = 16


@nb.njit(inline="always", error_model="numpy", cache=True)
def chunking(counter, n_items, item_rays):
    """(items per chunk, number of chunks) for ``n_items`` work items of ``item_rays`` rays
    each (1: single rays; 16: packets) on the thread count ``counter[1]`` (module docstring).
    The size is a multiple of ``MIN_CHUNK_RAYS`` rays, so chunks keep to whole cache lines."""
    lo = max(1, MIN_CHUNK_RAYS // item_rays)
    hi = max(lo, MAX_CHUNK_RAYS // item_rays)
    size = n_items // (max(1, counter[1]) * CHUNKS_PER_THREAD)
    size = min(hi, max(lo, size - size % lo))
    return size, (n_items + size - 1) // size


def worker_output(n: int, dtype) -> np.ndarray:
    """An uninitialised (n,) array for a ``run_workers`` kernel to write, starting on a cache
    line. The kernels hand out rays in chunks whose outputs fill whole lines (multiples of 64
    rays: 256 bytes of float32, 64 of bool; of four 4×4 tiles: 64 bytes of each image row whose
    width is a multiple of 16): on an aligned array no two chunks share a line, so two threads
    writing neighbouring chunks at the same time do not pull one line back and forth between
    their cores (false sharing). ``np.empty`` only aligns to 16 bytes, and large arrays start
    16 bytes past a page, which put every chunk boundary inside a shared line."""
    dt = np.dtype(dtype)
    buf = np.empty(n * dt.itemsize + CACHE_LINE, np.uint8)
    off = -buf.ctypes.data % CACHE_LINE
    return buf[off:off + n * dt.itemsize].view(dt)


def hit_outputs(n: int, counters: bool):
    """(t, prim, u, v, nodes, tris) output arrays for ``n`` rays' closest hits, each from
    ``worker_output``; the counter arrays are None without ``counters`` (the kernels then
    compile without counting)."""
    t = worker_output(n, np.float32)
    prim = worker_output(n, np.int32)
    u = worker_output(n, np.float32)
    v = worker_output(n, np.float32)
    cn = worker_output(n, np.int32) if counters else None
    ct = worker_output(n, np.int32) if counters else None
    return t, prim, u, v, cn, ct


# The closest-hit outputs of a kernel call that asks for any hits: kernels that serve both hit
# kinds (one source per mode, see renderers/kd_cpu.py) take both kinds' outputs, and the kind
# not asked for is None, which the kernel of the other kind never types.
NO_HITS = (None,) * 6

_LAUNCHERS: dict = {}  # kernel dispatcher -> its parallel launcher (``parallel_launchers``)
_TEMPLATE = ("def {launcher}(args, counter):\n"
             "    for _ in _raybench_prange(counter[1]):\n"
             "        {kernel}(*args, counter)\n")


def parallel_launchers(namespace: dict, kernels: dict) -> None:
    """Bind each ``kernels`` item (global name -> worker kernel) in the module ``namespace``
    (its ``globals()``) and define there ``_par<name>``, the kernel's native launcher
    (module docstring); ``run_workers`` then starts that kernel's threads through it.

    The launcher's source is compiled with the module's file name, so numba caches it beside
    the module's own kernels and keys it on the same file content; its name, unique in the
    module, keeps the cache entries apart (they are named by module, function and line)."""
    namespace.setdefault("_raybench_prange", nb.prange)
    for name, kernel in kernels.items():
        namespace[name] = kernel
        launcher = f"_par{name}"
        code = compile(_TEMPLATE.format(launcher=launcher, kernel=name), namespace["__file__"], "exec")
        exec(code, namespace)
        namespace[launcher] = nb.njit(parallel=True, nogil=True, cache=True)(namespace[launcher])
        _LAUNCHERS[kernel] = namespace[launcher]


@nb.njit(parallel=True, nogil=True, cache=True)
def _probe(x):
    for i in nb.prange(x.shape[0]):
        x[i] += 1


_layer_lock = threading.Lock()
_layer: dict = {"pid": None, "name": None}
# numba's workqueue layer is not thread-safe: launches from two Python threads at once are
# serialised through this lock (TBB and OpenMP take concurrent launches)
_workqueue_lock = threading.Lock()


def native_layer() -> str | None:
    """numba's threading layer once loaded in this process ("tbb", "omp" or "workqueue"), or
    None where none loads or this process was forked from one that had loaded one (GNU OpenMP
    aborts a forked child's first parallel region): then ``run_workers`` uses the thread pool."""
    with _layer_lock:
        pid = os.getpid()
        if _layer["pid"] != pid:
            name = None
            if _layer["pid"] is None:
                try:
                    _probe(np.zeros(2))
                    name = nb.threading_layer()
                except Exception:  # noqa: BLE001 - no layer could be loaded: use the pool
                    name = None
            _layer.update(pid=pid, name=name)
        return _layer["name"]


def run_workers(kernel, *args) -> None:
    """``kernel(*args, counter)`` on ``nt`` threads at once, ``nt`` being numba's thread setting
    (``NUMBA_NUM_THREADS``, ``numba.set_num_threads``), all sharing one fresh counter
    ``[next chunk, nt]``; returns when every worker has, re-raising a worker's exception. The
    threads come from the kernel's native launcher where it has one and a threading layer
    loads, else from the thread pool (module docstring)."""
    nt = max(1, nb.get_num_threads())
    counter = np.array([0, nt], np.int64)
    if nt == 1:
        kernel(*args, counter)
        return
    launcher = None if os.environ.get("RAYBENCH_THREAD_POOL") == "1" else _LAUNCHERS.get(kernel)
    layer = native_layer() if launcher is not None else None
    if layer is not None:
        with _workqueue_lock if layer == "workqueue" else contextlib.nullcontext():
            launcher(args, counter)
        return
    futures = _submit(nt - 1, kernel, (*args, counter))
    try:
        kernel(*args, counter)
    finally:
        for f in futures:
            f.result()
