"""Causal CWT features (hil.model.features): the reference transform, causality, units."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.model.features import (
    MODE_FEATURE_SCALE,
    FeatureConfig,
    feature_maps,
    from_model_space,
    heave_from_imu,
    input_band_energy,
    input_modes,
    power_columns,
    power_map,
    to_model_space,
    window_columns,
)
from hil.spectral.cwt import cwt, wavelet_admissibility
from hil.units import DEG_PER_RAD, GRAVITY_MPS2

FS = 500.0
CFG = FeatureConfig()
#: Effectively untruncated kernels: 5σ into the past and (up to 8 s) into the future.
WIDE = FeatureConfig(lookahead_s=8.0, support_sigmas=5.0, history_s=10.0)


def _unit_tone_power(config: FeatureConfig) -> np.ndarray:
    """w_s·|W|² of a unit sinusoid at scale s's own frequency: w_s·a_s/4 (docs/energy.md)."""
    return config.cwt.scale_weights() * config.cwt.scales() / 4.0


def _multitone(n: int, seed: int, freqs: tuple[float, ...] = (0.7, 1.3, 2.4, 4.1, 6.5, 9.8,
                                                                13.0, 17.5)) -> np.ndarray:
    """(2, n): tones with random amplitudes and phases, one set per channel."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    freqs = np.asarray(freqs)
    amps = rng.uniform(0.3, 2.0, (2, len(freqs)))
    phases = rng.uniform(0, 2 * np.pi, (2, len(freqs)))
    return np.einsum("cf,cfn->cn", amps,
                     np.sin(2 * np.pi * freqs[:, None] * t + phases[..., None]))


def test_untruncated_kernels_reproduce_the_pywt_reference():
    """Column n + d_s of power_map is scale_weights·|pywt CWT|² at n (offline definition).

    pywt differentiates its integrated wavelet, i.e. averages the kernel over one sample:
    |W| is low by sinc(f/fs) (measured 0.99983 at 5 Hz, 0.99811 at 17 Hz: the sinc to
    1e-5) and the kernel is off by a scale-dependent fraction of a sample (measured
    -0.24…+0.35), which a pointwise comparison sees wherever |W|² moves fast. So the
    reference is divided by sinc², and the tones are a factor 2.5-3 apart (one per band),
    so that no scale sees a fast beat.
    """
    n = int(40 * FS)
    x = _multitone(n, seed=0, freqs=(0.8, 2.2, 5.5, 16.0))
    p = power_map(x, WIDE)
    f = WIDE.cwt.frequencies_hz()
    raw = WIDE.cwt.scale_weights()[:, None] * np.abs(cwt(x, WIDE.cwt)) ** 2  # (2, S, N)
    d = WIDE.delays_samples
    # d_s is the kernel's future half: 5σ, capped at 8 s for the 0.5-0.55 Hz scales.
    assert d.max() == 4000 and d.min() == math.ceil(5 * WIDE.cwt.envelope_std_s(20.0) * FS)
    # Interior: > 8.7 s (the longest kernel) from the start, > 16 s (pywt's kernel) from
    # both ends of the record.
    ns = np.arange(int(16.5 * FS), int(23.5 * FS), 7)
    got = np.stack([p[:, s, ns + d[s]] for s in range(WIDE.n_scales)], axis=1)
    for ref, tol in ((raw / np.sinc(f / FS)[:, None] ** 2, 1e-3), (raw, 5e-3)):
        want = ref[:, :, ns]
        err = np.abs(got - want).max(axis=(1, 2)) / want.max(axis=(1, 2))
        # measured: 5.7e-4 with the sinc² correction, 2.4e-3 without (16 Hz tone)
        assert err.max() < tol, err


def _wild_after(x: np.ndarray, t: int, seed: int) -> np.ndarray:
    y = x.copy()
    y[:, t + 1 :] = 100.0 * np.random.default_rng(seed).standard_normal(y[:, t + 1 :].shape)
    return y


def test_feature_maps_at_t_ignore_every_sample_after_t():
    """The issue's requirement: changing samples after t never changes the prediction at t."""
    rng = np.random.default_rng(1)
    n = 4000
    x = rng.standard_normal((3, n)) + _multitone(n, seed=2)[[0, 1, 0]]
    p = power_map(x, CFG)
    ts = np.array([CFG.history_samples, 1500, 2222, 3001])
    z, e = feature_maps(p, ts, CFG)
    for i, t in enumerate(ts):
        y = _wild_after(x, int(t), seed=10 + i)
        q = power_map(y, CFG)
        # The future really is different (so a leak would show) ...
        assert q[:, :, t + 1 :].mean() > 100 * p[:, :, t + 1 :].mean()
        z2, e2 = feature_maps(q, t[None], CFG)
        # ... yet the map at t agrees to FFT-convolution rounding (float32 output).
        np.testing.assert_allclose(z2[0], z[i], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(e2[0], e[i], rtol=1e-6)
        np.testing.assert_allclose(q[:, :, : t + 1], p[:, :, : t + 1], rtol=1e-5,
                                   atol=1e-6 * p.max())


def test_power_columns_are_the_last_columns_of_power_map():
    """The daemon's incremental path equals the offline path, column by column."""
    rng = np.random.default_rng(3)
    n = 3000
    x = 2.0 * rng.standard_normal((3, n)) + _multitone(n, seed=4)[[0, 1, 1]]
    p = power_map(x, CFG)
    longest = max(len(k) for k, _ in CFG.kernels)
    for t in (longest - 1, 1000, 1777, n - 1):
        now = power_columns(x[:, : t + 1], 1, CFG)[:, :, 0]
        assert now.shape == (3, CFG.n_scales)
        np.testing.assert_allclose(now, p[:, :, t], rtol=1e-5, atol=1e-12 * p.max())
        # Only the most recent `longest` samples matter.
        np.testing.assert_allclose(power_columns(x[:, t + 1 - longest : t + 1], 1, CFG)[:, :, 0],
                                   now, rtol=1e-12, atol=0)
    # Several columns at once are those columns.
    np.testing.assert_allclose(power_columns(x[:, : 1778], 7, CFG), p[:, :, 1771:1778],
                               rtol=1e-5, atol=1e-12 * p.max())


def test_history_samples_is_exactly_the_support_of_the_newest_map():
    h = CFG.history_samples
    past = max(len(k) - 1 - f for k, f in CFG.kernels)
    assert past == round(CFG.history_s * FS) == 500  # 0.5 Hz: 3σ = 2.6 s, capped at 1 s
    assert h == (CFG.n_columns - 1) * CFG.column_step + 20 + past + 1 == 676
    rng = np.random.default_rng(5)
    n, t = 2000, 1500
    x = rng.standard_normal((3, n))
    p = power_map(x, CFG)
    z, e = feature_maps(p, np.array([t]), CFG)
    # Anything before the h samples ending at t is irrelevant ...
    y = x.copy()
    y[:, : t - h + 1] = 50.0 * rng.standard_normal((3, t - h + 1))
    z2, e2 = feature_maps(power_map(y, CFG), np.array([t]), CFG)
    np.testing.assert_allclose(z2, z, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(e2, e, rtol=1e-6)
    # ... but the oldest of them is used: by the oldest column's 0.5 Hz kernel.
    oldest = t - (CFG.n_columns - 1) * CFG.column_step
    y = x.copy()
    y[:, t - h + 1] += 1e3
    q = power_map(y, CFG)
    assert (q[:, 0, oldest] > 10 * p[:, 0, oldest]).all()
    z3, _ = feature_maps(q, np.array([t]), CFG)
    assert np.abs(z3[0, :, 0, 0] - z[0, :, 0, 0]).min() > 0.1


def test_default_delay_is_the_lookahead_for_every_scale():
    assert CFG.delays_samples.tolist() == [round(CFG.lookahead_s * FS)] * CFG.n_scales == [20] * 60
    for (kernel, future), f in zip(CFG.kernels, CFG.cwt.frequencies_hz(), strict=True):
        sigma = CFG.cwt.envelope_std_s(f) * FS
        past = min(math.ceil(3 * sigma), 500)
        assert len(kernel) == past + future + 1


@pytest.mark.parametrize("bias", [1.0, 9.81])
def test_constant_input_gives_no_power(bias):
    """Gravity residue or gyro bias: the DC-removed truncated kernels give ~0 at every scale."""
    n = 2000
    x = np.full((3, n), bias)
    p = power_map(x, CFG)[:, :, CFG.history_samples :]
    ref = _unit_tone_power(CFG)  # ~0.094 per scale
    assert (p / ref[None, :, None]).max() < 1e-10
    assert (power_columns(x, 1, CFG)[:, :, 0] / ref).max() < 1e-10
    # Meaningful: without the DC removal the truncated low-scale kernels would see it.
    a, b, c = CFG.cwt.scales()[0], CFG.cwt.bandwidth_b, CFG.cwt.center_c
    kernel, future = CFG.kernels[0]
    u = np.arange(-(len(kernel) - 1 - future), future + 1) / a
    raw = (math.pi * b) ** -0.5 * np.exp(-(u**2) / b) * np.exp(2j * math.pi * c * u)
    raw_power = CFG.cwt.scale_weights()[0] * abs(bias * raw.sum() / math.sqrt(a)) ** 2
    assert raw_power > 1e-3 * ref[0]
    assert abs(kernel.sum()) < 1e-12 * np.abs(kernel).sum()


def test_unit_tone_power_level():
    """The reference level used above: a unit tone reads Δ/(2·C_psi) at its own scale."""
    c_psi = wavelet_admissibility(CFG.cwt.bandwidth_b, CFG.cwt.center_c)
    np.testing.assert_allclose(_unit_tone_power(CFG), math.log(40) / 59 / (2 * c_psi),
                               rtol=1e-12)


def _peak_offset(freq_hz: float, config: FeatureConfig) -> int:
    """Scale of peak mean power minus the scale nearest ``freq_hz``, for a unit tone."""
    t = np.arange(config.history_samples + 3000) / FS
    x = np.sin(2 * np.pi * freq_hz * t)[None]
    p = power_map(x, config)[0, :, config.history_samples :].mean(axis=-1)  # (S,)
    nearest = int(np.argmin(np.abs(np.log(config.cwt.frequencies_hz() / freq_hz))))
    return int(p.argmax()) - nearest


@pytest.mark.parametrize("freq_hz", [1.5, 2.5, 5.0, 11.0, 17.0])
def test_tone_peaks_at_its_own_scale(freq_hz):
    assert abs(_peak_offset(freq_hz, CFG)) <= 1


def test_one_second_history_blurs_the_lowest_scales():
    """Below ~1.5 Hz the 1 s history cap (< 3σ there) leaves too little envelope: a 1 Hz
    tone peaks 2 scales (13 %) high and 0.6 Hz 7 scales high (measured). With 3 s of
    history the peaks return to their own scale. Documents the cost of history_s = 1."""
    assert _peak_offset(1.0, CFG) == 2
    assert _peak_offset(0.6, CFG) >= 5
    longer = FeatureConfig(history_s=3.0)
    for f in (0.6, 1.0):
        assert abs(_peak_offset(f, longer)) <= 1


def test_heave_from_imu_in_pieces_equals_it_whole():
    from hil.model.features import gravity_window_samples

    z = GRAVITY_MPS2 + np.random.default_rng(7).normal(size=2600)
    whole = heave_from_imu(z, CFG)
    keep = gravity_window_samples(CFG)
    for cut in (1, 400, 1000, 2500):
        part = heave_from_imu(z[cut:], CFG, past_z_mps2=z[max(cut - keep, 0):cut])
        np.testing.assert_allclose(part, whole[cut:], rtol=0, atol=1e-12)


def test_heave_from_imu_removes_gravity_and_bias_causally():
    n_win = round(CFG.gravity_window_s * FS)
    n = 3 * n_win
    z = np.full(n, GRAVITY_MPS2 + 0.3)
    assert np.abs(heave_from_imu(z, CFG)[n_win:]).max() < 1e-9
    # A bias that appears at sample k is gone one gravity window later, never earlier.
    k = 1200
    z = np.full(n, GRAVITY_MPS2)
    z[k:] += 0.3
    h = heave_from_imu(z, CFG)
    assert np.abs(h[:k]).max() < 1e-12
    assert h[k] == pytest.approx(0.3 * (1 - 1 / n_win), rel=1e-9)
    assert np.abs(h[k + n_win :]).max() < 1e-9


def test_heave_from_imu_passes_a_5hz_tone():
    n = int(8 * FS)
    t = np.arange(n) / FS
    tone = 1.5 * np.sin(2 * np.pi * 5.0 * t + 0.4)
    h = heave_from_imu(GRAVITY_MPS2 + 0.3 + tone, CFG)
    after = slice(round(CFG.gravity_window_s * FS), None)
    amp = np.sqrt(2 * np.mean(h[after] ** 2))
    assert amp == pytest.approx(1.5, rel=0.02)
    assert np.abs(h[after] - tone[after]).max() < 0.02 * 1.5


def test_input_modes_units_and_axes():
    n = 1200
    rng = np.random.default_rng(6)
    accel = rng.normal(0.0, 0.1, (n, 3))
    accel[:, 2] += GRAVITY_MPS2
    rate = rng.normal(0.0, 0.05, (n, 3))  # rad/s; ISO 8855: x roll, y pitch, z yaw
    modes = input_modes(accel, rate, CFG)
    assert modes.shape == (3, n)
    np.testing.assert_allclose(modes[0], heave_from_imu(accel[:, 2], CFG), rtol=0, atol=0)
    np.testing.assert_allclose(modes[1], rate[:, 1] * 180.0 / math.pi, rtol=1e-12)
    np.testing.assert_allclose(modes[2], rate[:, 0] * 180.0 / math.pi, rtol=1e-12)
    assert MODE_FEATURE_SCALE.tolist() == [1.0, DEG_PER_RAD, DEG_PER_RAD]
    assert abs(DEG_PER_RAD - 57.29578) < 1e-5


def test_model_space_round_trip_and_units():
    rng = np.random.default_rng(7)
    e = rng.uniform(0, 1, (5, 3, 4)) * np.array([4.0, 1e-3, 1e-3])[:, None]  # SI units²
    y = to_model_space(e)
    assert y.shape == (5, 3, 4)
    np.testing.assert_allclose(from_model_space(y), e, rtol=1e-10, atol=1e-15)
    # Pitch/roll are deg²/s² in model space; heave stays m²/s⁴.
    np.testing.assert_allclose(y[:, 0], np.log1p(e[:, 0]), rtol=1e-12)
    np.testing.assert_allclose(y[:, 1:], np.log1p(e[:, 1:] * DEG_PER_RAD**2), rtol=1e-12)
    # Negative energies (rounding) clip to zero in both directions.
    assert to_model_space(np.full((3, 4), -1e-9)).max() == 0.0
    assert from_model_space(np.full((3, 4), -0.5)).max() == 0.0


def test_window_columns_end_at_t_oldest_first():
    cols = window_columns(np.array([700, 900]), CFG)
    assert cols.shape == (2, 32)
    assert cols[0, -1] == 700 and cols[1, -1] == 900
    assert (np.diff(cols, axis=1) == CFG.column_step).all()
    assert cols[0, 0] == 700 - 31 * 5


def test_feature_maps_zscore_and_energy():
    rng = np.random.default_rng(8)
    n = 3000
    x = rng.standard_normal((3, n)) * np.array([1.0, 3.0, 0.3])[:, None]
    p = power_map(x, CFG)
    ts = np.array([800, 1900, 2999])
    z, e = feature_maps(p, ts, CFG)
    assert z.shape == (3, 3, 60, 32) and z.dtype == np.float32
    assert e.shape == (3, 3) and e.dtype == np.float32
    np.testing.assert_allclose(z.mean(axis=(2, 3)), 0.0, atol=1e-5)
    np.testing.assert_allclose(z.std(axis=(2, 3)), 1.0, rtol=1e-4)
    for i, t in enumerate(ts):
        cols = t - 5 * np.arange(31, -1, -1)
        logp = np.log1p(p[:, :, cols].astype(np.float64))  # (C, S, T)
        np.testing.assert_allclose(e[i], logp.mean(axis=(1, 2)), rtol=1e-5)
        want = (logp - logp.mean(axis=(1, 2), keepdims=True)) / logp.std(axis=(1, 2),
                                                                        keepdims=True)
        np.testing.assert_allclose(z[i], want, rtol=1e-4, atol=1e-4)


def test_input_band_energy_by_hand():
    rng = np.random.default_rng(9)
    n = 1500
    p = rng.uniform(0.0, 2.0, (3, CFG.n_scales, n))
    t = 1234
    got = input_band_energy(p, np.array([t]), CFG)
    assert got.shape == (1, 3, 4) and got.dtype == np.float32
    bands = CFG.cwt.band_of_scale()
    cols = [t - 5 * k for k in range(32)]
    for c in range(3):
        for b in range(4):
            total = sum(p[c, s, col] for s in range(CFG.n_scales) if bands[s] == b
                        for col in cols) / len(cols)
            assert got[0, c, b] == pytest.approx(math.log1p(total), rel=1e-6)


# ------------------------------------------------ the paper's buffer-and-crop (non-causal)
BUFFERED = FeatureConfig(right_buffer_s=0.5)
#: The causal config with the buffered one's kernels: the same future reach, as a delay.
SAME_KERNELS = FeatureConfig(lookahead_s=0.5)


def test_the_buffered_map_is_the_causal_one_computed_a_buffer_later_and_cropped():
    """Column n of the buffered map is centred at n; the causal map with the same kernels
    holds that very column d_s samples later (when its support has ended): the map at t
    is what a causal transform gives at t + d_s <= t + buffer, cropped to end at t."""
    for (k1, f1), (k2, f2) in zip(BUFFERED.kernels, SAME_KERNELS.kernels, strict=True):
        assert f1 == f2 <= BUFFERED.future_samples == 250 and np.array_equal(k1, k2)
    x = _multitone(4000, seed=3)
    buffered, causal = power_map(x, BUFFERED), power_map(x, SAME_KERNELS)
    n = x.shape[1]
    for s, (_, d) in enumerate(BUFFERED.kernels):
        assert np.array_equal(buffered[:, s, : n - d], causal[:, s, d:]), s
    assert BUFFERED.delays_samples.tolist() == [0] * BUFFERED.n_scales
    assert BUFFERED.history_samples == SAME_KERNELS.history_samples - 250


def test_the_buffered_map_at_t_reads_data_up_to_t_plus_the_buffer_and_no_further():
    rng = np.random.default_rng(5)
    x = rng.standard_normal((3, 3000))
    t = 2000
    ts = np.array([t])
    base, _ = feature_maps(power_map(x, BUFFERED), ts, BUFFERED)
    later = x.copy()
    later[:, t + BUFFERED.future_samples + 1:] += 5.0  # past the buffer: nothing changes
    assert np.array_equal(feature_maps(power_map(later, BUFFERED), ts, BUFFERED)[0], base)
    inside = x.copy()
    inside[:, t + BUFFERED.future_samples] += 5.0  # the buffer's last sample: it does
    assert not np.allclose(feature_maps(power_map(inside, BUFFERED), ts, BUFFERED)[0], base)
    assert not BUFFERED.causal and FeatureConfig().causal
    assert "non-causal 0.5 s right-hand buffer" in BUFFERED.non_causal_reason()
    assert BUFFERED.causal_twin() == FeatureConfig() == FeatureConfig().with_buffer(0.0)


def test_a_zero_buffer_is_todays_features_exactly():
    import dataclasses
    import hashlib
    import json

    from hil.model.data import feature_cache_key

    today = FeatureConfig()
    assert FeatureConfig(right_buffer_s=0.0) == today and today.future_samples == 0
    # A card written before the buffer existed reads as the same config.
    old = {k: v for k, v in today.as_dict().items() if k != "right_buffer_s"}
    assert FeatureConfig.from_dict(old) == today
    x = _multitone(3000, seed=1)
    assert np.array_equal(power_map(x, FeatureConfig.from_dict(old)), power_map(x, today))
    # ... and keeps its feature cache: the key has no buffer field at 0.
    fields = {k: v for k, v in dataclasses.asdict(today).items()
              if k in ("cwt", "lookahead_s", "support_sigmas", "history_s", "gravity_window_s")}
    old_key = hashlib.sha256(json.dumps(fields, sort_keys=True, default=str).encode()
                             ).hexdigest()[:12]
    assert feature_cache_key(today) == old_key != feature_cache_key(BUFFERED)
    with pytest.raises(ValueError, match="right_buffer_s"):
        FeatureConfig(right_buffer_s=-0.1)
