"""IIR filtering in numpy alone: the second-order Butterworth low-pass, the bilinear
transform of a low-order analog section, steady-state initial conditions and the
second-order-section recursion.

The plant's sensor filters and the ride metrics need only these few lines, while importing
``scipy.signal`` costs 1.5 s here and minutes in the emulated VM of the vcan suite, once in
every process that simulates. Designs agree with SciPy's to rounding (tests/test_iir.py);
the recursion is SciPy's transposed direct form II in its order of operations, so its
output is SciPy's to the bit, and long signals (where a Python loop would be slow) go to
``scipy.signal.sosfilt`` itself.
"""

from __future__ import annotations

import math

import numpy as np

#: Longer signals are filtered by scipy.signal.sosfilt (same result, compiled loop).
PYTHON_LOOP_MAX_SAMPLES = 4096


def butter2_lowpass_sos(cutoff_hz: float, fs_hz: float) -> np.ndarray:
    """(1, 6) second-order section of the 2nd-order Butterworth low-pass at ``cutoff_hz``
    (``scipy.signal.butter(2, cutoff_hz, fs=fs_hz, output="sos")``): the analog prototype
    pre-warped so the -3 dB point lands on ``cutoff_hz``, then the bilinear transform."""
    if not 0 < cutoff_hz < fs_hz / 2:
        raise ValueError(f"cutoff {cutoff_hz:g} Hz must lie in (0, {fs_hz / 2:g}) Hz")
    # In normalised frequency (Nyquist = 1, "fs" = 2) as SciPy computes it, to its rounding.
    fs2 = 4.0
    warped = fs2 * math.tan(math.pi * (2.0 * cutoff_hz / fs_hz) / 2.0)
    # Analog poles warped·(-exp(±iπ/4)); each maps to (2fs + p) / (2fs - p).
    p = warped * -np.exp(1j * math.pi * np.array([-1.0, 1.0]) / 4.0)
    pd = (fs2 + p) / (fs2 - p)
    gain = float(warped**2 * np.real(1.0 / np.prod(fs2 - p)))
    re, im = pd[0].real, pd[0].imag
    return np.array([[gain, 2.0 * gain, gain, 1.0, -(re + re), re * re + im * im]])


def bilinear(b: np.ndarray, a: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """The digital filter (bz, az) of analog polynomials ``b(s)/a(s)`` (highest power first)
    under s = 2·fs·(z - 1)/(z + 1), normalised to az[0] = 1 (``scipy.signal.bilinear``).
    Each term s^i becomes (2fs)^i (z - 1)^i (z + 1)^(M - i) over (z + 1)^M."""
    b = np.atleast_1d(np.asarray(b, dtype=float))
    a = np.atleast_1d(np.asarray(a, dtype=float))
    order = max(len(a), len(b)) - 1

    def transform(poly: np.ndarray) -> np.ndarray:
        out = np.zeros(order + 1)
        for power, coef in enumerate(poly[::-1]):  # coef of s**power
            term = np.array([1.0])
            for _ in range(power):
                term = np.convolve(term, [1.0, -1.0])
            for _ in range(order - power):
                term = np.convolve(term, [1.0, 1.0])
            out += coef * (2.0 * fs) ** power * term
        return out

    bz, az = transform(b), transform(a)
    nonzero = np.flatnonzero(az)
    if not nonzero.size:
        raise ValueError("the denominator is zero")
    lead = az[nonzero[0]]
    return bz / lead, az / lead


def sosfilt_zi(sos: np.ndarray) -> np.ndarray:
    """(sections, 2) state of a filter at rest under a unit step input
    (``scipy.signal.sosfilt_zi``): scale by the input's level to start at it."""
    sos = np.asarray(sos, dtype=float)
    zi = np.empty((len(sos), 2))
    scale = 1.0
    for s, (b0, b1, b2, a0, a1, a2) in enumerate(sos):
        if a0 != 1.0:
            b0, b1, b2, a1, a2 = b0 / a0, b1 / a0, b2 / a0, a1 / a0, a2 / a0
        # z = A^T z + B at the steady state, A the companion matrix of the denominator.
        i_minus_a = np.array([[1.0 + a1, -1.0], [a2, 1.0]])
        zi[s] = scale * np.linalg.solve(i_minus_a, np.array([b1 - a1 * b0, b2 - a2 * b0]))
        scale *= (b0 + b1 + b2) / (1.0 + a1 + a2)
    return zi


def sosfilt(sos: np.ndarray, x: np.ndarray, zi: np.ndarray | None = None
            ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """``scipy.signal.sosfilt(sos, x, axis=0, zi=zi)``: the sections in cascade along axis
    0 (transposed direct form II). ``zi`` (sections, 2, *x.shape[1:]) is the state, updated;
    with it the result is ``(y, zi)``. Normalised sections (a0 = 1) only."""
    sos = np.asarray(sos, dtype=float)
    x = np.asarray(x)
    if sos.ndim != 2 or sos.shape[1] != 6 or not np.all(sos[:, 3] == 1.0):
        raise ValueError("sos must be (sections, 6) with a0 = 1")
    if len(x) > PYTHON_LOOP_MAX_SAMPLES:
        from scipy import signal

        if zi is None:
            return signal.sosfilt(sos, x, axis=0)
        return signal.sosfilt(sos, x, axis=0, zi=zi)
    state = (np.zeros((len(sos), 2, *x.shape[1:]), dtype=np.result_type(x, sos))
             if zi is None else np.array(zi, dtype=np.result_type(zi, x, sos)))
    out = sosfilt_steps(sos, x, state)
    return out if zi is None else (out, state)


def sosfilt_steps(sos: np.ndarray, x: np.ndarray, state: np.ndarray) -> np.ndarray:
    """The recursion sample by sample, ``state`` (sections, 2, ...) updated in place: for
    the few samples of a real-time plant cycle, where sosfilt's set-up costs ten times
    the arithmetic."""
    out = np.empty(x.shape, dtype=np.result_type(x, sos))
    for n in range(len(x)):
        v = x[n]
        for s, (b0, b1, b2, _a0, a1, a2) in enumerate(sos):
            z = state[s]
            y = b0 * v + z[0]
            z[0] = b1 * v - a1 * y + z[1]
            z[1] = b2 * v - a2 * y
            v = y
        out[n] = v
    return out
