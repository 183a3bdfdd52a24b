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
