"""renderers._lanes.unmasked: the identity the packet kernels store lane updates through."""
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
