"""The on-disk kernel cache is keyed on the helper modules too (renderers/__init__.py): a kernel
that inlines a helper must not load from the cache after that helper changed."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import renderers

ROOT = Path(__file__).resolve().parents[2]


def _cached_kernels(module):
    return [f for f in vars(module).values() if hasattr(f, "_cache") and hasattr(f._cache, "_impl")]


def test_the_kernels_of_this_package_use_the_kernel_locator():
    import harness.pipeline as pipeline
    from renderers import _kdtree, bvh_cpu, kd_cpu, naive, oracle

    kernels = [kd_cpu._KERNELS[False][0], kd_cpu._KERNELS[True][1], *_cached_kernels(bvh_cpu),
               *_cached_kernels(naive), *_cached_kernels(oracle), *_cached_kernels(_kdtree)]
    assert len(kernels) > 8
    for dispatcher in kernels:
        assert isinstance(dispatcher._cache._impl.locator, renderers.KernelLocator), dispatcher
    # a kernel outside this package keeps numba's own locator (its helpers are not ours)
    outside = _cached_kernels(pipeline)
    assert outside and not any(isinstance(f._cache._impl.locator, renderers.KernelLocator) for f in outside)


def test_the_stamp_covers_every_helper_module_and_no_plugin():
    names = {os.path.basename(p) for p in renderers.helper_files()}
    assert {"_numba_tri.py", "_kdtree.py", "_bvh.py", "_lanes.py", "_prefetch.py", "_sched.py",
            "_watertight.py"} <= names
    assert not names & {"__init__.py", "kd_cpu.py", "bvh_cpu.py", "naive.py", "oracle.py"}


def test_helpers_stamp_follows_helper_contents(tmp_path):
    (tmp_path / "_a.py").write_text("A = 1\n")
    (tmp_path / "_b.py").write_text("B = 2\n")
    (tmp_path / "plugin.py").write_text("P = 3\n")
    (tmp_path / "__init__.py").write_text("")
    stamp = lambda: renderers.helpers_stamp(renderers.helper_files(str(tmp_path)))  # noqa: E731
    first = stamp()
    assert [os.path.basename(p) for p in renderers.helper_files(str(tmp_path))] == ["_a.py", "_b.py"]
    (tmp_path / "plugin.py").write_text("P = 4\n")
    assert stamp() == first  # a plugin's own file is numba's part of the stamp
    (tmp_path / "_b.py").write_text("B = 5\n")
    changed = stamp()
    assert changed != first
    (tmp_path / "_c.py").write_text("")
    assert stamp() != changed


_PROBE = textwrap.dedent("""
    import sys
    import numpy as np
    import renderers
    if sys.argv[1] == "other-helpers":
        renderers._package_helpers_stamp = lambda: b"helpers as they would be after an edit"
    from renderers._lanes import unmasked
    unmasked(np.float32(1.5))
    s = unmasked.stats
    print(len(s.cache_hits), len(s.cache_misses))
""")


def _probe(cache: Path, mode: str) -> tuple[int, int]:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", _PROBE, mode], env=env, cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout.split()
    return int(out[0]), int(out[1])


def test_a_changed_helper_recompiles_instead_of_loading_the_cache(tmp_path):
    """Through numba itself, in fresh processes sharing one cache folder: the first compiles,
    the second loads, a third whose helpers' hash differs compiles again."""
    cache = tmp_path / "numba"
    assert _probe(cache, "same") == (0, 1)
    assert _probe(cache, "same") == (1, 0)
    assert _probe(cache, "other-helpers") == (0, 1)
