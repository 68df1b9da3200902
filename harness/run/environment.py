"""The environment of a cell's worker process: the runner's import path and fixed malloc thresholds.

A worker is ``python -m harness.run.cell`` in a fresh process; it must import what the runner
imports (the same checkout or wheel), and its allocator must behave the same whatever the
process did before the timed work.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

# glibc's malloc serves a large block by mmap and, once such a block is freed, raises that
# threshold to its size, so whether an array of a cell's timed work arrives as fresh pages (a
# page fault per 4 KiB) or from the heap depends on what that process happened to allocate and
# free before: the same shading read differently between the cells of one round, and its first
# calls in a process were slower than the rest. Fixed thresholds above any array a cell makes
# keep freed memory in the heap for reuse, in every worker alike. Fixing the threshold at
# glibc's default instead was tried and rejected: every large array then page-faults on each
# use, which slowed the shading and still left cells apart. A value the user sets wins.
MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": str(1 << 32), "MALLOC_TRIM_THRESHOLD_": str(1 << 32)}


def child_env() -> dict[str, str]:
    """The runner's environment with its import path first and MALLOC_ENV where unset."""
    env = os.environ.copy()
    for key, value in MALLOC_ENV.items():
        env.setdefault(key, value)
    paths = [p for p in sys.path if p and Path(p).is_dir()]
    if "" in sys.path or not sys.path:
        paths.insert(0, os.getcwd())
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
    return env
