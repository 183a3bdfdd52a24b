"""Training batches from a dataset: whole-run power maps, cut into feature windows.

The causal transform (``features.power_map``) runs once per run; every sample's input is
then a slice, so a training step costs a gather, not a CWT. The maps are cached next to
the dataset (``features-<hash>.npy``, float16 log-power, keyed by the feature config;
``features-<hash>-f32.npy`` with ``cache_dtype="float32"``: quiet maps' log(1 + P) is
below float16's normal range, so float16 rounds exactly the quiet input). The level
path's band levels come from a float64 running sum of the band power
(``bands-<hash>.npy``), never from the rounded cache.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.dataset.store import Dataset
from hil.model.features import (
    MODE_FEATURE_SCALE,
    FeatureConfig,
    band_power_cumsum,
    band_sums,
    floor_feature_units,
    input_modes,
    level_features,
    level_windows,
    normalise_maps,
    power_map,
    raw_windows,
    smoothed_modes,
    to_model_space,
    window_mean,
)


@dataclass
class Batch:
    maps: np.ndarray  # (B, 3, S, T) float32
    energy: np.ndarray  # (B, 3) float32, gate input
    speed_mps: np.ndarray  # (B,) float32
    input_energy: np.ndarray  # (B, 12) float32, E_in in model space
    target: np.ndarray  # (B, 12) float32, model space
    rows: np.ndarray  # (B,) dataset rows
    raw: np.ndarray | None = None  # (B, 3, L) float32, the baselines' raw window
    #: (B, 12) float32 the target in log(E + floor), feature units² (the level path's).
    target_log: np.ndarray | None = None

    def model_input(self, input_kind: str) -> np.ndarray:
        """``x`` for a network of this input kind (``NetworkConfig.input_kind``)."""
        if input_kind == "raw":
            if self.raw is None:
                raise ValueError("this batch was built without raw windows")
            return self.raw
        return self.maps


#: The feature settings that shape the power map; the window (columns and their spacing)
#: only slices it, so configs that differ only there share one cache.
POWER_MAP_FIELDS = ("cwt", "lookahead_s", "support_sigmas", "history_s", "gravity_window_s",
                    "right_buffer_s")


def feature_cache_key(config: FeatureConfig) -> str:
    """The power map's cache key. A causal config (no buffer) keys as it did before the
    buffer existed, so existing caches stay valid."""
    fields = {k: v for k, v in config.as_dict().items() if k in POWER_MAP_FIELDS
              and not (k == "right_buffer_s" and v == 0)}
    text = json.dumps(fields, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def check_history(dataset: Dataset, rows: np.ndarray, needed_samples: int) -> None:
    """Refuse rows whose input window would start before their own run: it would
    silently read the previous run's signals."""
    rows = np.asarray(rows)
    if len(rows) == 0:
        return
    first = rows - dataset.run_offsets[dataset.run_of(rows)]
    if int(first.min()) < needed_samples:
        raise ValueError(
            f"{dataset.path}: an input needs {needed_samples} samples of history but the "
            f"dataset keeps rows from {int(first.min())} samples into a run; shorten the "
            "window or history, or rebuild the dataset with wider edges")


def check_future(dataset: Dataset, rows: np.ndarray, needed_samples: int) -> None:
    """Refuse rows whose (non-causal, buffered) input would read past their own run's end:
    it would silently read the next run's signals."""
    rows = np.asarray(rows)
    if len(rows) == 0 or needed_samples == 0:
        return
    run = dataset.run_of(rows)
    left = dataset.run_offsets[run + 1] - 1 - rows
    if int(left.min()) < needed_samples:
        raise ValueError(
            f"{dataset.path}: a buffered input needs {needed_samples} samples after t but "
            f"the dataset keeps rows {int(left.min())} samples before a run's end; shorten "
            "right_buffer_s or rebuild the dataset with wider edges")


CACHE_DTYPES = ("float16", "float32")
#: Length of the sensor-noise record the fixed-level noise augmentation draws from.
NOISE_RECORD_S = 40.0


def sensor_noise_modes(n: int, seed: int, config: FeatureConfig) -> np.ndarray:
    """(3, n) model channels of a vehicle at rest: only the IMU's white noise and
    quantisation (the simulator's :class:`hil.sim.sensors.SensorConfig` defaults), in
    feature units (m/s², deg/s)."""
    from hil.sim.sensors import SensorConfig

    sensors = SensorConfig()
    accel_std = np.sqrt(sensors.accel_noise_mps2**2 + sensors.accel_lsb_mps2**2 / 12)
    gyro_std = np.sqrt(sensors.gyro_noise_dps**2 + sensors.gyro_lsb_dps**2 / 12)
    rng = np.random.default_rng([seed, 0x5E2])
    return rng.normal(0.0, 1.0, (3, n)) * np.array([accel_std, gyro_std, gyro_std])[:, None]


class FeatureStore:
    """log(1+P) of every dataset row, (C, S, T) float16 (or float32), memory-mapped from a
    cache file; with ``noise_seed``, also a sensor-noise record for the fixed-level
    noise augmentation of :meth:`batch`."""

    def __init__(self, dataset: Dataset, config: FeatureConfig,
                 progress: Callable[[int, int], None] | None = None,
                 cache_dtype: str = "float16", noise_seed: int | None = None) -> None:
        if cache_dtype not in CACHE_DTYPES:
            raise ValueError(f"cache_dtype must be one of {CACHE_DTYPES} (got {cache_dtype!r})")
        self.dataset = dataset
        self.config = config
        self.cache_dtype = cache_dtype
        suffix = "" if cache_dtype == "float16" else "-f32"
        key = feature_cache_key(config)
        path = dataset.path / f"features-{key}{suffix}.npy"
        bands_path = dataset.path / f"bands-{key}.npy"
        if not path.is_file():
            self._build(path, progress)
        self.log_power = np.load(path, mmap_mode="r")
        self.band_cumsum: np.ndarray | None = None
        if config.level_inputs:
            if not bands_path.is_file():
                self._build_bands(bands_path)
            self.band_cumsum = np.load(bands_path)
        self.noise_power: np.ndarray | None = None
        if noise_seed is not None:
            from hil.model.features import power_map

            n = round(NOISE_RECORD_S * config.sample_rate_hz)
            self.noise_power = power_map(sensor_noise_modes(n, noise_seed, config), config)
            self.noise_cumsum = band_power_cumsum(self.noise_power, config)
            self._noise_first = config.history_samples
        self.speed_mps = np.asarray(dataset.signals[:, 6:10], dtype=np.float32).mean(axis=1)
        self._smoothed: dict[int, np.ndarray] = {}

    def smoothed(self, step: int) -> np.ndarray:
        """(3, rows) :func:`smoothed_modes` of every run (each run on its own), cached."""
        if step not in self._smoothed:
            out = np.empty((3, int(self.dataset.run_offsets[-1])), dtype=np.float32)
            for sl, modes in self._run_modes():
                out[:, sl] = smoothed_modes(modes, step)
            self._smoothed[step] = out
        return self._smoothed[step]

    def _run_modes(self) -> Iterator[tuple[slice, np.ndarray]]:
        """Each run's rows and its (3, n) model channels, one run at a time."""
        ds = self.dataset
        for r in range(ds.n_runs):
            sl = ds.run_slice(r)
            sig = np.asarray(ds.signals[sl], dtype=np.float64)
            yield sl, input_modes(sig[:, 0:3], sig[:, 3:6], self.config)

    def _build(self, path: Path, progress: Callable[[int, int], None] | None) -> None:
        ds, cfg = self.dataset, self.config
        total = int(ds.run_offsets[-1])
        # A per-process name: two trainings starting at once each build their own.
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.dtype(self.cache_dtype),
                                        shape=(3, cfg.n_scales, total))
        for r, (sl, modes) in enumerate(self._run_modes()):
            out[:, :, sl] = np.log1p(power_map(modes, cfg)).astype(self.cache_dtype)
            if progress is not None:
                progress(r + 1, ds.n_runs)
        out.flush()
        del out
        tmp.replace(path)

    def _build_bands(self, path: Path) -> None:
        """The float64 running sum of every run's band power, (rows + 1, 12), one run
        after another (a window that stays inside its run reads only that run)."""
        ds, cfg = self.dataset, self.config
        out = np.zeros((int(ds.run_offsets[-1]) + 1, 12))
        total = np.zeros(12)
        for sl, modes in self._run_modes():
            c = band_power_cumsum(power_map(modes, cfg), cfg)
            out[sl.start + 1:sl.stop + 1] = c[1:] + total
            total = out[sl.stop]
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp.npy")
        np.save(tmp, out)
        tmp.replace(path)

    def batch(self, rows: np.ndarray, raw: tuple[int, int] | None = None,
              gain: np.ndarray | None = None,
              noise_rng: np.random.Generator | None = None) -> Batch:
        """The batch of dataset ``rows``; ``raw = (samples, step)`` adds raw windows.

        ``gain`` (B,) scales each sample's road, as if it were that much smoother or
        rougher: the ride model is linear away from lift-off and the stops, and the CWT
        is linear, so the signals scale by g and every power and target energy by g²
        (the IMU's noise floor scales with them, which a real smooth road would not do).
        With ``noise_rng`` (and a store built with ``noise_seed``) the noise is put back
        at its fixed level: each scaled sample also gets (1 - g²) times the power of a
        window of pure sensor noise (powers of independent signals add), so a smooth
        road looks like a noise-only map, as it would on the bus.
        """
        rows = np.asarray(rows)
        cfg = self.config
        k = np.arange(cfg.n_columns)[::-1] * cfg.column_step
        cols = rows[:, None] - k  # (B, T)
        logp = np.asarray(self.log_power[:, :, cols.ravel()], dtype=np.float32)
        logp = logp.reshape(logp.shape[0], logp.shape[1], len(rows), cfg.n_columns)
        energy_si = np.asarray(self.dataset.targets[rows], dtype=np.float64)
        g2 = None if gain is None else np.asarray(gain, dtype=np.float64) ** 2
        noisy = g2 is not None and noise_rng is not None and self.noise_power is not None
        offsets = None
        if noisy:
            n_noise = self.noise_power.shape[-1]
            offsets = noise_rng.integers(self._noise_first, n_noise, size=len(rows))
        if g2 is not None:
            power = np.expm1(logp) * g2[None, None, :, None].astype(np.float32)
            if offsets is not None:
                ncols = offsets[:, None] - k  # (B, T)
                noise = self.noise_power[:, :, ncols]  # (C, S, B, T)
                power += noise * (1.0 - g2)[None, None, :, None].astype(np.float32)
            logp = np.log1p(power)
            energy_si = energy_si * g2[:, None, None]
        z, energy = normalise_maps(np.moveaxis(logp, 2, 0))  # (B, C, S, T)
        if cfg.level_inputs:
            energy = self._levels(rows, g2, offsets)
        # E_in from the same window, back in power: mean over its columns, summed by band.
        e_in = np.log1p(band_sums(np.expm1(logp).mean(axis=-1), cfg)).astype(np.float32)
        target = to_model_space(energy_si)
        energy_feat = energy_si * (MODE_FEATURE_SCALE**2)[None, :, None]
        target_log = np.log(energy_feat.reshape(len(rows), 12) + floor_feature_units())
        raw_x = None if raw is None else raw_windows(self.smoothed(raw[1]), rows, *raw)
        if raw_x is not None and gain is not None:
            raw_x = raw_x * np.asarray(gain, dtype=np.float32)[:, None, None]
        return Batch(
            maps=z,
            energy=energy,
            speed_mps=self.speed_mps[rows],
            input_energy=e_in.reshape(len(rows), 12),
            target=target.reshape(len(rows), 12).astype(np.float32),
            rows=rows,
            raw=raw_x,
            target_log=target_log.astype(np.float32),
        )

    def _levels(self, rows: np.ndarray, g2: np.ndarray | None, offsets: np.ndarray | None
                ) -> np.ndarray:
        """The level path's (B, level_count) input: from the float64 band-power sums,
        scaled like the maps by a road gain and given the same noise window."""
        cfg, csum = self.config, self.band_cumsum
        assert csum is not None
        speed = self.speed_mps[rows]
        if g2 is None:
            return level_features(csum, rows, speed, cfg)
        eps = floor_feature_units()
        parts = []
        for first, last in level_windows(rows, speed, cfg):
            mean = window_mean(csum, first, last) * g2[:, None]
            if offsets is not None:
                mean += (window_mean(self.noise_cumsum, offsets - (rows - first),
                                     offsets - (rows - last)) * (1.0 - g2)[:, None])
            parts.append(np.log(np.maximum(mean, 0.0) + eps))
        return np.concatenate(parts, axis=1).astype(np.float32)


__all__ = ["Batch", "FeatureStore", "check_future", "check_history", "feature_cache_key"]
