"""How much a machine gains from its second (and further) threads on work of known kinds, to
read a renderer's all-thread figures against: if the machine's own loops scale well, a renderer
that does not is limited by itself, not by the machine.

Why a script, not a suite: it times the machine's own loops, not a renderer.

    python benchmarks/bench_machine_scaling.py [--threads 2] [--repeats 5] [--json out.json]

Not collected by pytest. Each kind runs in 1 and in N numba workers (``prange`` over workers,
each doing the whole single-worker job), alternating, medians of ``--repeats``; the gain is
N × t(1) / t(N), N for perfect scaling:
- ``simd fma``: 64 float32 lanes of multiply-add on an array in L1, throughput bound on the
  vector units (two SMT siblings sharing a core would gain little here);
- ``scalar chain``: one dependent float64 chain, latency bound (gains fully even on SMT);
- ``random loads``: a pointer chase through a random cyclic permutation of the given size, at
  sizes in L2, in L3 and beyond (shared caches and memory show here); each worker starts at
  its own point of the cycle.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import numba as nb
import numpy as np


@nb.njit(fastmath=True, cache=False)
def _simd_fma(a, reps):
    acc = np.zeros(64, np.float32)
    for _ in range(reps):
        for i in range(64):
            acc[i] = acc[i] * np.float32(0.999) + a[i]
    return acc.sum()


@nb.njit(cache=False)
def _chain(x, reps):
    for _ in range(reps):
        x = x * 1.0000001 + 1e-9
    return x


@nb.njit(cache=False)
def _chase(nxt, reps, start):
    j = start
    for _ in range(reps):
        j = nxt[j]
    return j


@nb.njit(parallel=True, cache=False)
def _workers(kind, n, a, nxt, reps):
    out = np.zeros(n)
    for w in nb.prange(n):
        if kind == 0:
            out[w] = _simd_fma(a, reps)
        elif kind == 1:
            out[w] = _chain(1.0 + w, reps)
        else:
            # each worker from its own point of the cycle, so that none follows another's misses
            out[w] = _chase(nxt, reps, (w * 40503 * 65537) % nxt.shape[0])
    return out


def _cycle(n_bytes: int, rng) -> np.ndarray:
    n = max(2, n_bytes // 8)
    perm = rng.permutation(n)
    nxt = np.empty(n, np.int64)
    nxt[perm] = np.roll(perm, 1)
    return nxt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sizes-mib", default="0.5,8,64", help="pointer-chase footprints, MiB")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    nt = args.threads
    nb.set_num_threads(min(nt, nb.config.NUMBA_NUM_THREADS))
    rng = np.random.default_rng(0)
    a = rng.random(64).astype(np.float32)
    dummy = np.zeros(2, np.int64)
    jobs = [("simd fma", 0, dummy, 20_000_000), ("scalar chain", 1, dummy, 128_000_000)]
    jobs += [(f"random loads {m} MiB", 2, _cycle(int(float(m) * 2**20), rng), 3_000_000)
             for m in args.sizes_mib.split(",")]
    rows = []
    for label, kind, nxt, reps in jobs:
        _workers(kind, 1, a, nxt, 10)
        _workers(kind, nt, a, nxt, 10)
        t = {1: [], nt: []}
        for _ in range(args.repeats):
            for w in (1, nt):
                t0 = time.perf_counter()
                _workers(kind, w, a, nxt, reps)
                t[w].append(time.perf_counter() - t0)
        m1, mn = statistics.median(t[1]), statistics.median(t[nt])
        rows.append({"kind": label, "one_worker_s": m1, "workers": nt, "n_workers_s": mn, "gain": nt * m1 / mn})
        print(f"{label:24s} 1 worker {m1 * 1e3:8.1f} ms, {nt} workers {mn * 1e3:8.1f} ms: gain {nt * m1 / mn:.2f} (of {nt})")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
