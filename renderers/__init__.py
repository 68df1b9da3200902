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

numba keys a cached kernel on the content of the file that defines it, and on nothing else: a
kernel in ``kd_cpu.py`` that inlines ``renderers._numba_tri.mt_candidate`` or compiles in a
constant of ``renderers._kdtree`` would load from the cache unchanged after either helper
changed, in a checkout being edited as after an upgrade that touched only a helper: stale
machine code, silently. So the kernels of this package's modules are cached through
``KernelLocator``, numba's own locator for a user cache folder with one change: its source
stamp is the defining file's hash together with a hash of every helper module
(``renderers/_*.py``). Editing a helper recompiles every kernel, including those of helpers it
cannot reach; recompiling more than needed costs minutes once, whereas the one-file stamp risked
wrong answers.
"""
import functools as _functools
import glob as _glob
import hashlib as _hashlib
import os as _os

_HERE = _os.path.dirname(_os.path.abspath(__file__))


from harness.contract import numba_cache_dir, use_numba_cache_dir  # noqa: E402  (the rule lives there)

use_numba_cache_dir()


def helper_files(folder: str = _HERE) -> list[str]:
    """The helper modules (``_*.py``, ``__init__.py`` excluded) whose content every kernel of
    this package is keyed on, sorted."""
    return sorted(p for p in _glob.glob(_os.path.join(folder, "_*.py"))
                  if _os.path.basename(p) != "__init__.py")


def helpers_stamp(files) -> bytes:
    """sha256 over the helpers' names and contents, in the order given."""
    h = _hashlib.sha256()
    for path in files:
        h.update(_os.path.basename(path).encode() + b"\0")
        with open(path, "rb") as f:
            h.update(f.read())
        h.update(b"\0")
    return h.digest()


@_functools.lru_cache(maxsize=None)
def _package_helpers_stamp() -> bytes:
    return helpers_stamp(helper_files())


def _install_kernel_locator():
    from numba.core import caching

    class KernelLocator(caching.UserProvidedCacheLocator):
        """numba's user-folder cache locator, for kernels defined in this package only, with the
        helpers' hash in the source stamp (see the module docstring)."""

        @classmethod
        def from_function(cls, py_func, py_file):
            if _os.path.dirname(_os.path.abspath(py_file)) != _HERE:
                return None
            return super().from_function(py_func, py_file)

        def get_source_stamp(self):
            return (super().get_source_stamp(), _package_helpers_stamp())

    # CacheImpl (numba >= 0.61; _CacheImpl before) holds the locators tried in order
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl")
    if not any(c.__name__ == "KernelLocator" for c in impl._locator_classes):
        impl._locator_classes.insert(0, KernelLocator)
    return KernelLocator


KernelLocator = _install_kernel_locator()
