"""raybench renderer plugins, one module per renderer, registered through the
``raybench.renderers`` entry-point group. Renderers know nothing of the runner, results,
config or CLI; they import numpy, their backend, `scenes` and `harness.contract`.

The numba kernels (``cache=True``) are cached on disk once per machine, in
``$NUMBA_CACHE_DIR`` when set, else ``<cache>/numba`` where ``<cache>`` is ``$RAYBENCH_CACHE``,
``$XDG_CACHE_HOME/raybench`` or ``~/.cache/raybench``. numba's own default writes
``__pycache__`` beside the source, which in an installed package is site-packages: read-only
for a system install, and shared by every user otherwise. This is the one place that can set it
for every kernel, because every renderer module (and every ``renderers._*`` helper holding a
kernel) is imported through this package, and numba picks a function's cache folder when its
``@njit(cache=True)`` decorator runs. numba derives a subfolder per source folder, so two
checkouts never share entries; an unwritable folder makes numba fall back to its own choice.
"""
import os as _os
import sys as _sys


def numba_cache_dir(environ=None) -> str:
    """The folder numba caches raybench's compiled kernels in (see the module docstring)."""
    environ = _os.environ if environ is None else environ
    if environ.get("NUMBA_CACHE_DIR"):
        return environ["NUMBA_CACHE_DIR"]
    base = environ.get("RAYBENCH_CACHE") or _os.path.join(
        environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache"), "raybench")
    return _os.path.join(base, "numba")


_os.environ["NUMBA_CACHE_DIR"] = numba_cache_dir()
if "numba" in _sys.modules:
    # numba read its environment when it was imported (before raybench, e.g. by a notebook):
    # re-read it so the decorators below this package pick the folder set above.
    _sys.modules["numba"].core.config.reload_config()
