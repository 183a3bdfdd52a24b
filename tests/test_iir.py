"""hil.iir against scipy.signal, the reference it replaces on the plant's and the ride
metrics' path: designs to rounding, the recursion to the bit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from hil import iir


@pytest.mark.parametrize("fs_hz", [125.0, 500.0, 2000.0])
@pytest.mark.parametrize("share", [0.001, 0.05, 0.2, 0.45])
def test_butterworth_is_scipys(fs_hz, share):
    cutoff = share * fs_hz
    np.testing.assert_allclose(iir.butter2_lowpass_sos(cutoff, fs_hz),
                               signal.butter(2, cutoff, fs=fs_hz, output="sos"),
                               rtol=1e-14, atol=1e-16)


@pytest.mark.parametrize("cutoff_hz", [0.0, -1.0, 250.0, 300.0])
def test_a_cutoff_outside_the_band_is_refused(cutoff_hz):
    with pytest.raises(ValueError, match="cutoff"):
        iir.butter2_lowpass_sos(cutoff_hz, 500.0)


def cascade() -> np.ndarray:
    return np.vstack([signal.butter(2, 30.0, fs=500.0, output="sos"),
                      signal.butter(2, 5.0, fs=500.0, output="sos")])


def test_steady_state_start_is_scipys_and_holds_a_constant():
    sos = cascade()
    np.testing.assert_array_equal(iir.sosfilt_zi(sos), signal.sosfilt_zi(sos))
    y, _ = iir.sosfilt(sos, np.full(200, 3.0), zi=3.0 * iir.sosfilt_zi(sos))
    np.testing.assert_allclose(y, 3.0, rtol=1e-12)


@pytest.mark.parametrize("n", [1, 7, 900, iir.PYTHON_LOOP_MAX_SAMPLES + 10])
def test_the_recursion_is_scipys_to_the_bit(n):
    """Both paths: the Python loop (short) and scipy's own (long), with state and without,
    one channel and three."""
    sos = cascade()
    rng = np.random.default_rng(n)
    x1 = rng.standard_normal(n)
    np.testing.assert_array_equal(iir.sosfilt(sos, x1), signal.sosfilt(sos, x1))
    x3 = rng.standard_normal((n, 3))
    zi = signal.sosfilt_zi(sos)[:, :, None] * x3[0][None, None, :]
    got, got_zi = iir.sosfilt(sos, x3, zi=zi)
    want, want_zi = signal.sosfilt(sos, x3, axis=0, zi=zi)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got_zi, want_zi)


def test_a_stream_in_blocks_equals_one_call():
    sos = cascade()
    x = np.random.default_rng(3).standard_normal((500, 2))
    state = signal.sosfilt_zi(sos)[:, :, None] * x[0][None, None, :]
    whole, _ = signal.sosfilt(sos, x, axis=0, zi=state.copy())
    parts = [iir.sosfilt_steps(sos, x[i:i + 3], state) for i in range(0, len(x), 3)]
    np.testing.assert_array_equal(np.concatenate(parts), whole)


@pytest.mark.parametrize(("b", "a"), [([1.0], [1.0, 2.0, 3.0]), ([1.0, 0.0, 0.0], [1.0, 0.5, 4.0]),
                                      ([2.0, 1.0], [1.0, 3.0]), ([0.5, 0.0], [2.0, 2.0, 5.0])])
def test_bilinear_is_scipys(b, a):
    got_b, got_a = iir.bilinear(b, a, 7.3)
    want_b, want_a = signal.bilinear(b, a, fs=7.3)
    np.testing.assert_allclose(got_b, want_b, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(got_a, want_a, rtol=1e-13, atol=1e-15)


def test_unnormalised_sections_are_refused():
    sos = cascade()
    sos[0, 3] = 2.0
    with pytest.raises(ValueError, match="a0 = 1"):
        iir.sosfilt(sos, np.zeros(4))
