"""renderers._sched: chunk sizes for the numba traversal kernels, and traversals whose answers do
not depend on how many threads shared the chunks."""
import numba as nb
import numpy as np
import pytest

from harness.contract import RayBatch
from harness.pipeline import primary_rays, shadow_rays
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
