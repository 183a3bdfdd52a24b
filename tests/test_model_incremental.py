"""The daemon's incremental feature path equals the offline one (issue 5's 1e-5)."""

from __future__ import annotations

import numpy as np
import pytest

from hil.model.features import FeatureConfig, feature_maps, input_modes, power_map
from hil.model.incremental import IncrementalFeatures
from hil.units import GRAVITY_MPS2


def imu(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 500.0
    accel = np.column_stack([
        0.3 * rng.normal(size=n), 0.3 * rng.normal(size=n),
        GRAVITY_MPS2 + 0.05 + 1.2 * np.sin(2 * np.pi * 1.4 * t) + 0.8 * rng.normal(size=n)])
    rate = np.column_stack([0.02 * np.sin(2 * np.pi * 9 * t) + 0.01 * rng.normal(size=n),
                            0.05 * np.sin(2 * np.pi * 2.5 * t) + 0.01 * rng.normal(size=n),
                            0.01 * rng.normal(size=n)])
    # A bump: the transient the daemon exists for.
    if n > 1900:
        accel[1800:1900, 2] += 15.0 * np.hanning(100)
    return accel, rate


@pytest.mark.parametrize("config", [FeatureConfig(), FeatureConfig(lookahead_s=0.0)],
                         ids=["default", "no-lookahead"])
def test_pushing_in_random_chunks_equals_the_offline_power_map(config) -> None:
    n = 4000
    accel, rate = imu(n)
    offline = power_map(input_modes(accel, rate, config), config)
    inc = IncrementalFeatures(config)
    rng = np.random.default_rng(1)
    i, checked = 0, 0
    while i < n:
        k = 700 if i == 0 else int(rng.integers(1, 23))  # one push longer than the ring
        inc.push(accel[i:i + k], rate[i:i + k])
        i = min(i + k, n)
        assert inc.ready == (i >= config.history_samples)
        if inc.ready:
            t = np.array([i - 1])
            want = offline[:, :, i - 1 - (config.n_columns - 1) * config.column_step:i:
                           config.column_step]
            got = inc.power_window()
            scale = np.abs(want).max()
            assert np.max(np.abs(got - want)) <= 1e-5 * scale
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7 * scale)
            maps, energy = inc.maps()
            want_maps, want_energy = feature_maps(offline.astype(np.float64), t, config)
            np.testing.assert_allclose(maps, want_maps, atol=1e-4)
            np.testing.assert_allclose(energy, want_energy, rtol=1e-5, atol=1e-6)
            checked += 1
    assert checked > 150


def test_not_ready_before_a_full_history_and_after_a_reset() -> None:
    config = FeatureConfig()
    inc = IncrementalFeatures(config)
    accel, rate = imu(config.history_samples + 10)
    inc.push(accel[: config.history_samples - 1], rate[: config.history_samples - 1])
    assert not inc.ready
    with pytest.raises(RuntimeError, match="need"):
        inc.maps()
    inc.push(accel[config.history_samples - 1:], rate[config.history_samples - 1:])
    assert inc.ready and inc.maps()[0].shape == (1, 3, config.n_scales, config.n_columns)
    inc.reset()
    assert not inc.ready and inc.samples == 0


def _direct_maps(inc: IncrementalFeatures) -> tuple[np.ndarray, np.ndarray]:
    """The z-score recomputed over the map's own values (its stored float32 log power)."""
    log_power = np.log1p(inc.power_window()).astype(np.float64)
    mean = log_power.mean(axis=(1, 2))
    std = log_power.std(axis=(1, 2))
    return (log_power - mean[:, None, None]) / np.maximum(std, 1e-6)[:, None, None], mean


def test_the_z_score_sums_equal_a_direct_recomputation_over_a_long_stream() -> None:
    """The map's mean and std come from sums stored per column. Over 80 s whose level swings
    by 60 dB (loud stretches, then near silence) and across a reset, they stay equal to the
    mean and std of the map's values recomputed directly; after the reset the map is the one
    a fresh instance gives on the same samples, to the bit."""
    config = FeatureConfig()
    n, reset_at = 40_000, 26_000  # samples; the reset in a loud stretch
    rng = np.random.default_rng(7)
    t = np.arange(n) / 500.0
    level = 10.0 ** (1.5 * np.sin(2 * np.pi * t / 23.0))[:, None]  # 1e-1.5 … 1e1.5
    accel = level * rng.normal(size=(n, 3)) + [0.0, 0.0, GRAVITY_MPS2]
    rate = 0.05 * level * rng.normal(size=(n, 3))
    inc, fresh = IncrementalFeatures(config), IncrementalFeatures(config)
    energies = []
    for i in range(0, n, 5):  # 10 ms cycles
        if i == reset_at:
            inc.reset()
            assert not inc.ready and inc.samples == 0
        inc.push(accel[i:i + 5], rate[i:i + 5])
        if i >= reset_at:
            fresh.push(accel[i:i + 5], rate[i:i + 5])
        if not inc.ready or i % 35:
            continue
        maps, energy = inc.maps()
        want_maps, want_energy = _direct_maps(inc)
        np.testing.assert_allclose(energy[0], want_energy, rtol=1e-6, atol=1e-12)
        np.testing.assert_allclose(maps[0], want_maps, rtol=0, atol=1e-5)
        energies.append(energy[0])
        if fresh.ready:
            got, want = inc.maps(), fresh.maps()
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
    energies = np.array(energies)
    assert len(energies) > 1000
    # The stream covered loud and quiet maps: the heave channel's mean log power spans
    # orders of magnitude, so a sum that kept a loud stretch's rounding would show.
    assert energies[:, 0].max() > 1e4 * energies[:, 0].min()


def test_the_daemons_incremental_path_refuses_buffered_features():
    with pytest.raises(ValueError, match=r"non-causal 0\.5 s right-hand buffer"):
        IncrementalFeatures(FeatureConfig(right_buffer_s=0.5))
