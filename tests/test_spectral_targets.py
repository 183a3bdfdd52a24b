"""The target energy matrix E[m, b](t), the past baseline, validity and dB helpers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hil.canbus.bus_facts import BANDS, DB_MAX, DB_MIN, PREDICTION_MESSAGES, band_signal
from hil.spectral import (
    CwtConfig,
    current_band_power,
    db_to_energy,
    energy_to_db,
    future_band_energy,
    past_band_energy,
    saturates_dbc,
)

FS = 500.0
H = 250  # 0.5 s horizon
W = 70  # 0.14 s baseline window
K = CwtConfig().coi_samples()  # 1225
N = int(10 * FS)
T = np.arange(N) / FS
ROOT = Path(__file__).resolve().parent.parent


def _modes(heave=None, pitch=None, roll=None) -> np.ndarray:
    zero = np.zeros(N)
    return np.stack([zero if s is None else s for s in (heave, pitch, roll)])


def _tone(freq_hz: float, amp: float = 1.0) -> np.ndarray:
    return amp * np.sin(2 * np.pi * freq_hz * T)


def test_shapes_dtypes_and_window_metadata():
    target = future_band_energy(_modes(_tone(5.0)))
    assert target.energy.shape == (N, 3, 4) and target.energy.dtype == np.float32
    assert target.valid.shape == (N,) and target.valid.dtype == bool
    assert (target.window_start, target.window_samples) == (1, H)
    past = past_band_energy(_modes(_tone(5.0)))
    assert (past.window_start, past.window_samples) == (1 - W, W)
    assert target.db().dtype == np.float32


def test_valid_mask_rule_at_both_ends():
    """Valid iff the whole window lies in [K, N-1-K]; NaN where it leaves the record."""
    future = future_band_energy(_modes(_tone(5.0)))
    idx = np.flatnonzero(future.valid)
    assert (idx[0], idx[-1]) == (K - 1, N - 1 - K - H)
    assert idx.size == idx[-1] - idx[0] + 1
    nan_rows = np.isnan(future.energy).any(axis=(1, 2))
    assert np.array_equal(nan_rows, np.arange(N) > N - 1 - H)
    past = past_band_energy(_modes(_tone(5.0)))
    idx = np.flatnonzero(past.valid)
    assert (idx[0], idx[-1]) == (K + W - 1, N - 1 - K)
    assert np.array_equal(np.isnan(past.energy).any(axis=(1, 2)), np.arange(N) < W - 1)
    now = current_band_power(_modes(_tone(5.0)))
    assert np.flatnonzero(now.valid)[[0, -1]].tolist() == [K, N - 1 - K]
    assert not np.isnan(now.energy).any()


def test_future_is_mean_of_next_samples_of_instantaneous_power():
    rng = np.random.default_rng(7)
    modes = rng.standard_normal((3, N)) * np.array([[2.0], [0.1], [0.05]])
    now = current_band_power(modes).energy.astype(np.float64)
    future = future_band_energy(modes).energy
    past = past_band_energy(modes).energy
    for i in (K, 2000, N - 1 - K - H):
        assert np.allclose(future[i], now[i + 1 : i + 1 + H].mean(axis=0), rtol=1e-5)
        assert np.allclose(past[i], now[i - W + 1 : i + 1].mean(axis=0), rtol=1e-5)


def test_stationary_tone_energy_is_mean_power_and_horizon_independent():
    target = future_band_energy(_modes(heave=_tone(5.0, amp=2.0)))
    e = target.energy[target.valid]
    assert np.allclose(e[:, 0, 1], 2.0**2 / 2, rtol=0.02)
    short = future_band_energy(_modes(heave=_tone(5.0, amp=2.0)), horizon_s=0.2)
    both = target.valid & short.valid
    assert np.allclose(short.energy[both, 0, 1], target.energy[both, 0, 1], rtol=1e-3)


def test_zero_db_is_one_mps2_rms_heave():
    target = future_band_energy(_modes(heave=_tone(1.2, amp=math.sqrt(2.0))))
    db = target.db()[target.valid, 0, 0]
    assert np.abs(db).max() < 0.2


def test_modes_do_not_leak_into_each_other():
    heave, pitch = _tone(5.0, 3.0), _tone(12.0, 0.2)
    alone = future_band_energy(_modes(heave=heave))
    assert np.all(alone.energy[:, 1:][alone.valid] == 0.0)
    mixed = future_band_energy(_modes(heave=heave, pitch=pitch, roll=_tone(1.0, 0.05)))
    assert np.array_equal(mixed.energy[:, 0], alone.energy[:, 0], equal_nan=True)
    pitch_only = future_band_energy(_modes(pitch=pitch))
    assert np.array_equal(mixed.energy[:, 1], pitch_only.energy[:, 1], equal_nan=True)


def test_sensor_bias_changes_nothing():
    rng = np.random.default_rng(1)
    modes = rng.standard_normal((3, N))
    biased = modes + np.array([[0.5], [0.02], [-0.01]])
    a, b = future_band_energy(modes), future_band_energy(biased)
    assert np.allclose(a.energy, b.energy, rtol=1e-6, equal_nan=True)


def test_burst_future_target_leads_past_baseline():
    """5 Hz burst at 5.0-5.3 s: the future target is high 0.2 s ahead, the baseline is not.

    (The seed's 2.0 s burst, moved 3 s later to sit outside the 2.45 s COI strip.)
    """
    x = np.where((T >= 5.0) & (T < 5.3), np.sin(2 * np.pi * 5.0 * (T - 5.0)), 0.0)
    future = future_band_energy(_modes(heave=x))
    past = past_band_energy(_modes(heave=x))
    f, p = future.energy[:, 0, 1], past.energy[:, 0, 1]
    f_max, p_max = np.nanmax(f), np.nanmax(p)
    i = {t: int(t * FS) for t in (4.0, 4.8)}
    assert future.valid[i[4.0]] and future.valid[i[4.8]] and past.valid[i[4.8]]
    assert f[i[4.8]] > 0.5 * f_max
    assert f[i[4.0]] < 0.01 * f_max
    assert p[i[4.8]] < 0.1 * p_max
    rise_future = np.flatnonzero(f >= 0.5 * f_max)[0] / FS
    rise_past = np.flatnonzero(p >= 0.5 * p_max)[0] / FS
    assert rise_past > 5.0  # the baseline only rises once the burst has started
    assert rise_past - rise_future > 0.3  # the lead a predictor can at best achieve
    assert np.nanargmax(p) / FS > 5.0


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="modes"):
        future_band_energy(np.zeros((2, N)))
    with pytest.raises(ValueError, match="whole number"):
        future_band_energy(_modes(), horizon_s=0.5013)
    with pytest.raises(ValueError, match="disagrees"):
        future_band_energy(_modes(), sample_rate_hz=400.0, config=CwtConfig())
    with pytest.raises(ValueError, match="NaN"):
        future_band_energy(_modes(heave=np.full(N, np.nan)))


def test_energy_to_db_floor_and_inverse():
    e = np.array([0.0, 1e-12, 1e-10, 1e-5, 1.0, 100.0, np.nan])
    db = energy_to_db(e)
    assert np.allclose(db[:-1], [-100, -100, -100, -50, 0, 20]) and np.isnan(db[-1])
    assert energy_to_db(np.float32(2.0)).dtype == np.float32
    assert energy_to_db(np.array([-1.0]))[0] == -100.0
    assert np.allclose(db_to_energy(np.array([-100.0, -50.0, 0.0, 20.0])), [1e-10, 1e-5, 1, 100])
    assert db_to_energy(-300.0) == pytest.approx(1e-10)
    x = np.geomspace(1e-9, 1e10, 20)
    assert np.allclose(db_to_energy(energy_to_db(x)), x, rtol=1e-12)


def test_saturation_helper_matches_bus_range():
    db = np.array([-300.0, DB_MIN, -99.95, 0.0, 104.65, DB_MAX, 300.0, np.nan])
    assert saturates_dbc(db).tolist() == [True, True, False, False, False, True, True, False]
    assert saturates_dbc(energy_to_db(0.0))
    assert not saturates_dbc(energy_to_db(1e10))  # 100 dB still fits
    assert saturates_dbc(energy_to_db(1e11))


def test_signal_names_are_the_dbc_ones():
    dbc = (ROOT / "dbc/pigcnn_bus.dbc").read_text()
    names = [band_signal(m, b) for m in PREDICTION_MESSAGES for b in range(len(BANDS))]
    assert names[0] == "Heave_0_3Hz_dB" and names[-1] == "Roll_15_20Hz_dB"
    for name in names:
        assert f" SG_ {name} :" in dbc, name
