"""The daemon's feature path: the causal CWT one column at a time.

A column of :func:`hil.model.features.power_map` depends only on the samples inside
its kernel's support, which ends at the column's own sample; once that sample has
arrived the column never changes. So each sample's column is computed exactly once,
when the sample arrives, and kept in a ring as long as some window still uses it.
Per new sample that costs one dot product per scale and channel (the kernels, not the
window, set the cost), instead of a transform of the whole window every cycle.

The heave channel's gravity removal (the causal mean of the past ``gravity_window_s``)
keeps the last window of values. The result equals the offline path to float rounding
(``tests/test_model_incremental.py`` holds it to 1e-5).
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from hil.model.features import (
    MODE_FEATURE_SCALE,
    FeatureConfig,
    normalise_maps,
)
from hil.units import GRAVITY_MPS2


class IncrementalFeatures:
    """Push IMU samples as they arrive; read the newest feature map at any time."""

    def __init__(self, config: FeatureConfig) -> None:
        self.config = config
        self._weights = config.cwt.scale_weights()
        self._kernels = [k for k, _ in config.kernels]
        self._longest = max(len(k) for k in self._kernels)
        self._span = (config.n_columns - 1) * config.column_step + 1
        self._grav_n = round(config.gravity_window_s * config.sample_rate_hz)
        # Mode samples (feature units), enough for the longest kernel plus a push.
        self._modes = np.zeros((3, 0))
        # Power columns (C, S, span) for the newest ``span`` samples, oldest first.
        self._power = np.zeros((3, config.n_scales, 0), dtype=np.float64)
        self._grav = np.zeros(0)  # the last grav_n values of (z - g)
        self.samples = 0

    @property
    def ready(self) -> bool:
        """True once the newest map has its whole support (``history_samples``)."""
        return self.samples >= self.config.history_samples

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
        heave = self._heave(accel[:, 2])
        modes = np.stack([heave, rate[:, 1], rate[:, 0]]) * MODE_FEATURE_SCALE[:, None]
        # Samples before the first count as zero, as in the offline transform.
        if self._modes.shape[1] == 0:
            self._modes = np.zeros((3, self._longest - 1))
        buf = np.concatenate([self._modes, modes], axis=1)
        cols = np.empty((3, self.config.n_scales, n))
        for s, kernel in enumerate(self._kernels):
            seg = buf[:, buf.shape[1] - (n + len(kernel) - 1):]
            w = sliding_window_view(seg, len(kernel), axis=1) @ kernel  # (3, n)
            cols[:, s, :] = self._weights[s] * (w.real**2 + w.imag**2)
        self._modes = buf[:, -(self._longest - 1):]
        self._power = np.concatenate([self._power, cols], axis=2)[:, :, -self._span:]
        self.samples += n

    def _heave(self, z_mps2: np.ndarray) -> np.ndarray:
        """z - g minus the mean of the past ``grav_n`` values of (z - g), the sample
        itself included, as ``features.heave_from_imu`` does; summed afresh from the
        kept values on every push, so no rounding accumulates."""
        x = np.concatenate([self._grav, z_mps2 - GRAVITY_MPS2])
        csum = np.concatenate([[0.0], np.cumsum(x)])
        new = np.arange(len(self._grav), len(x)) + 1  # prefix index just past each new value
        lo = np.maximum(new - self._grav_n, 0)
        mean = (csum[new] - csum[lo]) / (new - lo)
        self._grav = x[-self._grav_n:]
        return x[len(x) - len(z_mps2):] - mean

    def power_window(self) -> np.ndarray:
        """(C, S, n_columns) band-weighted power of the newest window's columns."""
        if not self.ready:
            raise RuntimeError(f"need {self.config.history_samples} samples, have "
                               f"{self.samples}")
        return self._power[:, :, :: self.config.column_step]

    def maps(self) -> tuple[np.ndarray, np.ndarray]:
        """The model inputs for "now": (maps (1, C, S, T), energy (1, C)), as
        :func:`hil.model.features.feature_maps` gives them."""
        return normalise_maps(np.log1p(self.power_window())[None])
