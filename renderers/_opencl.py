"""Shared OpenCL plumbing for ``opencl`` and ``opencl-kd``: ICD set-up, device selection,
one context and queue per device, a program cache, and the common renderer base class.

Choices and reasons:

- NVIDIA ICD. The GPU machines have the NVIDIA driver's ``libnvidia-opencl.so.1`` but no ICD
  file in ``/etc/OpenCL/vendors``, so the ICD loader sees no NVIDIA platform. At import, before
  pyopencl is imported (the loader reads its vendor folder once per process, on the first
  platform query), this module looks for that library and, when no registered ICD names it,
  writes ``nvidia.icd`` naming it into a raybench cache folder and points ``OCL_ICD_VENDORS``
  there. The folder also gets links to the ``.icd`` files of the folder the loader would have
  read otherwise, so nothing registered disappears. PoCL does not need a link: the pyopencl
  wheel bundles ocl-icd patched to read ``$PYOPENCL_HOME/.libs/pocl.icd`` *in addition to*
  ``OCL_ICD_VENDORS`` (seen with ``OCL_ICD_DEBUG=7``); ``pocl-binary-distribution`` itself is an
  empty marker package. Linking that ``pocl.icd`` too would list PoCL twice. The fix-up says
  what it did on stderr (one line) and in ``BuildInfo.extra["icd"]``; set
  ``RAYBENCH_OPENCL_ICD_FIXUP=0`` to turn it off, ``RAYBENCH_NVIDIA_OPENCL_LIB`` to name the
  library when it is somewhere unusual.
- Usable devices only. A device is listed when it compiles a one-line kernel (once per process):
  a PoCL whose LLVM predates the CPU (PoCL 3.0 of the pyopencl wheel on AMD Zen 5 asks LLVM 14
  for target CPU 'generic' and fails every build) would otherwise be picked first and fail in
  every cell. A device that fails is kept in ``UNUSABLE`` with the build log's error, which the
  availability message names, beside the fix (a distribution's PoCL, e.g. Debian's
  ``pocl-opencl-icd``, selects its code generation target from the CPU's features and works).
- Device selection (``device`` parameter): ``auto`` = the first GPU of any platform, else the
  first CPU device (PoCL); ``gpu``/``cpu`` = the first device of that type; anything else is a
  case-insensitive substring of the device or platform name. No match is a UserError that lists
  every device found; never a silent fallback.
- One context and one in-order, profiling-enabled queue per device, shared by every renderer
  instance in the process; programs are cached per (context, source hash, build options), so a
  second build of the same kernel costs nothing (``compile_s`` is 0 and ``program_cached`` True).
- No ``-cl-fast-relaxed-math`` and ``FP_CONTRACT OFF`` in the kernels: the NaN-rejecting
  comparisons and the agreement with the float32 numba renderers rely on IEEE semantics.
- Work-group size: the ``work_group_size`` parameter; 0 (default) picks 64 on GPUs (two warps,
  small enough for good occupancy with a private traversal stack) and lets the driver choose on
  CPUs (PoCL packs work-items into vector lanes itself). The global size is padded to a multiple
  of 64 and the kernels guard ``gid < n``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import functools
import glob
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

import numpy as np

from renderers._pack import pack_corners, pack_edges

from harness.contract import Availability, BuildInfo, Capabilities, Hits, Param, RayBatch, Renderer
from harness.errors import UserError

# --------------------------------------------------------------------------- NVIDIA ICD fix-up

NVIDIA_LIB = "libnvidia-opencl.so.1"
# Where NVIDIA's container toolkit and distributions put the driver's user-space libraries.
NVIDIA_LIB_DIRS = (
    "/usr/lib/x86_64-linux-gnu", "/usr/local/nvidia/lib64", "/usr/local/nvidia/lib",
    "/usr/lib64", "/usr/lib", "/usr/local/cuda/compat", "/usr/lib/wsl/lib",
)
DEFAULT_VENDORS_DIR = "/etc/OpenCL/vendors"
ICD_MARKER = "RAYBENCH_WROTE_THIS"


def find_nvidia_opencl_lib(search_dirs=NVIDIA_LIB_DIRS, ldconfig_output: str | None = None) -> str | None:
    """Absolute path of ``libnvidia-opencl.so.1``, or None.

    ``RAYBENCH_NVIDIA_OPENCL_LIB`` (a driver in an unusual place) wins if it names a file; then
    ``ldconfig -p`` (``ldconfig_output`` replaces running it, for tests), then ``search_dirs``.
    """
    forced = os.environ.get("RAYBENCH_NVIDIA_OPENCL_LIB", "")
    if forced and os.path.isfile(forced):
        return forced
    if ldconfig_output is None:
        try:
            ldconfig_output = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True,
                                             timeout=10).stdout
        except (OSError, subprocess.SubprocessError):
            ldconfig_output = ""
        if not ldconfig_output:
            try:
                ldconfig_output = subprocess.run(["/sbin/ldconfig", "-p"], capture_output=True,
                                                 text=True, timeout=10).stdout
            except (OSError, subprocess.SubprocessError):
                ldconfig_output = ""
    for line in ldconfig_output.splitlines():
        line = line.strip()
        if line.startswith(NVIDIA_LIB) and "=>" in line:
            path = line.split("=>", 1)[1].strip()
            if os.path.exists(path):
                return path
    for d in search_dirs:
        path = os.path.join(d, NVIDIA_LIB)
        if os.path.exists(path):
            return path
    return None


def vendors_dirs(env=None) -> list[str]:
    """The folders the ICD loader would read: ``OCL_ICD_VENDORS`` (a folder or one .icd file,
    ``:``-separated) if set, else ``/etc/OpenCL/vendors``."""
    env = os.environ if env is None else env
    value = env.get("OCL_ICD_VENDORS", "")
    return [p for p in value.split(":") if p] if value else [DEFAULT_VENDORS_DIR]


def registered_icds(dirs: list[str]) -> dict[str, str]:
    """{icd file path: library it names} for every ``.icd`` file in ``dirs``."""
    out = {}
    for d in dirs:
        files = [d] if d.endswith(".icd") and os.path.isfile(d) else sorted(glob.glob(os.path.join(d, "*.icd")))
        for f in files:
            try:
                out[f] = Path(f).read_text().strip()
            except OSError:
                pass
    return out


def icd_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/raybench/opencl-vendors`` (``~/.cache`` if unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "raybench" / "opencl-vendors"


def write_icd_folder(lib_path: str, folder: Path, keep: dict[str, str]) -> Path:
    """Write ``folder/nvidia.icd`` naming ``lib_path`` and link every file in ``keep`` beside it.

    Returns the path of the written ICD file. Stale links from an earlier run are replaced.
    """
    folder.mkdir(parents=True, exist_ok=True)
    # Other processes may be reading this folder: every file is replaced atomically, and only
    # links that are no longer wanted are removed.
    wanted = {"nvidia.icd"} | {f"kept{i}-{os.path.basename(src)}" for i, src in enumerate(sorted(keep))}
    for old in folder.glob("*.icd"):
        if old.name not in wanted:
            old.unlink(missing_ok=True)
    icd = folder / "nvidia.icd"
    _atomic_write(icd, lib_path + "\n")
    _atomic_write(folder / ICD_MARKER, "written by raybench (renderers/_opencl.py)\n")
    for i, src in enumerate(sorted(keep)):
        dst = folder / f"kept{i}-{os.path.basename(src)}"
        tmp = folder / f".{dst.name}.{os.getpid()}"
        try:
            tmp.symlink_to(os.path.abspath(src))
        except OSError:
            shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    return icd


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def setup_nvidia_icd(env=None, lib_path: str | None = None, folder: Path | None = None,
                     search: bool = True) -> str | None:
    """Register the NVIDIA OpenCL library with the ICD loader when nothing else does.

    Must run before the first OpenCL platform query of the process. ``env`` (default
    ``os.environ``) gets ``OCL_ICD_VENDORS``; ``lib_path``/``folder`` replace the search and the
    cache folder (tests). Returns a one-line note of what was done, or None when nothing was
    needed (no NVIDIA library, one already registered, or the fix-up is turned off).
    """
    env = os.environ if env is None else env
    if env.get("RAYBENCH_OPENCL_ICD_FIXUP", "1") == "0":
        return None
    if lib_path is None and search:
        lib_path = find_nvidia_opencl_lib()
    if lib_path is None:
        return None
    dirs = vendors_dirs(env)
    existing = registered_icds(dirs)
    nvidia = [f for f, name in existing.items() if "nvidia" in name.lower()]
    if nvidia:
        # A parent process (the registry's probe, the runner) may have written it: say so again.
        ours = [f for f in nvidia if (Path(f).parent / ICD_MARKER).exists()]
        return f"using {ours[0]} naming {existing[ours[0]]}" if ours else None
    folder = icd_cache_dir() if folder is None else Path(folder)
    try:
        icd = write_icd_folder(lib_path, folder, existing)
    except OSError:
        # A read-only home (offline GPU boxes): a private temp folder works as well.
        folder = Path(tempfile.mkdtemp(prefix="raybench-opencl-vendors-"))
        icd = write_icd_folder(lib_path, folder, existing)
    env["OCL_ICD_VENDORS"] = str(folder)
    return f"wrote {icd} naming {lib_path}"


# Runs even if pyopencl is already imported: the loader reads OCL_ICD_VENDORS on the first
# platform query, not at import.
ICD_NOTE = setup_nvidia_icd()
if ICD_NOTE and ICD_NOTE.startswith("wrote"):
    print(f"raybench opencl: {ICD_NOTE} (OCL_ICD_VENDORS={os.environ['OCL_ICD_VENDORS']})",
          file=sys.stderr)

import pyopencl as cl  # noqa: E402  (after the ICD fix-up, on purpose)

# --------------------------------------------------------------------------- devices

DEVICE_DOC = ("OpenCL device: 'auto' (first GPU, else the CPU through PoCL), 'gpu', 'cpu', or a "
              "case-insensitive substring of the device or platform name")
WORK_GROUP_DOC = "work-group size; 0 = 64 on GPUs, the driver's choice on CPUs"
_PAD = 64
NO_PLATFORM_REASON = "no OpenCL platform found"
NO_PLATFORM_FIX = "pip install pocl-binary-distribution, or install your GPU's OpenCL driver"


NO_USABLE_FIX = ("install a PoCL that knows this CPU (Debian/Ubuntu: apt-get install pocl-opencl-icd; "
                 "bash .ci/setup does it), or your GPU's OpenCL driver")
# (device label, the build log's error line) of each device that failed the compile check.
UNUSABLE: list[tuple[str, str]] = []
_COMPILES: dict[tuple[str, str, str], str | None] = {}
_CHECK_SOURCE = "__kernel void raybench_check(__global float *a) { a[get_global_id(0)] += 1.0f; }"


def _build_error(p: cl.Platform, d: cl.Device) -> str | None:
    """None when ``d`` compiles a one-line kernel, else the first error line of its build log
    (remembered per process: the compile check runs once per device)."""
    key = (p.name, p.version, d.name)
    if key not in _COMPILES:
        try:
            cl.Program(cl.Context([d]), _CHECK_SOURCE).build()
            _COMPILES[key] = None
        except cl.Error as exc:
            lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
            error = next((ln for ln in lines if ln.startswith("error:")), lines[-1] if lines else repr(exc))
            _COMPILES[key] = error
    return _COMPILES[key]


def all_devices() -> list[tuple[cl.Platform, cl.Device]]:
    """Every (platform, device) pair the ICD loader reports that compiles a kernel, in platform
    order; the others go to ``UNUSABLE`` (see the module docstring)."""
    try:
        platforms = cl.get_platforms()
    except cl.Error:  # CL_PLATFORM_NOT_FOUND_KHR when no ICD is registered at all
        return []
    out = []
    UNUSABLE.clear()
    for p in platforms:
        try:
            devices = p.get_devices()
        except cl.Error:  # a platform without devices raises CL_DEVICE_NOT_FOUND
            continue
        for d in devices:
            error = _build_error(p, d)
            if error is None:
                out.append((p, d))
            else:
                UNUSABLE.append((device_label(p, d), error))
    return out


def no_device_reason() -> tuple[str, str]:
    """(reason, fix) when ``all_devices()`` is empty: no platform at all, or none that compiles."""
    if UNUSABLE:
        failed = "; ".join(f"{label}: {error}" for label, error in UNUSABLE)
        return f"no OpenCL device compiles kernels ({failed})", NO_USABLE_FIX
    return NO_PLATFORM_REASON, NO_PLATFORM_FIX


def _is(d: cl.Device, kind) -> bool:
    return bool(d.type & kind)


def device_label(p: cl.Platform, d: cl.Device) -> str:
    """'NVIDIA H100 80GB HBM3 (OpenCL 3.0 CUDA 12.4.89)' or 'pthread-... (OpenCL 3.0 PoCL 3.0-rc2)'."""
    version = " ".join(p.version.split()[:4])
    return f"{d.name.strip()} ({version})"


def select_device(spec: str, renderer: str) -> tuple[cl.Platform, cl.Device]:
    """The (platform, device) ``spec`` names; UserError listing the devices found otherwise."""
    devs = all_devices()
    if not devs:
        reason, fix = no_device_reason()
        raise UserError(f"{renderer}: unavailable: {reason} — {fix}.")
    key = spec.strip().lower()
    if key == "auto":
        pick = ([pd for pd in devs if _is(pd[1], cl.device_type.GPU)]
                or [pd for pd in devs if _is(pd[1], cl.device_type.CPU)] or devs)
    elif key == "gpu":
        pick = [pd for pd in devs if _is(pd[1], cl.device_type.GPU)]
    elif key == "cpu":
        pick = [pd for pd in devs if _is(pd[1], cl.device_type.CPU)]
    else:
        pick = [pd for pd in devs if key and (key in pd[1].name.lower() or key in pd[0].name.lower())]
    if not pick:
        found = "; ".join([f"{device_label(p, d)} [{cl.device_type.to_string(d.type)}]" for p, d in devs]
                          + [f"{label} [cannot compile: {error}]" for label, error in UNUSABLE])
        raise UserError(f"{renderer}: parameter device: no OpenCL device matches {spec!r} "
                        f"(found: {found}). Use 'auto', 'gpu', 'cpu' or part of a name above.")
    return pick[0]


def device_info(p: cl.Platform, d: cl.Device) -> dict:
    """JSON-serialisable facts about the device, for ``BuildInfo.extra``."""
    return {
        "device": d.name.strip(),
        "device_type": cl.device_type.to_string(d.type),
        "platform": p.name.strip(),
        "platform_version": p.version.strip(),
        "opencl_version": d.version.strip(),
        "driver_version": d.driver_version.strip(),
        "compute_units": int(d.max_compute_units),
        "max_work_group_size": int(d.max_work_group_size),
        "global_mem_bytes": int(d.global_mem_size),
    }


def probe_device(spec: str = "auto") -> Availability:
    """Availability naming the device ``spec`` would pick (``Renderer.probe`` of both plugins)."""
    if not all_devices():
        return Availability(False, *no_device_reason())
    try:
        p, d = select_device(spec, "opencl")
    except UserError as exc:
        return Availability(False, str(exc), "pick another device")
    return Availability(True, detail=device_label(p, d) + (f"; ICD: {ICD_NOTE}" if ICD_NOTE else ""))


# --------------------------------------------------------------------------- scene data

# Holds tri_hit() (shared by both renderers) and the brute-force kernels of ``opencl``.
TRI_KERNEL_FILE = "opencl.cl"


def pack_triangles_float4(vertices: np.ndarray, faces: np.ndarray, order: np.ndarray | None = None) -> np.ndarray:
    """(m, 12) float32 rows [p0, 0, e1, 0, e2, 0] of the triangles ``faces[order]`` (every
    triangle when ``order`` is None): three aligned float4 per triangle, gathered in passes."""
    return pack_edges(vertices, faces, order, stride=4)


def pack_leaf_triangles(vertices: np.ndarray, faces: np.ndarray, order: np.ndarray,
                        robust: bool) -> np.ndarray:
    """A tree's triangles as ``renderers/opencl.cl``'s test reads them, in its leaf order
    (``order``, the tree's tri_index; a triangle in several leaves appears once per leaf):
    (k, 12) float32 rows, ``pack_triangles_float4``'s [p0, e1, e2], or with ``robust`` the raw
    vertices [p0, p1, p2] (w unused) that the watertight test needs (an edge precomputed per
    triangle is rounded differently in the two triangles sharing it)."""
    v32 = np.asarray(vertices, np.float32)
    f32 = np.asarray(faces, np.int32)
    order = np.asarray(order)
    if not robust:
        return pack_triangles_float4(v32, f32, order)
    return pack_corners(v32, f32, order, stride=4)


# --------------------------------------------------------------------------- contexts, programs

_CONTEXTS: dict[int, tuple[cl.Context, cl.CommandQueue]] = {}
_PROGRAMS: dict[tuple, cl.Program] = {}


def context_for(d: cl.Device) -> tuple[cl.Context, cl.CommandQueue]:
    """The process-wide (context, profiling queue) of device ``d``."""
    key = d.int_ptr
    if key not in _CONTEXTS:
        ctx = cl.Context([d])
        queue = cl.CommandQueue(ctx, properties=cl.command_queue_properties.PROFILING_ENABLE)
        _CONTEXTS[key] = (ctx, queue)
    return _CONTEXTS[key]


@functools.lru_cache(maxsize=None)
def kernel_source(filename: str) -> str:
    """Text of ``renderers/<filename>`` (package data, so it ships in the wheel)."""
    return resources.files("renderers").joinpath(filename).read_text()


def build_options(defines: dict, nvidia: bool = False) -> tuple[str, ...]:
    """Compiler options: the defines, OpenCL C 1.2, and on NVIDIA ``-cl-nv-verbose`` so the
    build log carries ptxas' register and spill counts (what limits occupancy)."""
    opts = tuple(f"-D{k}={v}" for k, v in sorted(defines.items())) + ("-cl-std=CL1.2",)
    return opts + ("-cl-nv-verbose",) if nvidia else opts


_BUILD_LOGS: dict[int, str] = {}


def get_program(ctx: cl.Context, source: str, defines: dict) -> tuple[cl.Program, float, bool]:
    """(program, compile seconds, was cached) for ``source`` built with ``defines``.

    Cached per (context, source hash, options) for the life of the process.
    """
    dev = ctx.devices[0]
    options = build_options(defines, nvidia="nvidia" in dev.platform.name.lower())
    key = (ctx.int_ptr, hashlib.sha256(source.encode()).hexdigest(), options)
    if key in _PROGRAMS:
        return _PROGRAMS[key], 0.0, True
    t0 = time.perf_counter()
    prog = cl.Program(ctx, source).build(options=list(options))
    compile_s = time.perf_counter() - t0
    try:
        _BUILD_LOGS[prog.int_ptr] = prog.get_build_info(dev, cl.program_build_info.LOG) or ""
    except cl.Error:
        _BUILD_LOGS[prog.int_ptr] = ""
    _PROGRAMS[key] = prog
    return prog, compile_s, False


def kernel_facts(prog: cl.Program, name: str, dev: cl.Device) -> dict:
    """Per-kernel facts for ``BuildInfo.extra``: private memory per work-item, the preferred
    work-group multiple (warp size), and the build log lines on registers/spills (NVIDIA)."""
    k = get_kernel(prog, name)
    info = cl.kernel_work_group_info
    out = {}
    for key, what in (("private_mem_bytes", info.PRIVATE_MEM_SIZE), ("local_mem_bytes", info.LOCAL_MEM_SIZE),
                      ("max_work_group_size", info.WORK_GROUP_SIZE),
                      ("preferred_work_group_multiple", info.PREFERRED_WORK_GROUP_SIZE_MULTIPLE)):
        try:
            out[key] = int(k.get_work_group_info(what, dev))
        except cl.Error:
            pass
    log = _BUILD_LOGS.get(prog.int_ptr, "")
    notes = [ln.strip() for ln in log.splitlines()
             if any(w in ln for w in ("entry function", "registers", "spill", "stack frame"))]
    if notes:
        out["ptxas"] = notes[:12]
    return out


_KERNELS: dict[tuple[int, str], cl.Kernel] = {}


def get_kernel(prog: cl.Program, name: str) -> cl.Kernel:
    """Kernel ``name`` of ``prog``, created once (each ``prog.name`` lookup makes a new one)."""
    key = (prog.int_ptr, name)
    if key not in _KERNELS:
        _KERNELS[key] = cl.Kernel(prog, name)
    return _KERNELS[key]


def program_cache_size() -> int:
    return len(_PROGRAMS)


# --------------------------------------------------------------------------- renderer base


@dataclass(frozen=True)
class _DeviceRays:
    """A ray batch in device buffers (origins, directions, tmin, tmax) of one slot."""

    rays: RayBatch
    bufs: list
    slot: str


@dataclass(frozen=True)
class _Launched:
    """A finished kernel's outputs, still in device buffers."""

    prepared: _DeviceRays
    outputs: list
    bufs: list
    kernel_s: float | None = None  # the launch's profiling-event seconds (None: no profiling)


class OpenCLRenderer(Renderer):
    """Common device handling, buffers and launch/timing code of the OpenCL renderers.

    Subclasses implement ``build`` (calling ``_open_device`` first) and launch their kernels
    through ``_run``; every kernel takes (uint n, origins, directions, tmin, tmax), then its
    scene arguments, then one output buffer per result array.
    """

    capabilities = Capabilities(robust_watertight=False, counters=True, device="opencl",
                                float64=False, exact_tmin=True)
    COMMON_PARAMS = {
        "device": Param(str, "auto", DEVICE_DOC),
        "work_group_size": Param(int, 0, WORK_GROUP_DOC, minimum=0, maximum=1024),
    }

    def __init__(self, **params):
        super().__init__(**params)
        self._dev = None
        self._built = False
        self.last_timing: dict[str, float] = {}
        self._ray_bufs: dict[str, tuple[int, cl.Buffer]] = {}

    @classmethod
    def capabilities_for(cls, params) -> Capabilities:
        """``device: gpu`` is a GPU cell (a distributed run sends it only to a GPU worker); 'auto'
        and a name stay "opencl": the device is chosen where the cell runs."""
        if str(params.get("device", "auto")).strip().lower() == "gpu":
            return dataclasses.replace(cls.capabilities, device="gpu")
        return cls.capabilities

    @classmethod
    def probe(cls) -> Availability:
        return probe_device("auto")

    def device_kind(self) -> str:
        """The opened device's kind ("cpu" before ``build`` opens one, or on PoCL)."""
        return "gpu" if getattr(self, "_is_gpu", False) else "cpu"

    # ---- helpers for subclasses
    def _open_device(self) -> dict:
        p, d = select_device(self.params["device"], self.name)
        self._platform, self._dev = p, d
        self._ctx, self._queue = context_for(d)
        self._is_gpu = _is(d, cl.device_type.GPU)
        wg = self.params["work_group_size"]
        if wg and wg > d.max_work_group_size:
            raise UserError(f"{self.name}: parameter work_group_size: {wg} exceeds the device's "
                            f"maximum {d.max_work_group_size} ({d.name.strip()}). Use a smaller value or 0.")
        self._local = (wg or 64) if (wg or self._is_gpu) else None
        info = device_info(p, d)
        if ICD_NOTE:
            info["icd"] = ICD_NOTE
        info["work_group_size"] = self._local or "driver"
        return info

    def _program(self, filename: str, defines: dict) -> tuple[cl.Program, float, bool]:
        return get_program(self._ctx, kernel_source(filename), defines)

    def _tree_program(self, filename: str, counters: bool, **defines) -> tuple[cl.Program, float, bool]:
        """A tree renderer's program: the shared part of ``TRI_KERNEL_FILE`` (the triangle test,
        ``-DRAYBENCH_TRIANGLE_ONLY``) before ``renderers/<filename>``, built with the traversal
        stack size ``self._stack``, ``COUNTERS`` for the counting kernels, ``ROBUST`` in robust
        mode (the watertight test) and ``defines``."""
        defines = {"RAYBENCH_TRIANGLE_ONLY": 1, "STACK_SIZE": self._stack, **defines}
        if counters:
            defines["COUNTERS"] = 1
        if self.params["robust"]:
            defines["ROBUST"] = 1
        source = kernel_source(TRI_KERNEL_FILE) + "\n" + kernel_source(filename)
        return get_program(self._ctx, source, defines)

    def _upload(self, arr: np.ndarray) -> cl.Buffer:
        """A read-only device copy of ``arr`` (at least 4 bytes: OpenCL forbids empty buffers)."""
        arr = np.ascontiguousarray(arr)
        if arr.nbytes == 0:
            arr = np.zeros(1, np.float32)
        mf = cl.mem_flags
        return cl.Buffer(self._ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=arr)

    def _buffer(self, key: str, nbytes: int) -> cl.Buffer:
        """A reusable per-renderer device buffer of at least ``nbytes`` bytes."""
        have = self._ray_bufs.get(key)
        if have is None or have[0] < nbytes:
            have = (max(nbytes, 4), cl.Buffer(self._ctx, cl.mem_flags.READ_WRITE, size=max(nbytes, 4)))
            self._ray_bufs[key] = have
        return have[1]

    def _require_built(self):
        if not self._built:
            raise RuntimeError(f"{self.name}: intersect/occluded called before build()")

    def _global_size(self, n: int) -> int:
        # OpenCL 1.2 needs the global size to be a multiple of the local size.
        pad = self._local or _PAD
        return -(-n // pad) * pad

    # ---- phases (harness.contract): rays uploaded once per slot, kernels launched on device
    # buffers, results downloaded only by fetch_*. A subclass says what to launch through
    # ``_intersect_launch`` / ``_occluded_launch`` and how to read the arrays back through
    # ``_intersect_result`` / ``_occluded_result``; intersect/occluded are the phases in a row.

    def prepare(self, rays: RayBatch, slot: str = "rays") -> "_DeviceRays":
        self._require_built()
        n = len(rays)
        t0 = time.perf_counter()
        bufs, evs = [], []
        for key, arr in (("o", rays.origins), ("d", rays.directions), ("tmin", rays.tmin), ("tmax", rays.tmax)):
            b = self._buffer(f"{slot}:{key}", arr.nbytes)
            if n:
                evs.append(cl.enqueue_copy(self._queue, b, arr, is_blocking=False))
            bufs.append(b)
        if evs:
            cl.wait_for_events(evs)
        self.last_timing = {"rays": n, "upload_s": time.perf_counter() - t0}
        return _DeviceRays(rays, bufs, slot)

    def _launch(self, prepared: "_DeviceRays", plan) -> "_Launched":
        """Run ``plan = (kernel, scene_args, outputs, work_items)`` over prepared rays; the
        outputs stay in device buffers of the rays' slot."""
        kernel, scene_args, outputs, work_items = plan
        n = len(prepared.rays)
        out_bufs = [self._buffer(f"{prepared.slot}:out_{name}", n * np.dtype(dt).itemsize) for name, dt in outputs]
        t1 = time.perf_counter()
        kernel.set_args(np.uint32(n), *prepared.bufs, *scene_args, *out_bufs)
        ev = cl.enqueue_nd_range_kernel(self._queue, kernel,
                                        (self._global_size(n if work_items is None else work_items),),
                                        None if self._local is None else (self._local,))
        ev.wait()
        wall = time.perf_counter() - t1
        try:
            event_s = (ev.profile.end - ev.profile.start) * 1e-9
        except cl.Error:
            event_s = None
        self.last_timing.update(kernel_s=wall if event_s is None else event_s, kernel_wall_s=wall)
        return _Launched(prepared, outputs, out_bufs, event_s)

    def _download(self, launched: "_Launched") -> list[np.ndarray]:
        t2 = time.perf_counter()
        n = len(launched.prepared.rays)
        results, evs = [], []
        for (name, dt), b in zip(launched.outputs, launched.bufs):
            host = np.empty(n, dt)
            evs.append(cl.enqueue_copy(self._queue, host, b, is_blocking=False))  # one sync for all
            results.append(host)
        if evs and n:
            cl.wait_for_events(evs)
        self.last_timing["download_s"] = time.perf_counter() - t2
        self.last_timing["total_s"] = sum(self.last_timing.get(k, 0.0)
                                          for k in ("upload_s", "kernel_wall_s", "download_s"))
        return results

    def intersect_prepared(self, prepared: "_DeviceRays", counters: bool = False):
        plan = self._intersect_launch(prepared.rays, counters)
        return (prepared, counters, None if plan is None else self._launch(prepared, plan))

    def fetch_hits(self, result) -> Hits:
        prepared, counters, launched = result
        arrays = None if launched is None else self._download(launched)
        return self._intersect_result(prepared.rays, counters, arrays)

    def occluded_prepared(self, prepared: "_DeviceRays"):
        plan = self._occluded_launch(prepared.rays)
        return (prepared, None if plan is None else self._launch(prepared, plan))

    def device_seconds(self, result) -> float | None:
        """The kernel's profiling-event seconds (0 when no kernel ran, None without profiling):
        the traversal as the device timed it, without launch and synchronisation latency."""
        launched = result[-1]
        return 0.0 if launched is None else launched.kernel_s

    def fetch_occluded(self, result) -> np.ndarray:
        prepared, launched = result
        arrays = None if launched is None else self._download(launched)
        return self._occluded_result(prepared.rays, arrays)

    def intersect(self, rays: RayBatch, counters: bool = False) -> Hits:
        return self.fetch_hits(self.intersect_prepared(self.prepare(rays), counters))

    def occluded(self, rays: RayBatch) -> np.ndarray:
        return self.fetch_occluded(self.occluded_prepared(self.prepare(rays)))

    # Subclasses: a launch plan (kernel, scene_args, outputs, work_items), or None when no kernel
    # is needed (no rays, no triangles); and the result from the downloaded arrays (None then).
    def _intersect_launch(self, rays: RayBatch, counters: bool):
        raise NotImplementedError

    def _intersect_result(self, rays: RayBatch, counters: bool, arrays) -> Hits:
        raise NotImplementedError

    def _occluded_launch(self, rays: RayBatch):
        raise NotImplementedError

    def _occluded_result(self, rays: RayBatch, arrays) -> np.ndarray:
        raise NotImplementedError

    # Stack-based kernels (opencl-kd, opencl-bvh) mark a ray whose stack overflowed: prim -2 from
    # intersect, 2 from occluded. Both turn that into one error and apply the miss convention.
    STRUCTURE = "structure"  # named in the overflow message

    def _stack_hits(self, rays: RayBatch, counters: bool, res) -> Hits:
        n = len(rays)
        if res is None:
            hits = Hits.misses(n)
            if counters:
                hits = Hits(hits.t, hits.prim, hits.u, hits.v, np.zeros(n, np.int32), np.zeros(n, np.int32))
            return hits
        self._raise_on_overflow(res[1] == -2)
        return self._hits(*res)

    def _stack_occluded(self, rays: RayBatch, res) -> np.ndarray:
        if res is None:
            return np.zeros(len(rays), bool)
        (occ,) = res
        self._raise_on_overflow(occ == 2)
        return occ == 1

    def _raise_on_overflow(self, overflowed: np.ndarray) -> None:
        if np.any(overflowed):
            raise RuntimeError(f"{self.name}: traversal stack overflow (STACK_SIZE={self._stack}) "
                               f"on {int(np.sum(overflowed))} rays: the {self.STRUCTURE} is deeper than its max_depth")

    def _hits(self, t, prim, u, v, nodes=None, tris=None) -> Hits:
        miss = prim < 0
        t[miss] = np.inf
        u[miss] = 0.0
        v[miss] = 0.0
        return Hits(t, prim, u, v, nodes, tris)

    def close(self) -> None:
        self._ray_bufs.clear()
        self._built = False


__all__ = [
    "BuildInfo", "ICD_NOTE", "TRI_KERNEL_FILE", "pack_leaf_triangles", "pack_triangles_float4", "OpenCLRenderer", "all_devices", "cl", "context_for", "device_info",
    "device_label", "find_nvidia_opencl_lib", "get_kernel", "get_program", "kernel_facts", "kernel_source",
    "probe_device", "registered_icds", "select_device", "setup_nvidia_icd", "write_icd_folder",
]
