"""Training batches (from the float16 cache) equal the feature path evaluation and the
daemon use, up to the cache's precision."""

from __future__ import annotations

import numpy as np

from hil.dataset import Dataset
from hil.model.data import FeatureStore
from hil.model.features import (
    FeatureConfig,
    feature_maps,
    input_band_energy,
    input_modes,
    power_map,
    to_model_space,
)


def test_batch_equals_the_direct_feature_path(small_dataset_path) -> None:
    dataset = Dataset.open(small_dataset_path)
    config = FeatureConfig()
    store = FeatureStore(dataset, config)
    run = 1
    sl = dataset.run_slice(run)
    rows = np.asarray(dataset.train_index)
    rows = rows[(rows >= sl.start) & (rows < sl.stop)][::97][:20]
    if len(rows) == 0:  # run 1 is a validation run: use its kept rows instead
        rows = np.asarray(dataset.val_index)
        rows = rows[(rows >= sl.start) & (rows < sl.stop)][::97][:20]
    batch = store.batch(rows)

    sig = np.asarray(dataset.signals[sl], dtype=np.float64)
    power = power_map(input_modes(sig[:, 0:3], sig[:, 3:6], config), config)
    local = rows - sl.start
    maps, energy = feature_maps(power, local, config)
    # float16 log-power (about 3 significant digits) against float32.
    np.testing.assert_allclose(batch.energy, energy, rtol=2e-3, atol=2e-4)
    np.testing.assert_allclose(batch.maps, maps, atol=0.03)
    e_in = input_band_energy(power, local, config).reshape(len(rows), 12)
    np.testing.assert_allclose(batch.input_energy, e_in, rtol=5e-3, atol=1e-4)
    target = to_model_space(np.asarray(dataset.targets[rows], dtype=np.float64))
    np.testing.assert_allclose(batch.target, target.reshape(len(rows), 12), rtol=1e-6)
    speed = np.asarray(dataset.signals[rows, 6:10]).mean(axis=1)
    np.testing.assert_allclose(batch.speed_mps, speed, rtol=1e-6)


def test_configs_that_only_slice_the_map_differently_share_a_cache() -> None:
    import dataclasses

    from hil.model.data import feature_cache_key

    base = FeatureConfig()
    wider = dataclasses.replace(base, n_columns=64, column_step=4)
    assert feature_cache_key(wider) == feature_cache_key(base)
    for change in ({"lookahead_s": 0.0}, {"history_s": 3.0}, {"support_sigmas": 4.0}):
        assert feature_cache_key(dataclasses.replace(base, **change)) != feature_cache_key(base)


def test_a_road_gain_scales_signals_by_g_and_every_energy_by_g_squared(small_dataset_path
                                                                        ) -> None:
    dataset = Dataset.open(small_dataset_path)
    store = FeatureStore(dataset, FeatureConfig())
    rows = np.asarray(dataset.train_index)[::500][:6]
    gain = np.array([1.0, 0.5, 0.1, 1.0, 0.25, 0.05])
    plain = store.batch(rows, raw=(160, 4))
    scaled = store.batch(rows, raw=(160, 4), gain=gain)
    energy_si = np.asarray(dataset.targets[rows], dtype=np.float64)
    want = to_model_space(energy_si * gain[:, None, None] ** 2).reshape(len(rows), 12)
    np.testing.assert_allclose(scaled.target, want, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(scaled.raw, plain.raw * gain[:, None, None].astype(np.float32),
                               rtol=1e-6)
    # E_in is the input's band power: it scales by g² too (checked back in power units).
    e_plain, e_scaled = np.expm1(plain.input_energy), np.expm1(scaled.input_energy)
    np.testing.assert_allclose(e_scaled, e_plain * gain[:, None] ** 2, rtol=5e-3, atol=1e-6)
    # The gain-1 rows are untouched, the others are quieter to the gate.
    np.testing.assert_allclose(scaled.maps[[0, 3]], plain.maps[[0, 3]], atol=1e-5)
    assert np.all(scaled.energy[[2, 5]] < plain.energy[[2, 5]])
