"""CWT scale grid and band-power normalisation (docs/energy.md quotes these numbers)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.spectral import BANDS_HZ, CwtConfig, band_power, cwt, signal_band_power
from hil.spectral.cwt import wavelet_admissibility

FS = 500.0
CFG = CwtConfig()
K = CFG.coi_samples()
T = np.arange(int(12 * FS)) / FS  # 12 s: a 7 s trusted stretch between the 2.45 s COI strips
#: Std of a scale's |Psi|² response in ln f: 1/(2πC·sqrt(B)) ≈ 0.130.
SIGMA_LN = 1.0 / (2 * math.pi * CFG.center_c * math.sqrt(CFG.bandwidth_b))


def _mean_band_power(x: np.ndarray, config: CwtConfig = CFG) -> np.ndarray:
    """Time-averaged band power over the trusted stretch: (4,) or (C, 4)."""
    k = config.coi_samples()
    return signal_band_power(x, config)[..., k:-k].mean(axis=-1)


def _interior_freqs(band: int, n: int = 6) -> np.ndarray:
    """Tones at least 2σ (in ln f) inside the band edges and above f_min."""
    lo, hi = BANDS_HZ[band]
    lo = max(lo, CFG.f_min_hz)
    return np.geomspace(lo * math.exp(2 * SIGMA_LN), hi * math.exp(-2 * SIGMA_LN), n)


def test_scale_grid_is_log_spaced_and_banded():
    f = CFG.frequencies_hz()
    assert f.shape == (60,)
    assert f[0] == pytest.approx(0.5) and f[-1] == pytest.approx(20.0)
    assert np.allclose(np.diff(np.log(f)), math.log(40) / 59)
    # cmor1.5-1.0 has centre frequency C = 1, so a = C·fs/f.
    assert np.allclose(CFG.scales(), FS / f)
    bands = CFG.band_of_scale()
    assert (np.diff(bands) >= 0).all() and set(bands) == {0, 1, 2, 3}
    for freq, b in zip(f, bands, strict=True):
        lo, hi = BANDS_HZ[b]
        assert lo <= freq <= hi
    assert np.bincount(bands).tolist() == [29, 16, 10, 5]
    assert CFG.coi_samples() == 1225  # sqrt(1.5)/0.5 Hz = 2.449 s


def test_config_rejects_nonsense():
    with pytest.raises(ValueError):
        CwtConfig(f_min_hz=30.0)
    with pytest.raises(ValueError):
        CwtConfig(f_max_hz=300.0)
    with pytest.raises(ValueError):
        CwtConfig(spacing="mel")
    with pytest.raises(ValueError, match="precision"):
        CwtConfig(precision=12)  # pywt's default: too coarse for the 0.5 Hz scale
    with pytest.raises(ValueError):
        CwtConfig(wavelet="mexh")


def test_admissibility_constant_matches_gaussian_expansion():
    # ∫ exp(-B(u-u0)²/2)/u du ≈ sqrt(2π/B)/u0 · (1 + 1/(B u0²) + 3/(B u0²)²)
    b, u0 = 1.5, 2 * math.pi
    approx = math.sqrt(2 * math.pi / b) / u0 * (1 + 1 / (b * u0**2) + 3 / (b * u0**2) ** 2)
    assert wavelet_admissibility(1.5, 1.0) == pytest.approx(approx, rel=1e-4)


@pytest.mark.parametrize("freq_hz", [0.7, 2.0, 5.0, 12.0, 18.0])
def test_pywt_gives_half_sqrt_scale_for_unit_tone(freq_hz):
    """The measured PyWavelets normalisation the weights are derived from: |W| = sqrt(a)·A/2."""
    a = FS / freq_hz
    config = CwtConfig(f_min_hz=freq_hz * 0.9, f_max_hz=freq_hz, n_scales=2)
    w = cwt(np.sin(2 * np.pi * freq_hz * T), config)[1]
    mid = len(T) // 2
    mag = np.abs(w[mid - 500 : mid + 500])  # 5 s from either end: no edge effect
    assert mag.mean() == pytest.approx(math.sqrt(a) / 2, rel=3e-3)
    assert mag.std() / mag.mean() < 1e-3  # analytic wavelet: a flat envelope, no 2f ripple


def test_precision_16_stops_kernel_aliasing():
    """With pywt's default precision the 0.5 Hz kernel repeats values, aliasing ~128 Hz."""
    x = np.sin(2 * np.pi * 127.5 * T)
    a = CFG.scales()[0]
    w = cwt(x, CFG, scale_slice=slice(0, 1))[0]
    assert np.abs(w[K:-K]).mean() < 0.01 * math.sqrt(a) / 2


@pytest.mark.parametrize("band", [0, 1, 2])
def test_tone_in_band_interior_reads_its_mean_power(band):
    freqs = _interior_freqs(band)
    amps = np.linspace(0.5, 3.0, len(freqs))
    x = amps[:, None] * np.sin(2 * np.pi * freqs[:, None] * T + 0.3)
    p = _mean_band_power(x)  # (tones, 4)
    level_db = 10 * np.log10(p[:, band] / (amps**2 / 2))
    assert np.abs(level_db).max() < 0.5, level_db
    share = p[:, band] / p.sum(axis=1)
    assert share.min() > 0.9, share


def test_top_band_is_narrower_than_the_wavelet():
    """15-20 Hz spans only 2.2σ in ln f: a mid-band tone reads about -1.2 dB (docs)."""
    x = np.sin(2 * np.pi * 17.5 * T)
    p = _mean_band_power(x)
    level_db = 10 * np.log10(p[3] / 0.5)
    assert -1.5 < level_db < -0.9
    assert p[3] / p.sum() > 0.85


def test_band_edge_tone_splits_between_neighbours():
    x = np.sin(2 * np.pi * 8.0 * T)
    p = _mean_band_power(x)
    assert p[1] / p.sum() == pytest.approx(0.5, abs=0.05)
    assert p[1:3].sum() == pytest.approx(0.5, rel=0.02)  # nothing lost between bands


def test_out_of_band_tones_are_rejected():
    x = np.stack([np.sin(2 * np.pi * 40.0 * T), np.sin(2 * np.pi * 0.15 * T)])
    p = _mean_band_power(x)
    assert p.sum(axis=1).max() < 1e-3 * 0.5, p


def test_offset_only_shows_inside_the_cone_of_influence():
    """A sensor bias is a step at the zero-padded ends; it fades by > e² at the COI."""
    x = np.full(int(30 * FS), 9.81)
    p0 = signal_band_power(x)[0]
    assert p0[K] < math.exp(-2) * p0[0]
    assert p0[len(x) // 2] < 1e-10 * 9.81**2


def _band_limited_noise(lo_hz: float, hi_hz: float, seconds: float, seed: int) -> np.ndarray:
    n = int(seconds * FS)
    spec = np.fft.rfft(np.random.default_rng(seed).standard_normal(n))
    f = np.fft.rfftfreq(n, 1 / FS)
    spec[(f < lo_hz) | (f > hi_hz)] = 0
    return np.fft.irfft(spec, n)


@pytest.mark.parametrize(("lo_hz", "hi_hz", "tol"), [(0.5, 20.0, 0.10), (1.0, 15.0, 0.03)])
def test_parseval_band_limited_noise(lo_hz, hi_hz, tol):
    """Σ band power = variance; the f_max edge loses ~5 % (half a wavelet bandwidth)."""
    x = 2.0 * _band_limited_noise(lo_hz, hi_hz, 40.0, seed=3)
    p = signal_band_power(x)[:, K:-K].mean(axis=-1)
    assert p.sum() / x[K:-K].var() == pytest.approx(1.0, abs=tol)


def test_band_power_agrees_with_chunked_path_and_shapes():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((2, 3000))
    coefs = cwt(x)
    assert coefs.shape == (2, 60, 3000) and np.iscomplexobj(coefs)
    full = band_power(coefs)
    assert full.shape == (2, 4, 3000)
    assert np.allclose(signal_band_power(x, scales_per_chunk=7), full, rtol=1e-10, atol=0)
    one = band_power(cwt(x[0]))
    assert one.shape == (4, 3000) and np.allclose(one, full[0])
    with pytest.raises(ValueError):
        band_power(coefs[:, :10])


def test_linear_spacing_keeps_the_calibration():
    config = CwtConfig(spacing="linear", n_scales=80)
    p = _mean_band_power(np.sin(2 * np.pi * 5.0 * T), config)
    assert 10 * np.log10(p[1] / 0.5) == pytest.approx(0.0, abs=0.3)
