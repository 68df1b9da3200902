"""Each way a renderer can be unavailable is reported with the fix for that cause.

The probes' inputs are replaced (which modules can be found, which libLLVM files exist, what
the ICD loader and the CUDA driver report), so every diagnosis is checked on any machine, with
or without the extra, the library, an OpenCL platform or a GPU. Every probe here returns before
importing Dr.Jit, so running it in-process is safe.
"""
from __future__ import annotations

import ctypes
import importlib.util

import pytest

from harness import registry
from harness.errors import UserError
from renderers import _llvm
from renderers import _opencl as ocl
from renderers import mitsuba as mod

NO_GPU = (False, "no NVIDIA driver (libcuda.so.1 not found)", "use variant llvm_ad_rgb")


@pytest.fixture
def no_cuda(monkeypatch):
    monkeypatch.setattr(_llvm, "cuda_optix_status", lambda: NO_GPU)


def test_missing_mitsuba_extra_names_the_extra_not_libllvm(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "drjit" else real(name, *a))
    avail = mod.Mitsuba.probe()
    assert avail.describe() == ("unavailable: the mitsuba extra is not installed (no module 'drjit') — "
                                "pip install 'raybench[mitsuba]'")
    with pytest.raises(UserError, match=r"extra is not installed .* pip install 'raybench\[mitsuba\]'$"):
        mod.Mitsuba()


def test_no_libllvm_at_all_names_the_system_package(tmp_path, monkeypatch, no_cuda):
    monkeypatch.setattr(_llvm, "SEARCH_DIRS", (str(tmp_path),))
    monkeypatch.delenv(_llvm.ENV, raising=False)
    avail = mod.Mitsuba.probe()
    assert avail.describe() == ("unavailable: libLLVM >= 17 not found (found: none) — "
                                "apt-get install libllvm19 (or set DRJIT_LIBLLVM_PATH)")


def test_old_libllvm_is_refused_with_its_version_and_the_package(tmp_path, monkeypatch, no_cuda):
    old = tmp_path / "libLLVM-15.so.1"
    old.write_bytes(b"")  # the version is read from the name; the file is never loaded
    monkeypatch.setenv(_llvm.ENV, str(old))
    avail = mod.Mitsuba.probe()
    assert not avail.available
    assert avail.reason == f"{_llvm.ENV}={old} is LLVM 15, Dr.Jit needs >= 17"
    assert "apt-get install libllvm19" in avail.fix


@pytest.mark.parametrize("name", ["opencl", "opencl-kd"])
def test_no_opencl_platform_names_pocl_or_the_driver(monkeypatch, name):
    monkeypatch.setattr(ocl, "all_devices", lambda: [])
    monkeypatch.setattr(ocl, "UNUSABLE", [])
    avail = registry.load(name).probe()
    assert avail.describe() == ("unavailable: no OpenCL platform found — "
                                "pip install pocl-binary-distribution, or install your GPU's OpenCL driver")


@pytest.mark.parametrize("name", ["opencl", "opencl-kd"])
def test_a_device_that_cannot_compile_is_named_with_its_error_and_the_fix(monkeypatch, name):
    # What the pyopencl wheel's PoCL 3.0 (LLVM 14) says on a CPU its LLVM does not know.
    monkeypatch.setattr(ocl, "all_devices", lambda: [])
    monkeypatch.setattr(ocl, "UNUSABLE", [("pthread-AMD EPYC (OpenCL 3.0 PoCL 3.0-rc2)",
                                           "error: unknown target CPU 'generic'")])
    avail = registry.load(name).probe()
    assert avail.describe() == (
        "unavailable: no OpenCL device compiles kernels (pthread-AMD EPYC (OpenCL 3.0 PoCL 3.0-rc2): "
        "error: unknown target CPU 'generic') — install a PoCL that knows this CPU (Debian/Ubuntu: "
        "apt-get install pocl-opencl-icd; bash .ci/setup does it), or your GPU's OpenCL driver")


def test_the_compile_check_keeps_the_build_error(monkeypatch):
    class _Failing:
        def __init__(self, *a):
            pass

        def build(self):
            raise ocl.cl.RuntimeError("clBuildProgram failed: BUILD_PROGRAM_FAILURE\n\nBuild on <dev>:\n\n"
                                      "error: unknown target CPU 'generic'\nDevice x failed to build the program")

    class _P:
        name, version = "Portable Computing Language", "OpenCL 3.0 PoCL 3.0-rc2 Linux"

        def get_devices(self):
            return [_D()]

    class _D:
        name, type = "pthread-test", ocl.cl.device_type.CPU

    monkeypatch.setattr(ocl.cl, "Program", _Failing)
    monkeypatch.setattr(ocl.cl, "Context", lambda devices: None)
    monkeypatch.setattr(ocl.cl, "get_platforms", lambda: [_P()])
    monkeypatch.setattr(ocl, "_COMPILES", {})
    monkeypatch.setattr(ocl, "UNUSABLE", [])
    assert ocl.all_devices() == []
    assert ocl.UNUSABLE == [("pthread-test (OpenCL 3.0 PoCL 3.0-rc2)", "error: unknown target CPU 'generic'")]
    with pytest.raises(ocl.UserError, match=r"opencl: unavailable: no OpenCL device compiles kernels "
                                            r"\(pthread-test .*unknown target CPU 'generic'\) — install a PoCL"):
        ocl.select_device("cpu", "opencl")


class _DriverWithoutDevices:
    """A ``libcuda.so.1`` whose ``cuInit`` succeeds and which reports zero devices."""

    def cuInit(self, flags):
        return 0

    def cuDeviceGetCount(self, ref):
        ref._obj.value = 0
        return 0


def _fake_cdll(libcuda):
    real = ctypes.CDLL

    def cdll(name, *a, **kw):
        if name == "libcuda.so.1":
            if libcuda is None:
                raise OSError("libcuda.so.1: cannot open shared object file")
            return libcuda
        return real(name, *a, **kw)
    return cdll


def test_no_cuda_device_is_named_for_the_cuda_variant(monkeypatch):
    monkeypatch.setattr(_llvm.ctypes, "CDLL", _fake_cdll(_DriverWithoutDevices()))
    assert _llvm.cuda_optix_status() == (False, "no CUDA device",
                                         "run on a machine with an NVIDIA GPU, or use variant llvm_ad_rgb")
    variant, reason, fix = mod.resolve_variant("cuda_ad_rgb")
    assert (variant, reason) == (None, "cuda_ad_rgb: no CUDA device")
    with pytest.raises(UserError, match="unavailable: cuda_ad_rgb: no CUDA device — run on a machine with an NVIDIA GPU"):
        mod.Mitsuba(variant="cuda_ad_rgb")


def test_no_nvidia_driver_is_named_for_the_cuda_variant(monkeypatch):
    monkeypatch.setattr(_llvm.ctypes, "CDLL", _fake_cdll(None))
    ok, reason, fix = _llvm.cuda_optix_status()
    assert (ok, reason) == (False, "no NVIDIA driver (libcuda.so.1 not found)")
    assert "install the NVIDIA driver" in fix
