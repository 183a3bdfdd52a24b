"""Causal CWT features: what the network sees at time t uses no sample after t.

The seed paper's buffer-and-crop (section 2.2.2) takes data on both sides of the input
window; at run time there is nothing to the right of "now". We make the transform causal
by construction instead of by padding:

* Each scale's kernel is PyWavelets' complex Morlet (cmor1.5-1.0), sampled directly and
  scaled like ``pywt.cwt`` (``a^-1/2 · conj(psi(m/a))``), and truncated to
  ``support_sigmas`` envelope standard deviations into the past (at most ``history_s``)
  and to ``lookahead_s`` into the future.
* The column for time t at scale s is centred at ``t - d_s`` with
  ``d_s = min(support_sigmas·sigma_s, lookahead_s)``: its support ends at t. Each band
  therefore carries a delay of d_s (40 ms by default, for every scale here), and the low
  scales lose the future half of their envelope beyond it. docs/model.md tabulates it.
* Because a column depends only on samples inside its own support, a column never
  changes once its support is in the past: the daemon computes each one once (issue 5),
  and training computes whole runs with one FFT convolution per scale and slices windows.

The seed's protocol is kept as an option for comparison only: ``right_buffer_s`` > 0 is
its buffer-and-crop with a right-hand buffer. Each column is then centred on its own
time (no delay) and its kernel reaches up to ``right_buffer_s`` past it, so the map at t
reads samples up to t + right_buffer_s: the columns of a causal map (``lookahead_s`` =
the buffer) taken ``d_s`` samples later, i.e. computed at t + buffer and cropped to end at
t. Such a map is NON-CAUSAL (:attr:`FeatureConfig.causal`): it cannot run on a live bus,
and the runner and ``hil export`` refuse a model trained on it (docs/model.md
"Reproducing the paper").

The feature map is log(1 + P) of the band-weighted power ``P = w_s·|W|²`` (weights as the
targets', docs/energy.md) on ``n_columns`` columns spaced ``column_step`` samples apart,
z-scored per channel over the map (instance-level, seed section 2.2). Heave is in m/s²
and the rates in deg/s so the three channels have comparable magnitudes.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from functools import cached_property

import numpy as np

from hil.spectral.cwt import CwtConfig
from hil.units import DEG_PER_RAD, GRAVITY_MPS2

#: Feature-unit scale of each mode: heave m/s², pitch and roll deg/s.
MODE_FEATURE_SCALE = np.array([1.0, DEG_PER_RAD, DEG_PER_RAD])


@dataclass(frozen=True)
class FeatureConfig:
    cwt: CwtConfig = field(default_factory=CwtConfig)
    #: Columns the network sees and their spacing (5 samples = 100 columns per second).
    n_columns: int = 32
    column_step: int = 5
    #: How far past "now" a column's centre may lie: the feature delay.
    lookahead_s: float = 0.04
    #: Kernel extent into the past, in envelope standard deviations, and at most this long.
    support_sigmas: float = 3.0
    history_s: float = 1.0
    #: Gravity is removed from the heave channel with the mean of this much past IMU z.
    gravity_window_s: float = 2.0
    #: The seed's buffer-and-crop: > 0 centres every column on its own time and lets its
    #: kernel read this far past it (in place of ``lookahead_s``). NON-CAUSAL; 0 = causal.
    right_buffer_s: float = 0.0
    #: The level path (off by default, as the bundled model was trained): band levels
    #: log(P_band + floor) per mode and band, the mean band power over each window of
    #: ``level_windows_s`` ending at t, are the network's ``energy`` input in place of
    #: the maps' three mean log powers (the instance z-score removes the level).
    level_inputs: bool = False
    level_windows_s: tuple[float, ...] = (0.14, 0.5)
    #: > 0 adds the wheelbase term to the levels: the band level over
    #: [t - L/v, min(t, t - L/v + 0.5 s)], what the front axle met that the rear axle is
    #: about to meet (L = this wheelbase, v the measured speed, L/v at most
    #: ``wheelbase_max_lag_s``).
    wheelbase_m: float = 0.0
    wheelbase_max_lag_s: float = 1.2

    def __post_init__(self) -> None:
        if self.n_columns < 4 or self.column_step < 1:
            raise ValueError("need n_columns >= 4 and column_step >= 1")
        if self.lookahead_s < 0 or self.history_s <= 0 or self.support_sigmas <= 0:
            raise ValueError("lookahead_s >= 0, history_s > 0 and support_sigmas > 0 required")
        if self.right_buffer_s < 0:
            raise ValueError(f"right_buffer_s must be >= 0 (got {self.right_buffer_s})")
        if self.level_inputs and (not self.level_windows_s
                                  or min(self.level_windows_s) <= 0):
            raise ValueError("the level path needs level_windows_s, each > 0 s")
        if self.wheelbase_m < 0 or self.wheelbase_max_lag_s <= 0:
            raise ValueError("wheelbase_m >= 0 and wheelbase_max_lag_s > 0 required")

    @property
    def level_count(self) -> int:
        """Length of the level path's ``energy`` input (0 without the level path)."""
        if not self.level_inputs:
            return 0
        return 12 * (len(self.level_windows_s) + (1 if self.wheelbase_m > 0 else 0))

    @property
    def level_history_samples(self) -> int:
        """Samples before "now" the level inputs reach back (their oldest column)."""
        if not self.level_inputs:
            return 0
        fs = self.sample_rate_hz
        oldest = max(round(w * fs) for w in self.level_windows_s)
        if self.wheelbase_m > 0:
            oldest = max(oldest, round(self.wheelbase_max_lag_s * fs))
        return oldest

    @property
    def causal(self) -> bool:
        """False with a right-hand buffer: the map at t then reads samples after t."""
        return self.right_buffer_s == 0

    @property
    def future_samples(self) -> int:
        """Samples after "now" the newest map reads (0 for a causal config)."""
        return round(self.right_buffer_s * self.sample_rate_hz)

    def non_causal_reason(self) -> str:
        """Why a model on these features cannot serve (empty for a causal config)."""
        if self.causal:
            return ""
        return (f"its features use the paper's non-causal {self.right_buffer_s:g} s "
                "right-hand buffer (each map reads data after t); a non-causal model "
                "cannot run on a live bus")

    @property
    def sample_rate_hz(self) -> float:
        return self.cwt.sample_rate_hz

    @property
    def n_scales(self) -> int:
        return self.cwt.n_scales

    @cached_property
    def band_indicator(self) -> np.ndarray:
        """(4, S): 1 where a scale belongs to a band (what :func:`band_sums` sums over)."""
        return (self.cwt.band_matrix() > 0).astype(np.float64)

    @cached_property
    def kernels(self) -> tuple[tuple[np.ndarray, int], ...]:
        """Per scale: (complex kernel over offsets -past..+future, its future length d_s;
        with a right-hand buffer the future reaches up to the buffer instead)."""
        fs = self.sample_rate_hz
        b, c = self.cwt.bandwidth_b, self.cwt.center_c
        reach_s = self.lookahead_s if self.causal else self.right_buffer_s
        out = []
        for a, f in zip(self.cwt.scales(), self.cwt.frequencies_hz(), strict=True):
            sigma_samples = self.cwt.envelope_std_s(f) * fs
            past = min(math.ceil(self.support_sigmas * sigma_samples), round(self.history_s * fs))
            future = min(math.ceil(self.support_sigmas * sigma_samples), round(reach_s * fs))
            m = np.arange(-past, future + 1)
            u = m / a
            envelope = np.exp(-(u**2) / b)
            psi = (math.pi * b) ** -0.5 * envelope * np.exp(2j * math.pi * c * u)
            # A truncated Morlet is no longer zero-mean: remove its DC with the envelope's
            # shape, so a constant (gravity residue, gyro bias) gives no power at any scale.
            psi = psi - psi.sum() / envelope.sum() * envelope
            out.append((np.conj(psi) / math.sqrt(a), future))
        return tuple(out)

    @property
    def delays_samples(self) -> np.ndarray:
        """d_s: how many samples before "now" each scale's newest column is centred (0
        with a right-hand buffer: the column is centred on "now" and reads past it)."""
        if not self.causal:
            return np.zeros(self.n_scales, dtype=int)
        return np.array([future for _, future in self.kernels])

    @property
    def history_samples(self) -> int:
        """Samples before "now" the newest feature map needs (window plus kernel support)."""
        longest_past = max(len(k) - 1 - future for k, future in self.kernels)
        span = max((self.n_columns - 1) * self.column_step, self.level_history_samples)
        return int(span + self.delays_samples.max() + longest_past + 1)

    @property
    def window_s(self) -> float:
        """:attr:`history_samples` in seconds: the daemon's input window, its warm-up."""
        return self.history_samples / self.sample_rate_hz

    def as_dict(self) -> dict:
        return asdict(self)

    def causal_twin(self) -> FeatureConfig:
        """The same features without the right-hand buffer."""
        return replace(self, right_buffer_s=0.0)

    def with_buffer(self, right_buffer_s: float) -> FeatureConfig:
        """The same features with the paper's right-hand buffer."""
        return replace(self, right_buffer_s=right_buffer_s)

    @classmethod
    def from_dict(cls, data: dict) -> FeatureConfig:
        """The inverse of :meth:`as_dict` (e.g. a model card's ``features``; JSON lists
        back to tuples)."""
        fields = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**{**fields, "cwt": CwtConfig(**data["cwt"])})


def gravity_window_samples(config: FeatureConfig) -> int:
    return round(config.gravity_window_s * config.sample_rate_hz)


def heave_from_imu(accel_z_mps2: np.ndarray, config: FeatureConfig,
                   past_z_mps2: np.ndarray | None = None) -> np.ndarray:
    """Heave acceleration from the IMU's specific force: minus the causal mean of the past
    ``gravity_window_s`` (gravity plus any bias), the sample itself included.

    ``past_z_mps2`` are the samples just before these (the daemon passes the last
    :func:`gravity_window_samples` of them), so a record processed in pieces gives the
    heave it would give whole."""
    past = np.zeros(0) if past_z_mps2 is None else np.asarray(past_z_mps2, dtype=np.float64)
    x = np.concatenate([past, accel_z_mps2]) - GRAVITY_MPS2
    n = gravity_window_samples(config)
    csum = np.concatenate([[0.0], np.cumsum(x)])
    idx = np.arange(len(past) + 1, len(x) + 1)
    lo = np.maximum(idx - n, 0)
    mean = (csum[idx] - csum[lo]) / (idx - lo)
    return x[len(past):] - mean


def stack_modes(heave_mps2: np.ndarray, imu_rate_radps: np.ndarray) -> np.ndarray:
    """(3, N) model channels in feature units: heave [m/s²], pitch and roll rate [deg/s]."""
    return np.stack([heave_mps2, imu_rate_radps[:, 1] * DEG_PER_RAD,
                     imu_rate_radps[:, 0] * DEG_PER_RAD])


def input_modes(imu_accel_mps2: np.ndarray, imu_rate_radps: np.ndarray,
                config: FeatureConfig) -> np.ndarray:
    """(3, N) model channels from the raw IMU, in feature units (m/s², deg/s)."""
    return stack_modes(heave_from_imu(imu_accel_mps2[:, 2], config), imu_rate_radps)


def power_map(modes: np.ndarray, config: FeatureConfig) -> np.ndarray:
    """Band-weighted power P[c, s, n] (float32) for every sample n of whole signals.

    Column n at scale s is the transform centred at ``n - d_s``, i.e. it uses samples up to
    n only. The first ``history_samples`` columns lack part of their support (treated as
    zero signal) and are not valid model inputs. With a right-hand buffer column n is
    centred at n and reads up to n + d_s (``d_s`` <= ``future_samples``): the last
    ``future_samples`` columns lack their future and are not valid either.
    """
    from scipy.signal import oaconvolve

    modes = np.asarray(modes, dtype=np.float64)
    n = modes.shape[-1]
    weights = config.cwt.scale_weights()
    out = np.empty((modes.shape[0], config.n_scales, n), dtype=np.float32)
    for s, (kernel, future) in enumerate(config.kernels):
        # Column n = sum_i x[n - K + 1 + i]·kernel[i]: the "full" convolution with the
        # reversed kernel, at index n (samples before the record count as zero).
        # With a right-hand buffer, column n is the one ending at n + d_s (the crop).
        shift = 0 if config.causal else future
        w = oaconvolve(modes, kernel[None, ::-1], mode="full", axes=-1)[..., shift:shift + n]
        out[:, s, :] = (weights[s] * (w.real**2 + w.imag**2)).astype(np.float32)
    return out


def longest_kernel(config: FeatureConfig) -> int:
    return max(len(k) for k, _ in config.kernels)


def power_columns(recent: np.ndarray, n: int, config: FeatureConfig) -> np.ndarray:
    """P[c, s, j] (float64) of the newest ``n`` columns, from the most recent samples
    (C, >= n + longest kernel - 1), by direct dot products: no sample after the last one
    is touched, by construction. Equal to the last ``n`` columns of :func:`power_map`: the
    float64 reference of the daemon's incremental path, which runs the same product in
    float32 (:mod:`hil.model.incremental`).

    All scales go through one matrix product with :func:`kernel_matrix` (the kernels
    right-aligned and zero-padded to the longest), not one small product per scale."""
    from numpy.lib.stride_tricks import sliding_window_view

    recent = np.asarray(recent, dtype=np.float64)
    matrix, weights = _column_operator(config)
    length, n_scales = matrix.shape[0], weights.shape[0]
    seg = recent[:, recent.shape[1] - (n + length - 1):]
    w = sliding_window_view(seg, length, axis=1) @ matrix  # (C, n, 2S): real | imaginary
    power = weights * (w[..., :n_scales] ** 2 + w[..., n_scales:] ** 2)
    return np.moveaxis(power, 2, 1)


def kernel_matrix(config: FeatureConfig) -> np.ndarray:
    """(longest kernel, S) complex: column s is scale s's kernel, ending at the last row,
    zeros before its start. A window of the newest samples times this matrix gives every
    scale's coefficient of the newest column at once."""
    length = longest_kernel(config)
    matrix = np.zeros((length, config.n_scales), dtype=np.complex128)
    for s, (kernel, _) in enumerate(config.kernels):
        matrix[length - len(kernel):, s] = kernel
    return matrix


def _column_operator(config: FeatureConfig) -> tuple[np.ndarray, np.ndarray]:
    """The kernel matrix as real | imaginary halves (a real product is about twice as fast
    as a complex one of a real signal) and the scale weights, built once per config."""
    cached = _COLUMN_OPERATORS.get(config)
    if cached is None:
        matrix = kernel_matrix(config)
        cached = (np.ascontiguousarray(np.concatenate([matrix.real, matrix.imag], axis=1)),
                  config.cwt.scale_weights())
        _COLUMN_OPERATORS[config] = cached
    return cached


_COLUMN_OPERATORS: dict[FeatureConfig, tuple[np.ndarray, np.ndarray]] = {}


def smoothed_modes(modes: np.ndarray, step: int) -> np.ndarray:
    """Causal mean of each channel over its last ``step`` samples (C, N), float32: the
    anti-alias filter of the baselines' raw window (a boxcar before keeping every
    ``step``-th sample). Samples before the record count as absent, not as zero."""
    modes = np.asarray(modes, dtype=np.float64)
    csum = np.concatenate([np.zeros((modes.shape[0], 1)), np.cumsum(modes, axis=1)], axis=1)
    idx = np.arange(1, modes.shape[1] + 1)
    lo = np.maximum(idx - step, 0)
    return ((csum[:, idx] - csum[:, lo]) / (idx - lo)).astype(np.float32)


def raw_windows(smoothed: np.ndarray, t_index: np.ndarray, samples: int, step: int
                ) -> np.ndarray:
    """The baselines' input at samples ``t_index``: (B, C, samples) of
    :func:`smoothed_modes`, one point per ``step`` samples, the newest at t."""
    k = np.arange(samples)[::-1] * step
    cols = np.asarray(t_index)[:, None] - k  # (B, L)
    return np.moveaxis(smoothed[:, cols], 1, 0).astype(np.float32)


def raw_history_samples(samples: int, step: int) -> int:
    """Samples before "now" a raw window needs."""
    return (samples - 1) * step + step


def to_model_space(energy_si: np.ndarray) -> np.ndarray:
    """Band energies (..., 3, 4) in SI units² -> the network's output space,
    ``log(1 + E)`` with E in feature units² (heave m²/s⁴, pitch and roll deg²/s²)."""
    scale = (MODE_FEATURE_SCALE**2)[:, None]
    return np.log1p(np.maximum(energy_si, 0.0) * scale)


def from_model_space(y: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_model_space`: (..., 3, 4) back to SI units²."""
    scale = (MODE_FEATURE_SCALE**2)[:, None]
    return np.expm1(np.maximum(y, 0.0)) / scale


def input_band_energy(power: np.ndarray, t_index: np.ndarray, config: FeatureConfig
                      ) -> np.ndarray:
    """Mean band power of the input over each sample's feature window, (B, 3, 4), in the
    network's output space: the E_in of the physics-consistency loss."""
    cols = window_columns(np.asarray(t_index), config)  # (B, T)
    return np.log1p(band_sums(power[:, :, cols].mean(axis=-1), config)).astype(np.float32)


def band_sums(power: np.ndarray, config: FeatureConfig) -> np.ndarray:
    """Per-scale power (C, S, N) -> band power (N, C, 4): the sum over each band's scales."""
    return np.einsum("bs,csn->ncb", config.band_indicator, power)


def window_columns(t_index: int | np.ndarray, config: FeatureConfig) -> np.ndarray:
    """Sample indices of the ``n_columns`` columns ending at sample t (oldest first)."""
    k = np.arange(config.n_columns)[::-1] * config.column_step
    return np.asarray(t_index)[..., None] - k


def feature_maps(power: np.ndarray, t_index: np.ndarray, config: FeatureConfig
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Model inputs at samples ``t_index`` from a power map (C, S, N).

    Returns (maps (B, C, S, T) float32: z-scored log(1+P); energy (B, C) float32: the mean
    of log(1+P) over each map before the z-score, the gate's global input energy).
    """
    cols = window_columns(np.asarray(t_index), config)  # (B, T)
    return normalise_maps(np.moveaxis(np.log1p(power[:, :, cols]), 2, 0))


def model_inputs(power: np.ndarray, t_index: np.ndarray, speed_mps: np.ndarray,
                 config: FeatureConfig, csum: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """A CWT model's two array inputs at samples ``t_index`` of a power map (C, S, N):
    the maps of :func:`feature_maps` and its ``energy`` input, the band levels of
    :func:`level_features` for a level-path config (``speed_mps`` (B,) at those samples;
    ``csum``, the map's :func:`band_power_cumsum`, if already at hand), else the maps'
    mean energy."""
    maps, energy = feature_maps(power, t_index, config)
    if config.level_inputs:
        csum = band_power_cumsum(power, config) if csum is None else csum
        energy = level_features(csum, np.asarray(t_index), np.asarray(speed_mps), config)
    return maps, energy


def normalise_maps(maps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """log(1+P) maps (B, C, S, T) -> (instance z-scored maps, per-channel mean energy)."""
    energy = maps.mean(axis=(2, 3))
    std = maps.std(axis=(2, 3), keepdims=True)
    z = (maps - energy[:, :, None, None]) / np.maximum(std, 1e-6)
    return z.astype(np.float32), energy.astype(np.float32)


def floor_feature_units() -> np.ndarray:
    """(12,) the sensor floor (:data:`hil.model.scores.FLOOR_SI`) in feature units²: the
    eps of every log(E + eps) of the level path."""
    from hil.model.scores import FLOOR_SI

    return (FLOOR_SI * (MODE_FEATURE_SCALE**2)[:, None]).reshape(12)


def band_power_cumsum(power: np.ndarray, config: FeatureConfig) -> np.ndarray:
    """(N + 1, 12) float64 running sum of the band power (feature units²) of a power map
    (C, S, N), a leading zero row: any window's mean band power in two lookups."""
    band = band_sums(np.asarray(power, dtype=np.float64), config).reshape(-1, 12)
    return np.concatenate([np.zeros((1, 12)), np.cumsum(band, axis=0)])


def level_windows(t_index: np.ndarray, speed_mps: np.ndarray, config: FeatureConfig
                  ) -> list[tuple[np.ndarray, np.ndarray]]:
    """The level path's windows at samples ``t_index``: (first, last) sample, inclusive,
    per level group (each of ``level_windows_s`` ending at t, then the wheelbase term)."""
    fs = config.sample_rate_hz
    t = np.asarray(t_index, dtype=np.int64)
    out = [(t - round(w * fs) + 1, t) for w in config.level_windows_s]
    if config.wheelbase_m > 0:
        v = np.maximum(np.asarray(speed_mps, dtype=np.float64), 0.5)
        lag_s = np.minimum(config.wheelbase_m / v, config.wheelbase_max_lag_s)
        first = t - np.round(lag_s * fs).astype(np.int64)
        out.append((first, np.minimum(t, first + round(0.5 * fs) - 1)))
    return out


def window_mean(csum: np.ndarray, first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """(B, 12) mean of the summed series over samples [first, last] (inclusive)."""
    first = np.maximum(first, 0)
    last = np.maximum(last, first)
    return (csum[last + 1] - csum[first]) / (last - first + 1)[:, None]


def level_features(csum: np.ndarray, t_index: np.ndarray, speed_mps: np.ndarray,
                   config: FeatureConfig) -> np.ndarray:
    """(B, level_count) float32 band levels log(P + floor) at samples ``t_index`` from a
    :func:`band_power_cumsum` (``speed_mps`` at those samples, for the wheelbase term).
    Every window ends at or before t: causal."""
    eps = floor_feature_units()
    parts = [np.log(np.maximum(window_mean(csum, a, b), 0.0) + eps)
             for a, b in level_windows(t_index, speed_mps, config)]
    return np.concatenate(parts, axis=1).astype(np.float32)
