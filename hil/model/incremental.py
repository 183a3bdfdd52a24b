"""The daemon's feature path: the causal CWT one column at a time.

A column of :func:`hil.model.features.power_map` depends only on the samples inside
its kernel's support, which ends at the column's own sample; once that sample has
arrived the column never changes. So each sample's column is computed exactly once,
when the sample arrives (:func:`hil.model.features.power_columns`), and kept in a
preallocated ring as long as some window still uses it. Per new sample that costs one
dot product per scale and channel (the kernels, not the window, set the cost), instead
of a transform of the whole window every cycle.

The heave channel's gravity removal (the causal mean of the past ``gravity_window_s``)
keeps the last window of raw samples. The result equals the offline path to float
rounding (``tests/test_model_incremental.py`` holds it to 1e-5).
"""

from __future__ import annotations

import numpy as np

from hil.model.features import (
    FeatureConfig,
    band_sums,
    gravity_window_samples,
    heave_from_imu,
    longest_kernel,
    normalise_maps,
    power_columns,
    stack_modes,
)


class IncrementalFeatures:
    """Push IMU samples as they arrive; read the newest feature map at any time."""

    def __init__(self, config: FeatureConfig) -> None:
        self.config = config
        self._longest = longest_kernel(config)
        self._span = (config.n_columns - 1) * config.column_step + 1
        # Ring of power columns (C, S, span); column of sample i sits at i % span.
        self._power = np.zeros((3, config.n_scales, self._span))
        # Samples before the first count as zero, as in the offline transform.
        self._modes = np.zeros((3, self._longest - 1))
        self._past_z = np.zeros(0)  # the last gravity window of raw IMU z
        self._history = config.history_samples
        self._gravity_n = gravity_window_samples(config)
        self.samples = 0

    @property
    def ready(self) -> bool:
        """True once the newest map has its whole support (``history_samples``)."""
        return self.samples >= self._history

    def reset(self) -> None:
        """Forget everything (a gap in the input): the map is not ready again until a
        full history has arrived."""
        self.__init__(self.config)  # type: ignore[misc]

    def push(self, accel_mps2: np.ndarray, rate_radps: np.ndarray) -> None:
        """Append n samples: vehicle-axis specific force (n, 3) and angular rate (n, 3)."""
        accel = np.atleast_2d(np.asarray(accel_mps2, dtype=np.float64))
        rate = np.atleast_2d(np.asarray(rate_radps, dtype=np.float64))
        n = accel.shape[0]
        if n == 0:
            return
        heave = heave_from_imu(accel[:, 2], self.config, past_z_mps2=self._past_z)
        self._past_z = np.concatenate([self._past_z, accel[:, 2]])[-self._gravity_n:]
        buf = np.concatenate([self._modes, stack_modes(heave, rate)], axis=1)
        self._modes = buf[:, -(self._longest - 1):]
        keep = min(n, self._span)  # older columns of a long push are never read
        slots = (self.samples + n - keep + np.arange(keep)) % self._span
        self._power[:, :, slots] = power_columns(buf, keep, self.config)
        self.samples += n

    def power_window(self) -> np.ndarray:
        """(C, S, n_columns) band-weighted power of the newest window's columns."""
        if not self.ready:
            raise RuntimeError(f"need {self.config.history_samples} samples, have "
                               f"{self.samples}")
        cfg = self.config
        newest = self.samples - 1
        cols = newest - np.arange(cfg.n_columns)[::-1] * cfg.column_step
        return self._power[:, :, cols % self._span]

    def band_power_newest(self, n: int) -> np.ndarray:
        """(n, C, 4) band power of the newest ``n`` samples' columns (feature units², the
        band sums :func:`hil.model.features.band_sums` gives offline); n at most the ring's
        span, and only once :attr:`ready`."""
        if not 0 < n <= self._span or not self.ready:
            raise ValueError(f"n must be 1..{self._span} on a ready window, got {n}")
        slots = (self.samples - n + np.arange(n)) % self._span
        return band_sums(self._power[:, :, slots], self.config)

    @property
    def span_samples(self) -> int:
        return self._span

    def maps(self) -> tuple[np.ndarray, np.ndarray]:
        """The model inputs for "now": (maps (1, C, S, T), energy (1, C)), as
        :func:`hil.model.features.feature_maps` gives them."""
        return normalise_maps(np.log1p(self.power_window())[None])
