"""Find the shared libraries Dr.Jit needs, without loading Dr.Jit.

Dr.Jit's LLVM backend needs libLLVM >= 17: with the system's LLVM 15 (Debian 12's default
``libLLVM.so``) it aborts the whole process inside code generation with "Cannot select
fminimum", so the version must be decided from the file *before* Dr.Jit is imported, and the
chosen file handed over in ``DRJIT_LIBLLVM_PATH`` (read once, when drjit is imported). LLVM 17
(Ubuntu's) ran Dr.Jit 1.5 and Mitsuba 3.9.1's ``llvm_ad_rgb`` correctly, minimum / maximum
included, with the dragon's hits equal to bvh-cpu's; LLVM 16 was not tried, so it is refused
with 15.

Choices and reasons
- The version comes from the file name (``libLLVM-19.so``, ``libLLVM.so.19.1``,
  ``/usr/lib/llvm-19/lib/libLLVM.so``) after resolving symlinks; a name without a version is
  asked through ctypes for ``LLVMGetVersion`` (exists since LLVM 16; its absence means too old).
  Loading a library with ctypes is harmless: only Dr.Jit's code generation aborts.
- An explicit ``DRJIT_LIBLLVM_PATH`` is honoured but still checked: a missing file or an old
  version is reported, never passed on to Dr.Jit.
- The newest version >= 17 found wins.
- The CUDA variant needs the driver's ``libcuda.so.1`` with at least one device and OptiX's
  ``libnvoptix.so.1`` (shipped with the NVIDIA driver, not with CUDA toolkits).
"""
from __future__ import annotations

import ctypes
import glob
import os
import re
from dataclasses import dataclass
from pathlib import Path

MIN_LLVM = 17
ENV = "DRJIT_LIBLLVM_PATH"
# Where Debian/Ubuntu (multiarch and per-version trees), Fedora and /usr/local put libLLVM.
SEARCH_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib/llvm-*/lib",
               "/usr/lib64", "/usr/lib", "/usr/local/lib", "/opt/homebrew/opt/llvm/lib")
FIX = "apt-get install libllvm19 (or set DRJIT_LIBLLVM_PATH)"

_NAME_VERSION = (re.compile(r"libLLVM-(\d+)(?:\.\d+)*\.so"), re.compile(r"libLLVM\.so\.(\d+)"),
                 re.compile(r"/llvm-(\d+)/lib/"))


@dataclass(frozen=True)
class LlvmLookup:
    """Result of the search: ``path`` is None when no usable libLLVM was found (see ``reason``)."""

    path: str | None
    version: int | None
    reason: str = ""
    fix: str = FIX


def llvm_version(path: str) -> int | None:
    """Major version of the libLLVM at ``path`` from its (resolved) name, else via ctypes."""
    for name in (str(path), os.path.realpath(path)):
        for pat in _NAME_VERSION:
            m = pat.search(name)
            if m:
                return int(m.group(1))
    try:
        lib = ctypes.CDLL(str(path))
    except OSError:
        return None
    if not hasattr(lib, "LLVMGetVersion"):
        return 15  # older than 16 (LLVMGetVersion appeared in 16): too old either way
    major, minor, patch = ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint()
    lib.LLVMGetVersion(ctypes.byref(major), ctypes.byref(minor), ctypes.byref(patch))
    return int(major.value)


def candidates(search_dirs=None) -> list[tuple[int, str]]:
    """(version, path) of every libLLVM shared library found, newest first."""
    search_dirs = SEARCH_DIRS if search_dirs is None else search_dirs
    seen, out = set(), []
    for pattern in search_dirs:
        for d in sorted(glob.glob(pattern)):
            for p in sorted(glob.glob(os.path.join(d, "libLLVM*.so*"))):
                real = os.path.realpath(p)
                if real in seen or not os.path.isfile(real):
                    continue
                ver = llvm_version(p)
                if ver is not None:
                    seen.add(real)
                    out.append((ver, p))
    out.sort(key=lambda vp: (-vp[0], len(vp[1])))
    return out


def find_libllvm(search_dirs=None, environ=None) -> LlvmLookup:
    """The libLLVM >= 17 Dr.Jit should use, honouring (and checking) ``DRJIT_LIBLLVM_PATH``."""
    environ = os.environ if environ is None else environ
    explicit = environ.get(ENV, "").strip()
    if explicit:
        if not Path(explicit).is_file():
            return LlvmLookup(None, None, f"{ENV}={explicit} does not exist",
                              f"point {ENV} at libLLVM >= {MIN_LLVM} (e.g. apt-get install libllvm19)")
        ver = llvm_version(explicit)
        if ver is None:
            return LlvmLookup(None, None, f"{ENV}={explicit} is not a loadable libLLVM",
                              f"point {ENV} at libLLVM >= {MIN_LLVM} (e.g. apt-get install libllvm19)")
        if ver < MIN_LLVM:
            return LlvmLookup(None, ver, f"{ENV}={explicit} is LLVM {ver}, Dr.Jit needs >= {MIN_LLVM}",
                              f"point {ENV} at libLLVM >= {MIN_LLVM} (e.g. apt-get install libllvm19)")
        return LlvmLookup(explicit, ver)
    found = candidates(search_dirs)
    good = [(v, p) for v, p in found if v >= MIN_LLVM]
    if not good:
        have = ", ".join(sorted({f"LLVM {v}" for v, _ in found})) or "none"
        return LlvmLookup(None, None, f"libLLVM >= {MIN_LLVM} not found (found: {have})")
    ver, path = good[0]
    return LlvmLookup(path, ver)


def cuda_optix_status() -> tuple[bool, str, str]:
    """(usable, reason, fix) for Dr.Jit's CUDA/OptiX backend, checked through ctypes only."""
    try:
        cuda = ctypes.CDLL("libcuda.so.1")
    except OSError:
        return False, "no NVIDIA driver (libcuda.so.1 not found)", \
            "install the NVIDIA driver, or use variant llvm_ad_rgb"
    count = ctypes.c_int(0)
    if cuda.cuInit(0) != 0 or cuda.cuDeviceGetCount(ctypes.byref(count)) != 0 or count.value < 1:
        return False, "no CUDA device", "run on a machine with an NVIDIA GPU, or use variant llvm_ad_rgb"
    try:
        ctypes.CDLL("libnvoptix.so.1")
    except OSError:
        return False, "libnvoptix.so.1 (OptiX, part of the NVIDIA driver) not found", \
            "install the full NVIDIA driver (libnvidia-rtcore / libnvoptix1), or use variant llvm_ad_rgb"
    return True, "", ""
