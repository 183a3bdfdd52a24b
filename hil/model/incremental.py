"""The daemon's feature path: the causal CWT one column at a time.

A column of :func:`hil.model.features.power_map` depends only on the samples inside
its kernel's support, which ends at the column's own sample; once that sample has
arrived the column never changes. So each sample's column is computed exactly once,
when the sample arrives, and kept in a preallocated ring as long as some window still
uses it. Per new sample that costs one dot product per scale and channel (the kernels,
not the window, set the cost), instead of a transform of the whole window every cycle.

What a cycle does not repeat is stored with the column, too: its log power log(1 + P)
(the map's values) and, per channel, the sum and the sum of squares of those values over
the scales. The map's z-score statistics are then the sums of its 32 columns' sums, not a
pass over its 1,920 values per channel. They are summed afresh from the stored columns
every cycle, not kept as a running total that adds the new column and subtracts the one
leaving: such a total, even in float64, carries a loud stretch's rounding into the quiet
after it (on the drift test's stream its z-scores missed a direct recomputation by 1.2e-5,
its test's tolerance being 1e-5; measured).

On the level path (``FeatureConfig.level_inputs``) each new column's band power is also
kept, per channel and band in float64, in a ring as long as the levels reach back
(``level_history_samples``); the levels are summed afresh from it every cycle, like the
z-score statistics, so no running total carries rounding from one cycle to the next.

The product runs in float32 (the offline map is float32 too): about a third of the float64
time here (OpenBLAS), each power value within 3e-6 of the float64 product's. The heave
channel's gravity removal (the causal mean of the past ``gravity_window_s``) keeps the last
window of raw samples. The result equals the offline path to float rounding
(``tests/test_model_incremental.py`` holds it to 1e-5).
"""

from __future__ import annotations

import numpy as np

from hil.model.features import (
    FeatureConfig,
    band_sums,
    floor_feature_units,
    gravity_window_samples,
    heave_from_imu,
    kernel_matrix,
    longest_kernel,
    stack_modes,
)
from hil.units import GRAVITY_MPS2

#: The map's z-score divides by at least this (as :func:`hil.model.features.normalise_maps`).
MIN_STD = 1e-6
#: Window buffers of at most this many rows (3 channels × samples) are kept for reuse.
MAX_REUSED_ROWS = 48
#: Pushes of at most this many samples remove gravity sample by sample.
SHORT_PUSH_SAMPLES = 32


class IncrementalFeatures:
    """Push IMU samples as they arrive; read the newest feature map at any time."""

    def __init__(self, config: FeatureConfig) -> None:
        if not config.causal:
            raise ValueError("incremental features are causal: " + config.non_causal_reason())
        self.config = config
        self._longest = longest_kernel(config)
        self._span = (config.n_columns - 1) * config.column_step + 1
        self._operator, self._weights = _float32_operator(config)
        # Rings over the span (column of sample i at i % span): power P and log(1 + P) per
        # (channel, scale, column); Σ and Σ² of log(1 + P) over the scales per column.
        self._power = np.zeros((3, config.n_scales, self._span), dtype=np.float32)
        self._log_power = np.zeros_like(self._power)
        self._column_sums = np.zeros((2, 3, self._span))  # Σ, Σ²
        # Newest window's columns, oldest first, as offsets back from the newest sample.
        self._offsets = np.arange(config.n_columns)[::-1] * config.column_step
        self._history = config.history_samples
        self._gravity_n = gravity_window_samples(config)
        self._window_buffers: dict[int, np.ndarray] = {}
        # Level path: band power (12,) of each of the last ``level_history_samples`` columns.
        self._level_span = config.level_history_samples + 1 if config.level_inputs else 0
        self._bands = np.zeros((max(self._level_span, 1), 12))
        self._clear()

    def _clear(self) -> None:
        # Samples before the first count as zero, as in the offline transform.
        self._modes = np.zeros((3, self._longest - 1), dtype=np.float32)
        self._past_z = np.zeros(0)  # the last gravity window of raw IMU z
        self.samples = 0

    @property
    def ready(self) -> bool:
        """True once the newest map has its whole support (``history_samples``)."""
        return self.samples >= self._history

    def reset(self) -> None:
        """Forget everything (a gap in the input): the map is not ready again until a
        full history has arrived. (The rings are overwritten before they are read again.)"""
        self._clear()

    def push(self, accel_mps2: np.ndarray, rate_radps: np.ndarray) -> None:
        """Append n samples: vehicle-axis specific force (n, 3) and angular rate (n, 3)."""
        accel = np.atleast_2d(np.asarray(accel_mps2, dtype=np.float64))
        rate = np.atleast_2d(np.asarray(rate_radps, dtype=np.float64))
        n = accel.shape[0]
        if n == 0:
            return
        heave = self._heave(accel[:, 2])
        self._past_z = np.concatenate([self._past_z, accel[:, 2]])[-self._gravity_n:]
        buf = np.empty((3, self._longest - 1 + n), dtype=np.float32)
        buf[:, :self._longest - 1] = self._modes
        buf[:, self._longest - 1:] = stack_modes(heave, rate)
        self._modes = buf[:, n:]
        # Older columns of a long push are never read.
        keep_levels = min(n, self._level_span)
        keep = min(n, self._span)
        power = self._newest_power(buf, max(keep, keep_levels))  # (C, columns, S)
        if keep_levels:
            band = np.einsum("bs,cns->ncb", self.config.band_indicator,
                             power[:, power.shape[1] - keep_levels:].astype(np.float64))
            rows = (self.samples + n - keep_levels + np.arange(keep_levels)) % self._level_span
            self._bands[rows] = band.reshape(keep_levels, 12)
        power = power[:, power.shape[1] - keep:]
        log_power = np.log1p(power)
        log64 = log_power.astype(np.float64)
        first = (self.samples + n - keep) % self._span
        slots = slice(first, first + keep) if first + keep <= self._span \
            else (first + np.arange(keep)) % self._span
        self._power[:, :, slots] = power.transpose(0, 2, 1)
        self._log_power[:, :, slots] = log_power.transpose(0, 2, 1)
        self._column_sums[0][:, slots] = log64.sum(axis=2)
        self._column_sums[1][:, slots] = np.einsum("cns,cns->cn", log64, log64)
        self.samples += n

    def _heave(self, accel_z_mps2: np.ndarray) -> np.ndarray:
        """:func:`heave_from_imu` of new samples after the kept gravity window. A cycle's
        few samples take one sum over the window and a plain-Python step each (a third of
        the time of the vectorised form on 5 samples, measured); a long push takes that."""
        if len(accel_z_mps2) > SHORT_PUSH_SAMPLES:
            return heave_from_imu(accel_z_mps2, self.config, past_z_mps2=self._past_z)
        past = self._past_z - GRAVITY_MPS2
        total, count = float(past.sum()), len(past)
        leaving = past[:max(0, count + len(accel_z_mps2) - self._gravity_n)].tolist()
        heave, k = [], 0
        for x in (accel_z_mps2 - GRAVITY_MPS2).tolist():
            total += x
            count += 1
            if count > self._gravity_n:  # the oldest sample leaves the window
                total -= leaving[k]
                k += 1
                count -= 1
            heave.append(x - total / count)
        return np.array(heave)

    def _newest_power(self, modes: np.ndarray, n: int) -> np.ndarray:
        """(C, n, S) float32 power of the newest ``n`` columns of ``modes`` (C, >= n +
        longest - 1): :func:`hil.model.features.power_columns` in float32."""
        length, channels = self._longest, modes.shape[0]
        seg = modes[:, modes.shape[1] - (n + length - 1):]
        windows = self._windows(channels * n)
        for j in range(n):  # n row copies: 3x faster than copying a sliding-window view
            windows[j * channels:(j + 1) * channels] = seg[:, j:j + length]
        w = windows @ self._operator  # (rows, 2S): real | imaginary
        s = self._weights.shape[0]
        power = w[:channels * n, :s] ** 2
        power += w[:channels * n, s:] ** 2
        power *= self._weights
        # Rows are (column, channel): back to (channel, column, scale).
        return power.reshape(n, channels, s).transpose(1, 0, 2)

    def _windows(self, rows: int) -> np.ndarray:
        """A (rows rounded up to 8, longest kernel) float32 buffer, pad rows zero, reused for
        a cycle's few samples: OpenBLAS's sgemm takes 16 rows in 31 µs and 15 in 43 here
        (measured), the 15 rows of a 5-sample cycle."""
        padded = -(-rows // 8) * 8
        if padded > MAX_REUSED_ROWS:  # a backlog or the first push: rare, not kept
            return np.zeros((padded, self._longest), dtype=np.float32)
        buf = self._window_buffers.get(padded)
        if buf is None:
            buf = self._window_buffers[padded] = np.zeros((padded, self._longest),
                                                          dtype=np.float32)
        buf[rows:] = 0.0
        return buf

    def _window_slots(self) -> np.ndarray:
        if not self.ready:
            raise RuntimeError(f"need {self.config.history_samples} samples, have "
                               f"{self.samples}")
        return (self.samples - 1 - self._offsets) % self._span

    def power_window(self) -> np.ndarray:
        """(C, S, n_columns) float32 band-weighted power of the newest window's columns."""
        return self._power[:, :, self._window_slots()]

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

    def levels(self, speed_mps: float) -> np.ndarray:
        """(1, level_count) float32 band levels for "now" at this speed, as
        :func:`hil.model.features.level_features` gives them offline."""
        from hil.model.features import level_windows

        if not self.ready:
            raise RuntimeError(f"need {self.config.history_samples} samples, have "
                               f"{self.samples}")
        now = self.samples - 1
        eps = floor_feature_units()
        parts = []
        for first, last in level_windows(np.array([now]), np.array([speed_mps]), self.config):
            rows = np.arange(int(first[0]), int(last[0]) + 1) % self._level_span
            parts.append(np.log(np.maximum(self._bands[rows].mean(axis=0), 0.0) + eps))
        return np.concatenate(parts)[None].astype(np.float32)

    def maps(self, speed_mps: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The model inputs for "now": (maps (1, C, S, T), energy (1, C)) float32, as
        :func:`hil.model.features.feature_maps` gives them: log(1 + P) z-scored per channel
        over the map, and its per-channel mean. On the level path ``energy`` is
        :meth:`levels` at ``speed_mps`` instead (the wheelbase term needs the speed)."""
        slots = self._window_slots()
        log_power = self._log_power[:, :, slots]  # (C, S, T)
        count = log_power.shape[1] * log_power.shape[2]
        mean, mean_sq = self._column_sums[:, :, slots].sum(axis=2) / count
        var = np.maximum(mean_sq - mean * mean, 0.0)
        scale = 1.0 / np.maximum(np.sqrt(var), MIN_STD)
        mean32 = mean.astype(np.float32)
        z = log_power - mean32[:, None, None]
        z *= scale.astype(np.float32)[:, None, None]
        if self.config.level_inputs:
            if speed_mps is None and self.config.wheelbase_m > 0:
                raise ValueError("the wheelbase term needs the speed: maps(speed_mps)")
            return z[None], self.levels(0.0 if speed_mps is None else speed_mps)
        return z[None], mean32[None]


def _float32_operator(config: FeatureConfig) -> tuple[np.ndarray, np.ndarray]:
    """The kernel matrix as real | imaginary halves, (longest kernel, 2S) float32, and the
    scale weights (S,) float32; built once per config."""
    cached = _OPERATORS.get(config)
    if cached is None:
        matrix = kernel_matrix(config)
        cached = (np.ascontiguousarray(np.concatenate([matrix.real, matrix.imag], axis=1),
                                       dtype=np.float32),
                  config.cwt.scale_weights().astype(np.float32))
        _OPERATORS[config] = cached
    return cached


_OPERATORS: dict[FeatureConfig, tuple[np.ndarray, np.ndarray]] = {}
