"""The packet kernels' memory helpers: renderers._lanes.unmasked, the identity lane updates are
stored through, and renderers._sched.worker_output, the cache-line-aligned output arrays."""
import numba as nb
import numpy as np

from renderers._lanes import unmasked


@nb.njit(cache=False)
def _through(a, c):
    out = np.empty_like(a)
    for i in range(a.shape[0]):
        # the lane-update form the kernels use: keep the old value unless c[i]
        out[i] = unmasked(np.float32(7.0) if c[i] else a[i])
    return out


def test_unmasked_keeps_every_bit():
    # -0 is the case a plain "+ 0" would change (to +0); NaN payloads and infinities must pass too
    a = np.array([-0.0, 0.0, 1.5, -2.0, np.inf, -np.inf, np.nan, 1e-45, -1e-45, 3.4e38],
                 np.float32)
    a = np.concatenate([a, np.frombuffer(np.uint32(0x7FC01234).tobytes(), np.float32)])
    got = _through(a, np.zeros(len(a), np.bool_))
    np.testing.assert_array_equal(got.view(np.uint32), a.view(np.uint32))


def test_unmasked_takes_the_new_value():
    a = np.array([-0.0, 1.0, np.nan], np.float32)
    got = _through(a, np.array([True, False, True]))
    np.testing.assert_array_equal(got.view(np.uint32),
                                  np.array([7.0, 1.0, 7.0], np.float32).view(np.uint32))


def test_worker_output_starts_on_a_cache_line():
    from renderers._sched import CACHE_LINE, worker_output

    for n, dt in ((1, np.float32), (262_144, np.float32), (1000, np.bool_), (7, np.int32), (0, np.float32)):
        a = worker_output(n, dt)
        assert a.shape == (n,) and a.dtype == dt and a.flags.c_contiguous and a.flags.writeable
        if n:
            assert a.ctypes.data % CACHE_LINE == 0
            a[:] = 1  # the whole view is usable memory
