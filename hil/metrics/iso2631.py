"""ISO 2631-1:1997 whole-body vibration: frequency weightings Wk and Wd and the ride metrics.

The weightings are built from the standard's definition (ISO 2631-1:1997 Annex A; the same
parameters are restated in ISO 8041), as the product of

* band limiting: 2nd-order Butterworth high-pass at f1 = 0.4 Hz and low-pass at f2 = 100 Hz
  (Q1 = Q2 = 1/sqrt(2));
* the acceleration-velocity transition H_t(s) = (1 + s/w3) / (1 + s/(Q4 w4) + s^2/w4^2);
* the upward step H_s(s) = (1 + s/(Q5 w5) + s^2/w5^2) / (1 + s/(Q6 w6) + s^2/w6^2) * (w5/w6)^2
  (Wk only; H_s = 1 for Wd).

Parameters (Hz): Wk f3 = 12.5, f4 = 12.5, Q4 = 0.63, f5 = 2.37, Q5 = 0.91, f6 = 3.35, Q6 = 0.91;
Wd f3 = 2.0, f4 = 2.0, Q4 = 0.63, no step. Checked against Table 3.1 "Parameters and transfer
functions of the frequency weightings (source: ISO 8041)" of the Larson Davis HVM200 Reference
Manual (IHVM200.01 Rev C, p. 3-14..3-16), e.g.
https://www.easymanua.ls/larson-davis/hvm200/manual/686640?p=30 .

Time-domain filter (:func:`weight`): each analog section (two band-limiting biquads, the
a-v transition and, for Wk, the step) is discretised separately with the bilinear transform,
pre-warped at that section's own pole frequency (f1, f2, f4, f6), and run as cascaded
second-order sections from rest. Pre-warping makes every corner frequency exact; between and
above the corners the bilinear map f_analog = fs/pi * tan(pi f / fs) compresses the frequency
axis, so the digital response falls below the analog one as f approaches fs/2 (it reaches zero
at fs/2, where the low-pass has its double zero). Measured deviation |H_digital|/|H_analog| - 1:

* fs = 2000 Hz: within 0.1 % up to 40 Hz, -0.35 % at 80 Hz, -0.8 % at 100 Hz;
* fs = 500 Hz: within 0.5 % up to 20 Hz, about -1 % at 31.5 Hz, -1.5 % at 40 Hz, -3 % at 63 Hz,
  -6 % at 80 Hz and -13 % at 100 Hz, so at 500 Hz content above ~40 Hz is attenuated slightly
  more than the standard asks.

Both of our sample rates (500 Hz and 2 kHz) are fine for Wk/Wd ride comfort, whose energy in
vehicle signals lies well below 40 Hz. Sample rates at or below 2 * f2 = 200 Hz are refused, and
rates below ~500 Hz are not recommended.

The filter design and the recursion are numpy (:mod:`hil.iir`): a short drive's ride metrics
import no SciPy; a long signal's recursion runs in ``scipy.signal.sosfilt`` (the same result).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.iir import bilinear, sosfilt

__all__ = [
    "WEIGHTINGS",
    "mtvv",
    "peak_abs",
    "vdv",
    "weight",
    "weighted_rms",
    "weighting_response",
]

_Q_BUTTERWORTH = 1.0 / math.sqrt(2.0)
MTVV_INTEGRATION_S = 1.0
"""Integration time of the running r.m.s. for MTVV (ISO 2631-1 6.3.1: 1 s)."""


@dataclass(frozen=True)
class _Weighting:
    f1_hz: float
    f2_hz: float
    f3_hz: float
    f4_hz: float
    q4: float
    f5_hz: float | None = None
    q5: float | None = None
    f6_hz: float | None = None
    q6: float | None = None


WEIGHTINGS: dict[str, _Weighting] = {
    # Vertical (z), seated / standing / recumbent.
    "Wk": _Weighting(0.4, 100.0, 12.5, 12.5, 0.63, 2.37, 0.91, 3.35, 0.91),
    # Horizontal (x, y), seated / standing.
    "Wd": _Weighting(0.4, 100.0, 2.0, 2.0, 0.63),
}


def _lookup(name: str) -> _Weighting:
    for key, value in WEIGHTINGS.items():
        if name.lower() == key.lower():
            return value
    raise ValueError(f"unknown weighting {name!r}; expected one of {sorted(WEIGHTINGS)}")


def _w(f_hz: float) -> float:
    return 2.0 * math.pi * f_hz


def _analog_sections(p: _Weighting) -> list[tuple[list[float], list[float], float]]:
    """(b, a, prewarp_hz) per section; b and a are s-polynomials, highest power first."""
    w1, w2, w3, w4 = _w(p.f1_hz), _w(p.f2_hz), _w(p.f3_hz), _w(p.f4_hz)
    q = _Q_BUTTERWORTH
    sections = [
        # High-pass: s^2 / (s^2 + s w1/Q + w1^2).
        ([1.0, 0.0, 0.0], [1.0, w1 / q, w1 * w1], p.f1_hz),
        # Low-pass: w2^2 / (s^2 + s w2/Q + w2^2).
        ([0.0, 0.0, w2 * w2], [1.0, w2 / q, w2 * w2], p.f2_hz),
        # a-v transition: (1 + s/w3) / (1 + s/(Q4 w4) + s^2/w4^2).
        ([0.0, 1.0 / w3, 1.0], [1.0 / (w4 * w4), 1.0 / (p.q4 * w4), 1.0], p.f4_hz),
    ]
    if p.f5_hz is not None:
        assert p.q5 is not None and p.f6_hz is not None and p.q6 is not None
        w5, w6 = _w(p.f5_hz), _w(p.f6_hz)
        gain = (w5 / w6) ** 2
        sections.append(
            (
                [gain / (w5 * w5), gain / (p.q5 * w5), gain],
                [1.0 / (w6 * w6), 1.0 / (p.q6 * w6), 1.0],
                p.f6_hz,
            )
        )
    return sections


def weighting_response(name: str, f_hz: ArrayLike) -> complex | NDArray[np.complex128]:
    """Complex analog response H(j 2 pi f) of weighting ``name`` ("Wk" or "Wd").

    ``abs()`` of it is the weighting factor the standard tabulates. A scalar frequency gives a
    Python complex, an array gives an array of the same shape.
    """
    p = _lookup(name)
    f = np.asarray(f_hz, dtype=float)
    s = 1j * 2.0 * np.pi * f
    h = np.ones_like(s)
    for b, a, _ in _analog_sections(p):
        h = h * np.polyval(b, s) / np.polyval(a, s)
    return complex(h) if h.ndim == 0 else h


def _sos(name: str, fs_hz: float) -> NDArray[np.float64]:
    p = _lookup(name)
    if not fs_hz > 2.0 * p.f2_hz:
        raise ValueError(f"fs_hz must exceed {2.0 * p.f2_hz:g} Hz (2 * f2), got {fs_hz!r}")
    rows = []
    for b, a, f_warp in _analog_sections(p):
        wp = _w(f_warp)
        # bilinear() maps s = 2 K (z-1)/(z+1); choosing K so that the analog frequency wp lands
        # exactly on the digital frequency wp is the classic pre-warping.
        k = wp / (2.0 * math.tan(wp / (2.0 * fs_hz)))
        bz, az = bilinear(b, a, k)
        bz = np.concatenate([np.zeros(3 - len(bz)), bz]) if len(bz) < 3 else bz
        az = np.concatenate([np.zeros(3 - len(az)), az]) if len(az) < 3 else az
        rows.append(np.concatenate([bz / az[0], az / az[0]]))
    return np.asarray(rows, dtype=float)


def weight(signal: ArrayLike, fs_hz: float, name: str) -> NDArray[np.float64]:
    """Frequency-weight a sampled acceleration with ``name`` ("Wk" or "Wd").

    The filter starts at rest (zero initial state), so the first seconds carry the 0.4 Hz
    high-pass transient. Units are those of the input (m/s^2 in, m/s^2 out).
    """
    x = np.asarray(signal, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"signal must be 1-D, got shape {x.shape}")
    return np.asarray(sosfilt(_sos(name, float(fs_hz)), x), dtype=float)


def _weighted(a_mps2: ArrayLike, fs_hz: float, name: str) -> NDArray[np.float64]:
    aw = weight(a_mps2, fs_hz, name)
    if aw.size == 0:
        raise ValueError("signal is empty")
    return aw


def weighted_rms(a_mps2: ArrayLike, fs_hz: float, name: str) -> float:
    """Frequency-weighted r.m.s. acceleration a_w over the whole record, in m/s^2."""
    aw = _weighted(a_mps2, fs_hz, name)
    return float(np.sqrt(np.mean(aw * aw)))


def vdv(a_mps2: ArrayLike, fs_hz: float, name: str) -> float:
    """Vibration dose value (integral of a_w^4 dt)^(1/4) over the record, in m/s^1.75."""
    aw = _weighted(a_mps2, fs_hz, name)
    return float((np.sum(aw**4) / fs_hz) ** 0.25)


def mtvv(
    a_mps2: ArrayLike, fs_hz: float, name: str, integration_s: float = MTVV_INTEGRATION_S
) -> float:
    """Maximum transient vibration value in m/s^2: the largest running r.m.s. (linear method).

    a_w(t0) = [1/tau * integral over (t0 - tau, t0] of a_w^2 dt]^(1/2), tau = ``integration_s``
    (1 s per the standard), maximised over t0 within the record. The body is taken as at rest
    before the record, so windows that would reach before its start hold a subset of the first
    full window and can never exceed it; only full windows are evaluated. A record shorter than
    tau is refused.
    """
    aw = _weighted(a_mps2, fs_hz, name)
    n = round(integration_s * fs_hz)
    if n < 1 or n > aw.size:
        raise ValueError(
            f"need at least {integration_s:g} s of signal ({n} samples), got {aw.size}"
        )
    c = np.concatenate([[0.0], np.cumsum(aw * aw)])
    window = np.maximum(c[n:] - c[:-n], 0.0)
    return float(np.sqrt(window.max() / n))


def peak_abs(a_mps2: ArrayLike, fs_hz: float, name: str) -> float:
    """Largest absolute value of the frequency-weighted acceleration, in m/s^2."""
    return float(np.max(np.abs(_weighted(a_mps2, fs_hz, name))))
