"""The continuous wavelet transform shared by model features and energy targets.

PyWavelets' ``cwt`` with the complex Morlet ``cmorB-C`` is the reference definition:

    psi(t) = (pi·B)^(-1/2) · exp(-t²/B) · exp(i·2π·C·t),   B = 1.5, C = 1.0
    W(a, n) ≈ a^(-1/2) · Σ_k x[k] · conj(psi((k - n)/a))       (scale a in samples)

Its Fourier transform is ``Psi(u) = exp(-B·(u - 2πC)²/4)``, so a scale ``a`` answers
to ``f = C·fs/a`` Hz and a unit sinusoid there gives ``|W| = sqrt(a)/2`` (measured:
within 0.2 % from 0.5 to 17 Hz). Band power weights each scale by
``2·Δln(a)/(C_psi·a)`` with ``C_psi = ∫_0^∞ |Psi(u)|²/u du``; then a sinusoid of
amplitude A inside a band reads A²/2 and broadband noise reads its variance.
The derivation is in docs/energy.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np
import pywt

from hil.spectral.bands import BANDS_HZ, band_index

__all__ = ["CwtConfig", "band_power", "cwt", "signal_band_power", "wavelet_admissibility"]


@dataclass(frozen=True)
class CwtConfig:
    """The scale grid and wavelet; scales are ordered by ascending frequency.

    ``precision`` is PyWavelets' wavelet sampling (2**precision points over the support
    [-8, 8]). Its default of 12 is too coarse for our largest scale: at a = 1000 the
    kernel repeats values over ~4 samples, which aliases content near 128 Hz into the
    0.5 Hz scale at 85 % amplitude (measured). 16 keeps the kernel finer than a sample.
    """

    wavelet: str = "cmor1.5-1.0"
    sample_rate_hz: float = 500.0
    f_min_hz: float = 0.5
    f_max_hz: float = 20.0
    n_scales: int = 60
    spacing: str = "log"  # "log" (uniform in ln f) or "linear" (uniform in f)
    precision: int = 16

    def __post_init__(self) -> None:
        if not 0.0 < self.f_min_hz < self.f_max_hz <= self.sample_rate_hz / 2:
            raise ValueError(f"need 0 < f_min_hz < f_max_hz <= Nyquist, got {self}")
        if self.n_scales < 2:
            raise ValueError("n_scales must be at least 2")
        if self.spacing not in ("log", "linear"):
            raise ValueError(f"spacing must be 'log' or 'linear', got {self.spacing!r}")
        w = self.pywt_wavelet()
        support = w.upper_bound - w.lower_bound
        if support * float(self.scales().max()) >= 2**self.precision:
            raise ValueError(
                f"precision={self.precision} samples the wavelet coarser than one sample at "
                f"the largest scale; raise it"
            )

    # --- wavelet parameters -------------------------------------------------------------
    def pywt_wavelet(self) -> pywt.ContinuousWavelet:
        w = pywt.ContinuousWavelet(self.wavelet)
        if not w.complex_cwt or not self.wavelet.startswith("cmor"):
            raise ValueError(f"only complex Morlet wavelets are supported, got {self.wavelet!r}")
        return w

    @property
    def bandwidth_b(self) -> float:
        return float(self.pywt_wavelet().bandwidth_frequency)

    @property
    def center_c(self) -> float:
        return float(self.pywt_wavelet().center_frequency)

    # --- scale grid ---------------------------------------------------------------------
    def frequencies_hz(self) -> np.ndarray:
        """Centre frequency of each scale, ascending, f_min … f_max inclusive."""
        if self.spacing == "log":
            return np.geomspace(self.f_min_hz, self.f_max_hz, self.n_scales)
        return np.linspace(self.f_min_hz, self.f_max_hz, self.n_scales)

    def scales(self) -> np.ndarray:
        """PyWavelets scales (in samples) for :meth:`frequencies_hz`: ``a = C·fs/f``."""
        norm_freq = self.frequencies_hz() / self.sample_rate_hz
        return np.asarray(pywt.frequency2scale(self.pywt_wavelet(), norm_freq), dtype=float)

    def log_cell_widths(self) -> np.ndarray:
        """Δln(a) each scale stands for: from the geometric midpoints to its neighbours.

        The end cells extend as far beyond the end scales as the inner half-cell, so for
        log spacing every cell is ``ln(f_max/f_min)/(n_scales - 1)``.
        """
        lnf = np.log(self.frequencies_hz())
        mid = 0.5 * (lnf[1:] + lnf[:-1])
        edges = np.concatenate([[2 * lnf[0] - mid[0]], mid, [2 * lnf[-1] - mid[-1]]])
        return np.diff(edges)

    def band_of_scale(self) -> np.ndarray:
        """Band index (0…3) of each scale: the band that contains its centre frequency."""
        return band_index(self.frequencies_hz())

    def scale_weights(self) -> np.ndarray:
        """Per-scale weights w_s turning |W|² into power: ``2·Δln(a_s)/(C_psi·a_s)``."""
        c_psi = wavelet_admissibility(self.bandwidth_b, self.center_c)
        return 2.0 * self.log_cell_widths() / (c_psi * self.scales())

    def band_matrix(self) -> np.ndarray:
        """(4, n_scales) matrix M with band power = M @ |W|²."""
        m = np.zeros((len(BANDS_HZ), self.n_scales))
        bands = self.band_of_scale()
        weights = self.scale_weights()
        for s, b in enumerate(bands):
            if b >= 0:
                m[b, s] = weights[s]
        return m

    # --- time support -------------------------------------------------------------------
    def envelope_std_s(self, freq_hz: float) -> float:
        """Standard deviation of the wavelet's Gaussian envelope |psi| at ``freq_hz``."""
        return math.sqrt(self.bandwidth_b / 2.0) * self.center_c / freq_hz

    def coi_s(self, freq_hz: float) -> float:
        """Cone-of-influence half-width: |W|² of an edge step decays by e² over this time."""
        return math.sqrt(self.bandwidth_b) * self.center_c / freq_hz

    def coi_samples(self) -> int:
        """COI of the lowest scale in samples, rounded up: the edge strip to distrust."""
        return math.ceil(self.coi_s(self.f_min_hz) * self.sample_rate_hz)

    def reach_samples(self) -> int:
        """Samples on either side of a coefficient that :func:`cwt` reads: half the largest
        scale's sampled wavelet (PyWavelets cuts it to the support), and one for the
        difference it takes. A piece of a signal this much wider than the span wanted gives
        that span the coefficients of the whole (to FFT rounding)."""
        w = self.pywt_wavelet()
        return math.ceil((w.upper_bound - w.lower_bound) * float(self.scales().max()) / 2) + 2


@cache
def wavelet_admissibility(bandwidth_b: float, center_c: float) -> float:
    """``C_psi = ∫_0^∞ |Psi(u)|²/u du`` for cmorB-C, with ``|Psi(u)|² = exp(-B(u-2πC)²/2)``."""
    u0 = 2.0 * math.pi * center_c
    width = 1.0 / math.sqrt(bandwidth_b)  # std of |Psi|² in u

    def integrand(u: np.ndarray) -> np.ndarray:
        return np.exp(-bandwidth_b * (u - u0) ** 2 / 2.0) / u

    lo, hi = max(u0 - 12 * width, 1e-9), u0 + 12 * width
    # Gauss-Legendre on each side of the peak: the smooth integrand converges to machine
    # precision with a few dozen nodes (scipy.integrate.quad agrees to 1e-13), and the
    # daemon starts without importing SciPy (0.7 s of its start-up here).
    nodes, weights = np.polynomial.legendre.leggauss(48)
    value = 0.0
    for a, b in ((lo, u0), (u0, hi)):
        u = 0.5 * (b - a) * nodes + 0.5 * (b + a)
        value += 0.5 * (b - a) * float(np.sum(weights * integrand(u)))
    return value


def cwt(
    x: np.ndarray, config: CwtConfig = CwtConfig(), *, scale_slice: slice = slice(None)
) -> np.ndarray:
    """Complex CWT of ``x`` along its last axis.

    ``x`` of shape (N,) gives (n_scales, N); (C, N) gives (C, n_scales, N) — channels
    first, scales ascending in frequency. The record ends are zero-padded (PyWavelets'
    linear convolution), so trust only samples outside :meth:`CwtConfig.coi_samples`.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim not in (1, 2):
        raise ValueError(f"cwt expects (N,) or (C, N), got shape {x.shape}")
    scales = config.scales()[scale_slice]
    coefs, _ = pywt.cwt(
        x, scales, config.pywt_wavelet(), method="fft", axis=-1, precision=config.precision
    )
    return coefs if x.ndim == 1 else np.moveaxis(coefs, 0, 1)


def band_power(coefs: np.ndarray, config: CwtConfig = CwtConfig()) -> np.ndarray:
    """Instantaneous band power [signal units²] from CWT coefficients.

    (n_scales, N) -> (4, N); (C, n_scales, N) -> (C, 4, N). Its time average over a
    stationary stretch is the signal's mean power in the band.
    """
    if coefs.shape[-2] != config.n_scales:
        raise ValueError(f"coefs has {coefs.shape[-2]} scales, config {config.n_scales}")
    power = coefs.real**2 + coefs.imag**2
    return np.einsum("bs,...sn->...bn", config.band_matrix(), power)


def signal_band_power(
    x: np.ndarray, config: CwtConfig = CwtConfig(), *, scales_per_chunk: int = 16
) -> np.ndarray:
    """:func:`band_power` of :func:`cwt` of ``x``, computed a few scales at a time.

    Same result, but never holds the full complex CWT: memory stays at
    ``scales_per_chunk × C × N`` complex values (long drives are hours at 500 Hz).
    """
    x = np.asarray(x, dtype=np.float64)
    m = config.band_matrix()
    out = np.zeros((*x.shape[:-1], m.shape[0], x.shape[-1]))
    for start in range(0, config.n_scales, scales_per_chunk):
        sl = slice(start, min(start + scales_per_chunk, config.n_scales))
        if not m[:, sl].any():
            continue
        coefs = cwt(x, config, scale_slice=sl)
        power = coefs.real**2 + coefs.imag**2
        out += np.einsum("bs,...sn->...bn", m[:, sl], power)
    return out


def calibration_report(config: CwtConfig = CwtConfig(), seed: int = 0) -> str:
    """The numbers docs/energy.md quotes: scale grid, tone flatness, Parseval, speed.

    Run: ``.venv/bin/python -c "from hil.spectral.cwt import calibration_report as r;
    print(r())"``. Tones are unit sinusoids (power 0.5); "interior" means at least two
    wavelet bandwidths (2σ in ln f, σ = 1/(2πC·sqrt(B))) inside the band's edges.
    """
    k = config.coi_samples()
    c_psi = wavelet_admissibility(config.bandwidth_b, config.center_c)
    lines = [
        f"{config}",
        f"C_psi = {c_psi:.6f}",
        f"lowest-scale COI = {config.coi_s(config.f_min_hz):.3f} s = {k} samples; "
        f"envelope std there = {config.envelope_std_s(config.f_min_hz):.3f} s",
        "scale  f_Hz     a_samples  band",
    ]
    grid = zip(config.frequencies_hz(), config.scales(), config.band_of_scale(), strict=True)
    lines += [f"{s:5d}  {f:7.3f}  {a:9.2f}  {b}" for s, (f, a, b) in enumerate(grid)]
    lines += [_tone_report(config, b) for b in range(len(BANDS_HZ))]
    lines += _noise_report(config, seed)
    return "\n".join(lines)


def _tone_report(config: CwtConfig, band: int) -> str:
    k = config.coi_samples()
    t = np.arange(int(30 * config.sample_rate_hz)) / config.sample_rate_hz
    sigma_ln = 1.0 / (2 * math.pi * config.center_c * math.sqrt(config.bandwidth_b))
    lo, hi = BANDS_HZ[band]
    lo, hi = max(lo, config.f_min_hz), min(hi, config.f_max_hz)
    f_lo, f_hi = lo * math.exp(2 * sigma_ln), hi * math.exp(-2 * sigma_ln)
    freqs = np.geomspace(lo * 1.001, hi * 0.999, 25)
    tones = np.sin(2 * np.pi * freqs[:, None] * t)
    p = signal_band_power(tones, config)[..., k:-k].mean(axis=-1)  # (25, 4)
    level = 10 * np.log10(p[:, band] / 0.5)
    share = p[:, band] / p.sum(axis=1)
    text = (
        f"band {band} {lo:g}-{hi:g} Hz: level {level.min():+.2f}…{level.max():+.2f} dB, "
        f"peak at {freqs[level.argmax()]:.2f} Hz (share {share[level.argmax()]:.3f})"
    )
    inner = (freqs >= f_lo) & (freqs <= f_hi)
    if not inner.any():
        return text + f"; no interior ({math.log(hi / lo):.3f} < 4σ = {4 * sigma_ln:.3f} in ln f)"
    return text + (
        f"; interior {f_lo:.2f}-{f_hi:.2f} Hz: {level[inner].min():+.3f}…"
        f"{level[inner].max():+.3f} dB, share ≥ {share[inner].min():.3f}"
    )


def _noise_report(config: CwtConfig, seed: int) -> list[str]:
    import time

    fs, k = config.sample_rate_hz, config.coi_samples()
    n = int(120 * fs)
    rng = np.random.default_rng(seed)
    lines = []
    for lo, hi in ((config.f_min_hz, config.f_max_hz), (1.0, 15.0)):
        spec = np.fft.rfft(rng.standard_normal(n))
        f = np.fft.rfftfreq(n, 1 / fs)
        spec[(f < lo) | (f > hi)] = 0
        x = np.fft.irfft(spec, n)
        start = time.perf_counter()
        p = signal_band_power(x, config)
        elapsed = time.perf_counter() - start
        ratio = p[:, k:-k].mean(axis=1).sum() / x[k:-k].var()
        lines.append(
            f"noise {lo:g}-{hi:g} Hz: Σ band power / variance = {ratio:.4f} "
            f"({100 * (ratio - 1):+.1f} %); band power of 120 s took {elapsed:.2f} s"
        )
    start = time.perf_counter()
    cwt(x, config)
    elapsed = time.perf_counter() - start
    lines.append(f"cwt() of 120 s, {config.n_scales} scales: {elapsed:.2f} s")
    return lines
