"""What is specific to ``mitsuba``: libLLVM discovery, variant resolution, probe messages, tmin.

Agreement with the oracle on the shared scenes is the conformance suite's job; here only a small
scene checks that Mitsuba, Embree and the oracle give the same hits for the same rays.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from harness.contract import RayBatch
from harness.errors import UserError
from renderers import _llvm
from renderers import mitsuba as mod
from scenes.model import Camera, PointLight, Scene

LLVM = _llvm.find_libllvm()
needs_llvm = pytest.mark.skipif(LLVM.path is None, reason=f"mitsuba llvm: {LLVM.reason} — {LLVM.fix}")


def _probe_subprocess(env_changes: dict) -> dict:
    env = os.environ.copy()
    env.update(env_changes)
    proc = subprocess.run([sys.executable, "-m", "harness.probe", "mitsuba"], capture_output=True,
                          text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _grid(n: int = 32) -> Scene:
    xs = np.linspace(0.0, 1.0, n + 1)
    X, Y = np.meshgrid(xs, xs)
    v = np.stack([X.ravel(), Y.ravel(), 0.1 * np.sin(7 * X.ravel()) * np.cos(5 * Y.ravel())], 1)
    a = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    f = np.concatenate([np.stack([a, a + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + n + 1], 1)])
    return Scene("wavy", v.astype(np.float32), f.astype(np.int32), (0.5, 0.5, 0.5),
                 Camera([0.5, 0.5, 3], [0.5, 0.5, 0]), (PointLight([0.5, 0.5, 3], 1.0),))


# ----------------------------------------------------------------------------- libLLVM search


def test_llvm_version_read_from_debian_names(tmp_path):
    for name, ver in [("libLLVM-19.so", 19), ("libLLVM.so.19.1", 19), ("libLLVM-15.so.1", 15),
                      ("libLLVM-14.0.6.so.1", 14)]:
        assert _llvm.llvm_version(str(tmp_path / name)) == ver


def test_find_libllvm_prefers_newest_at_least_17(tmp_path):
    for name in ("libLLVM-15.so", "libLLVM-18.so", "libLLVM.so.20.1"):
        (tmp_path / name).write_bytes(b"")
    got = _llvm.find_libllvm(search_dirs=(str(tmp_path),), environ={})
    assert got.version == 20 and got.path.endswith("libLLVM.so.20.1")


def test_probe_reports_missing_libllvm_with_the_fix(tmp_path, monkeypatch):
    (tmp_path / "libLLVM-15.so").write_bytes(b"")  # only the too-old system LLVM
    monkeypatch.setattr(_llvm, "SEARCH_DIRS", (str(tmp_path),))
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setattr(_llvm, "cuda_optix_status", lambda: (False, "no CUDA device", "use llvm"))
    avail = mod.Mitsuba.probe()  # returns before importing drjit: safe in-process
    assert not avail.available
    assert avail.describe() == ("unavailable: libLLVM >= 17 not found (found: LLVM 15) — "
                                "apt-get install libllvm19 (or set DRJIT_LIBLLVM_PATH)")
    with pytest.raises(UserError, match="libLLVM >= 17 not found"):
        mod.Mitsuba(variant="llvm_ad_rgb")


def test_probe_rejects_bad_drjit_libllvm_path_without_crashing(tmp_path):
    bad = tmp_path / "libLLVM-19.so"  # right name, not a library: only the existence is checked
    missing = _probe_subprocess({"DRJIT_LIBLLVM_PATH": str(tmp_path / "nope.so")})
    assert not missing["available"] and "does not exist" in missing["reason"]
    assert "DRJIT_LIBLLVM_PATH" in missing["fix"]
    old = sorted(p for v, p in _llvm.candidates() if v < _llvm.MIN_LLVM)
    if old:  # the real LLVM 15 would abort Dr.Jit: the probe must refuse it before import
        got = _probe_subprocess({"DRJIT_LIBLLVM_PATH": old[0]})
        assert not got["available"] and "Dr.Jit needs >= 17" in got["reason"], got
    bad.write_bytes(b"not an ELF file")
    got = _probe_subprocess({"DRJIT_LIBLLVM_PATH": str(bad)})
    # Dr.Jit fails to load it: reported with the path and the fix, not crashed
    assert not got["available"] and str(bad) in got["reason"], got
    assert "DRJIT_LIBLLVM_PATH" in got["fix"]


def test_cuda_variant_reports_unavailable_without_gpu():
    ok, reason, fix = _llvm.cuda_optix_status()
    if ok:
        pytest.skip("a CUDA device with OptiX is present here")
    variant, why, how = mod.resolve_variant("cuda_ad_rgb")
    assert variant is None and why.startswith("cuda_ad_rgb: ") and how == fix
    with pytest.raises(UserError, match="unavailable: cuda_ad_rgb"):
        mod.Mitsuba(variant="cuda_ad_rgb")
    auto, _, _ = mod.resolve_variant("auto")
    assert auto == ("llvm_ad_rgb" if LLVM.path else None)


# ----------------------------------------------------------------------------- tracing


@needs_llvm
def test_probe_subprocess_available_with_llvm():
    got = _probe_subprocess({})
    assert got["available"], got
    assert "llvm_ad_rgb" in got["detail"]


@pytest.fixture(scope="module")
def mitsuba_grid():
    if LLVM.path is None:
        pytest.skip(f"mitsuba llvm: {LLVM.reason}")
    r = mod.Mitsuba(variant="llvm_ad_rgb")
    info = r.build(_grid())
    return r, info


def test_mitsuba_build_records_variant_and_compile_time(mitsuba_grid):
    _, info = mitsuba_grid
    assert info.extra["variant"] == "llvm_ad_rgb" and info.extra["robust"] is False
    assert info.compile_s is not None and info.compile_s > 0
    # Dr.Jit's kernel cache is raybench's own folder ($RAYBENCH_CACHE/drjit, by default under
    # ~/.cache/raybench), not Dr.Jit's default
    assert info.extra["kernel_cache"] == str(mod.cache_dir())
    assert Path(info.extra["kernel_cache"]).name == "drjit"


def test_mitsuba_agrees_with_embree_and_oracle(mitsuba_grid):
    from renderers.embree import Embree
    from renderers.oracle import Oracle

    r, _ = mitsuba_grid
    scene = _grid()
    rng = np.random.default_rng(12345)
    n = 3000
    o = np.c_[rng.uniform(0.0, 1.0, (n, 2)), np.full(n, 2.0)]
    d = np.c_[rng.normal(0, 0.2, (n, 2)), -np.ones(n)] * rng.uniform(0.5, 2.0, (n, 1))
    rays = RayBatch.make(o, d, rng.uniform(0, 1.5, n) * (np.arange(n) % 2), rng.uniform(1.5, 4, n))
    oracle, embree = Oracle(), Embree(threads=1)
    oracle.build(scene)
    embree.build(scene)
    ref, emb, got = oracle.intersect(rays), embree.intersect(rays), r.intersect(rays)
    assert 0.2 < ref.hit.mean() < 0.95  # the scene and rays test both hits and misses
    np.testing.assert_array_equal(got.prim, ref.prim)
    np.testing.assert_array_equal(got.prim, emb.prim)
    h = ref.hit
    np.testing.assert_allclose(got.t[h], ref.t[h], rtol=2e-6)
    np.testing.assert_allclose(got.u[h], ref.u[h], atol=2e-5)
    np.testing.assert_allclose(got.v[h], ref.v[h], atol=2e-5)
    np.testing.assert_array_equal(r.occluded(rays), ref.hit)


def test_mitsuba_tmin_emulation(mitsuba_grid):
    r, _ = mitsuba_grid
    # the grid surface lies in z in [-0.1, 0.1]; rays from z = 2 straight down with |d| = 2
    o = [[0.3, 0.6, 2.0]] * 3
    d = [[0.0, 0.0, -2.0]] * 3
    rays = RayBatch.make(o, d, [0.0, 0.5, 1.2], [np.inf, np.inf, np.inf])
    hits = r.intersect(rays)
    assert hits.prim[0] >= 0 and hits.prim[1] == hits.prim[0] and hits.prim[2] == -1
    np.testing.assert_allclose(hits.t[1], hits.t[0], rtol=1e-6)
    assert 0.9 < hits.t[0] < 1.1
    assert r.occluded(rays).tolist() == [True, True, False]


def test_mitsuba_degenerate_rays_are_clean_misses(mitsuba_grid):
    r, _ = mitsuba_grid
    o = [[0.5, 0.5, 2.0], [np.nan, 0.5, 2.0], [0.5, 0.5, 2.0]]
    d = [[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]]
    rays = RayBatch.make(o, d, [0, 0, 3], [np.inf, np.inf, 1])
    hits = r.intersect(rays)
    assert (hits.prim == -1).all() and np.isinf(hits.t).all() and not np.isnan(hits.u).any()
    assert not r.occluded(rays).any()


# ----------------------------------------------------------------------------- kernel clock


def test_llvm_kernel_history_sums_the_calls_own_kernels_and_keeps_the_host_clock(mitsuba_grid):
    """On llvm_* the traversal stays on the host's clock (device_seconds None) and the kernels'
    own time, from Dr.Jit's kernel history, comes back apart: positive, within the call's wall
    time, and only the call's own launches (the uploads of ``prepare`` left out)."""
    import time

    r, _ = mitsuba_grid
    rng = np.random.default_rng(7)
    n = 20000
    org = np.column_stack([rng.uniform(0, 1, n), rng.uniform(0, 1, n), np.full(n, 2.0)])
    rays = RayBatch.make(org, np.tile([0.0, 0.0, -1.0], (n, 1)))
    for call, fetch in ((r.intersect_prepared, r.fetch_hits), (r.occluded_prepared, r.fetch_occluded)):
        prepared = r.prepare(rays)
        t0 = time.perf_counter()
        res = call(prepared)
        wall = time.perf_counter() - t0
        assert r.device_seconds(res) is None
        k = r.kernel_seconds(res)
        assert 0 < k <= wall, (call.__name__, k, wall)
        fetch(res)
    # nothing launched: no rays that can hit, no kernel time
    empty = r.intersect_prepared(r.prepare(RayBatch.make(np.zeros((3, 3)), np.zeros((3, 3)))))
    assert r.kernel_seconds(empty) == 0.0


def test_cuda_variant_reports_its_kernel_sum_as_the_device_clock(mitsuba_grid):
    """device_seconds is the kernel sum exactly when the variant is cuda_*: checked on the llvm
    renderer relabelled, since the choice depends on the variant name alone."""
    r, _ = mitsuba_grid
    rays = RayBatch.make([[0.5, 0.5, 2.0]], [[0.0, 0.0, -1.0]])
    res = r.intersect_prepared(r.prepare(rays))
    r.variant = "cuda_ad_rgb"
    try:
        assert r.device_seconds(res) == r.kernel_seconds(res) > 0
    finally:
        r.variant = "llvm_ad_rgb"
    assert r.device_seconds(res) is None
