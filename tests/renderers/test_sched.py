"""renderers._sched: chunk sizes for the numba traversal kernels, traversals whose answers do
not depend on how many threads shared the chunks, and how the threads are started (each
kernel's native launcher, the thread pool as the fallback)."""
import os

import numba as nb
import numpy as np
import pytest

from harness.contract import RayBatch
from harness.pipeline import primary_rays, shadow_rays
from renderers import _sched, bvh_cpu, kd_cpu
from renderers._sched import CHUNKS_PER_THREAD, MAX_CHUNK_RAYS, MIN_CHUNK_RAYS, chunking
from renderers.bvh_cpu import BvhCpu
from renderers.kd_cpu import KdCpu
from scenes import generators as G


@pytest.mark.parametrize("item_rays", [1, 16])
@pytest.mark.parametrize("threads", [1, 2, 3, 8, 64])
@pytest.mark.parametrize("n_items", [0, 1, 3, 4, 5, 63, 64, 65, 1000, 16_384, 262_144, 1_000_003])
def test_chunks_cover_every_item_in_whole_lines(n_items, threads, item_rays):
    size, n_chunks = chunking(np.array([0, threads], np.int64), n_items, item_rays)
    rays = size * item_rays
    assert MIN_CHUNK_RAYS <= rays <= MAX_CHUNK_RAYS and rays % MIN_CHUNK_RAYS == 0
    # chunk c covers items [c·size, min(n_items, (c+1)·size)): all of them, none twice
    assert n_chunks * size >= n_items and (n_chunks - 1) * size < max(n_items, 1)
    if n_items * item_rays >= threads * CHUNKS_PER_THREAD * MAX_CHUNK_RAYS:
        assert rays == MAX_CHUNK_RAYS  # work enough: the longest runs of neighbouring rays
    elif n_items * item_rays < threads * CHUNKS_PER_THREAD * MIN_CHUNK_RAYS:
        assert rays == MIN_CHUNK_RAYS  # little work: as many chunks as the floor allows
    else:
        assert n_chunks >= threads * CHUNKS_PER_THREAD // 2


def test_more_threads_never_get_fewer_chunks():
    n = 100_000
    counts = [chunking(np.array([0, t], np.int64), n, 1)[1] for t in (1, 2, 4, 8, 16, 32)]
    assert counts == sorted(counts) and counts[-1] > counts[0]


@pytest.fixture(scope="module")
def scene():
    return G.blob(20_000)


@pytest.mark.parametrize("make", [lambda: KdCpu(split="sah"), lambda: BvhCpu(width=2),
                                  lambda: BvhCpu(width=4), lambda: KdCpu(split="sah", packets=False)],
                         ids=["kd-cpu", "bvh-cpu w2", "bvh-cpu w4", "kd-cpu 1-ray"])
def test_answers_do_not_depend_on_the_thread_count(scene, make):
    """Image sizes whose tile count is not a multiple of any chunk, so the last chunk is ragged,
    and a 300×200 image, large enough for chunks above the floor at one thread: every ray's
    answer is the same bit for bit at every thread count this machine offers."""
    r = make()
    r.build(scene)
    threads = nb.get_num_threads()
    try:
        for w, h in ((37, 23), (300, 200)):
            rays = primary_rays(scene.camera.with_resolution(w, h))
            flat = RayBatch.make(rays.origins, rays.directions)  # no width: consecutive packets
            answers = []
            for t in range(1, nb.config.NUMBA_NUM_THREADS + 1):
                nb.set_num_threads(t)
                cam = r.intersect(rays)
                sh = shadow_rays(scene, rays, cam).batch
                answers.append((cam.prim, cam.t.view(np.uint32), r.intersect(flat).prim,
                                np.asarray(r.occluded(sh))))
            for other in answers[1:]:
                for a, b in zip(answers[0], other):
                    np.testing.assert_array_equal(a, b)
            assert (answers[0][0] >= 0).any() and (answers[0][0] < 0).any()
    finally:
        nb.set_num_threads(threads)


def _kernels(module):
    """Every kernel a module hands to ``run_workers``: its ``nogil`` dispatchers that end in the
    chunk counter, module globals or held in its kernel tables."""
    found = [v for v in vars(module).values() if isinstance(v, nb.core.registry.CPUDispatcher)
             and v.targetoptions.get("nogil") and not v.targetoptions.get("parallel")]
    return {id(k): k for k in found}.values()


@pytest.mark.parametrize("module", [bvh_cpu, kd_cpu], ids=["bvh-cpu", "kd-cpu"])
def test_every_kernel_has_a_native_launcher_in_its_own_module(module):
    """A kernel without a launcher would silently fall back to the pool, and one defined in
    another file would be cached on that file's content alone (stale after an edit here)."""
    tables = [k for pair in getattr(module, "_WIDE", getattr(module, "_KERNELS", {})).values() for k in pair]
    kernels = list(_kernels(module))
    assert {id(k) for k in tables} <= {id(k) for k in kernels}
    assert len(kernels) >= 4
    for k in kernels:
        launcher = _sched._LAUNCHERS[k]
        assert launcher.py_func.__module__ == module.__name__
        assert launcher.py_func.__code__.co_filename == module.__file__
        assert launcher.targetoptions.get("parallel") and launcher.targetoptions.get("nogil")


@pytest.fixture
def two_threads():
    if nb.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one CPU: run_workers calls the kernel in the caller's thread")
    before = nb.get_num_threads()
    nb.set_num_threads(2)
    yield
    nb.set_num_threads(before)


@pytest.fixture
def submitted(monkeypatch):
    """The helper counts of every thread-pool launch (``_sched._submit``), in order; the pool
    still runs them."""
    calls = []
    real_submit = _sched._submit
    monkeypatch.setattr(_sched, "_submit", lambda n, k, a: calls.append(n) or real_submit(n, k, a))
    return calls


def _answers(r, scene):
    rays = primary_rays(scene.camera.with_resolution(40, 24))
    cam = r.intersect(rays)
    sh = shadow_rays(scene, rays, cam).batch
    return cam.prim, cam.t.view(np.uint32), np.asarray(r.occluded(sh))


@pytest.mark.parametrize("make", [lambda: BvhCpu(width=2), lambda: BvhCpu(width=8, robust=True),
                                  lambda: KdCpu(split="sah")], ids=["bvh-cpu w2", "bvh-cpu w8 robust", "kd-cpu"])
def test_native_launch_and_the_pool_give_the_same_answers(scene, make, two_threads, submitted, monkeypatch):
    if _sched.native_layer() is None:
        pytest.skip("no numba threading layer loads here: the pool is the only path")
    r = make()
    r.build(scene)
    native = _answers(r, scene)
    assert submitted == []  # the threading layer started every worker
    monkeypatch.setenv("RAYBENCH_THREAD_POOL", "1")
    pooled = _answers(r, scene)
    assert submitted == [1, 1]  # intersect and occluded each ran one helper beside the caller
    for a, b in zip(native, pooled):
        np.testing.assert_array_equal(a, b)


def test_a_forked_child_or_a_missing_layer_falls_back_to_the_pool(scene, two_threads, submitted, monkeypatch):
    r = BvhCpu()
    r.build(scene)
    expect = _answers(r, scene)
    submitted.clear()  # only the launches below are counted
    # a process forked from one whose layer was loaded: its pid is not the one recorded
    monkeypatch.setitem(_sched._layer, "pid", os.getpid() + 1)
    monkeypatch.setitem(_sched._layer, "name", "omp")
    assert _sched.native_layer() is None
    got = _answers(r, scene)
    assert submitted == [1, 1]
    # no layer loads at all (the probe raises, as numba does without TBB, OpenMP or workqueue)
    def no_layer(x):
        raise ValueError("No threading layer could be loaded.")
    monkeypatch.setitem(_sched._layer, "pid", None)
    monkeypatch.setattr(_sched, "_probe", no_layer)
    assert _sched.native_layer() is None
    got2 = _answers(r, scene)
    assert submitted == [1, 1, 1, 1]
    for a, b, c in zip(expect, got, got2):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
