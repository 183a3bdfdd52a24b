"""Training batches from a dataset: whole-run power maps, cut into feature windows.

The causal transform (``features.power_map``) runs once per run; every sample's input is
then a slice, so a training step costs a gather, not a CWT. The maps are cached next to
the dataset (``features-<hash>.npy``, float16 log-power, keyed by the feature config).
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
    FeatureConfig,
    band_sums,
    input_modes,
    normalise_maps,
    power_map,
    raw_windows,
    smoothed_modes,
    to_model_space,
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


class FeatureStore:
    """log(1+P) of every dataset row, (C, S, T) float16, memory-mapped from a cache file."""

    def __init__(self, dataset: Dataset, config: FeatureConfig,
                 progress: Callable[[int, int], None] | None = None) -> None:
        self.dataset = dataset
        self.config = config
        path = dataset.path / f"features-{feature_cache_key(config)}.npy"
        if not path.is_file():
            self._build(path, progress)
        self.log_power = np.load(path, mmap_mode="r")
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
        out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float16,
                                        shape=(3, cfg.n_scales, total))
        for r, (sl, modes) in enumerate(self._run_modes()):
            out[:, :, sl] = np.log1p(power_map(modes, cfg)).astype(np.float16)
            if progress is not None:
                progress(r + 1, ds.n_runs)
        out.flush()
        del out
        tmp.replace(path)

    def batch(self, rows: np.ndarray, raw: tuple[int, int] | None = None,
              gain: np.ndarray | None = None) -> Batch:
        """The batch of dataset ``rows``; ``raw = (samples, step)`` adds raw windows.

        ``gain`` (B,) scales each sample's road, as if it were that much smoother or
        rougher: the ride model is linear away from lift-off and the stops, and the CWT
        is linear, so the signals scale by g and every power and target energy by g²
        (the IMU's noise floor scales with them, which a real smooth road would not do).
        """
        rows = np.asarray(rows)
        cfg = self.config
        k = np.arange(cfg.n_columns)[::-1] * cfg.column_step
        cols = rows[:, None] - k  # (B, T)
        logp = np.asarray(self.log_power[:, :, cols.ravel()], dtype=np.float32)
        logp = logp.reshape(logp.shape[0], logp.shape[1], len(rows), cfg.n_columns)
        energy_si = np.asarray(self.dataset.targets[rows], dtype=np.float64)
        if gain is not None:
            g2 = np.asarray(gain, dtype=np.float64) ** 2
            logp = np.log1p(np.expm1(logp) * g2[None, None, :, None].astype(np.float32))
            energy_si = energy_si * g2[:, None, None]
        z, energy = normalise_maps(np.moveaxis(logp, 2, 0))  # (B, C, S, T)
        # E_in from the same window, back in power: mean over its columns, summed by band.
        e_in = np.log1p(band_sums(np.expm1(logp).mean(axis=-1), cfg)).astype(np.float32)
        target = to_model_space(energy_si)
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
        )


__all__ = ["Batch", "FeatureStore", "check_future", "check_history", "feature_cache_key"]
