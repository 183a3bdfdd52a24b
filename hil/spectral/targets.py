"""Offline energy matrices E[m, b](t) from a whole recorded or simulated drive.

``future_band_energy`` is the training target: for every sample i, the mean band power
of each mode over the next ``horizon_s`` (samples i+1 … i+H). ``past_band_energy`` is
the seed's real-time baseline (mean over the past window ending at i, inclusive), and
``current_band_power`` the instantaneous value. All three come from one CWT of the full
record, so they are offline quantities: the past baseline here sees the centred wavelet,
which reaches slightly into the future (a causal version is a separate job).

Validity: the CWT zero-pads the record ends, so only samples at least
``CwtConfig.coi_samples()`` (the lowest scale's cone of influence) from both ends are
trusted; a window value is valid iff the whole window exists and is trusted. Rows whose
window runs off the record are NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.drive import MODES
from hil.spectral.bands import BANDS_HZ, energy_to_db
from hil.spectral.cwt import CwtConfig, signal_band_power

__all__ = [
    "TargetEnergy",
    "current_band_power",
    "future_band_energy",
    "modes_band_power",
    "past_band_energy",
    "trusted_samples",
    "window_samples",
    "window_sums",
    "window_validity",
]


@dataclass(frozen=True)
class TargetEnergy:
    """Band energies per sample: ``energy[i, m, b]`` in SI units² (mean power).

    ``window_start`` is the first sample of row i's window relative to i (+1 for the
    future target, -(W-1) for the past baseline, 0 for instantaneous power) and
    ``window_samples`` its length.
    """

    energy: np.ndarray  # (N, 3, 4) float32, NaN where the window leaves the record
    valid: np.ndarray  # (N,) bool
    window_start: int
    window_samples: int
    config: CwtConfig

    @property
    def sample_rate_hz(self) -> float:
        return self.config.sample_rate_hz

    def db(self) -> np.ndarray:
        """``10·log10(energy)`` as float32, floored at -100 dB (the bus encoding)."""
        return energy_to_db(self.energy)


def window_samples(duration_s: float, sample_rate_hz: float) -> int:
    """A window length in samples; it must be a whole, positive number of samples."""
    n = duration_s * sample_rate_hz
    if round(n) < 1 or abs(n - round(n)) > 1e-6:
        raise ValueError(f"{duration_s} s at {sample_rate_hz} Hz is not a whole number of samples")
    return round(n)


def trusted_samples(n_samples: int, config: CwtConfig) -> np.ndarray:
    """(N,) bool: samples outside the lowest scale's cone of influence at both ends."""
    k = config.coi_samples()
    idx = np.arange(n_samples)
    return (idx >= k) & (idx <= n_samples - 1 - k)


def modes_band_power(modes: np.ndarray, config: CwtConfig) -> np.ndarray:
    """(3, N) mode signals -> (3, 4, N) float64 instantaneous band power.

    Each mode is made zero-mean over the record first. In-band this changes nothing
    (|Psi(0)|² ≈ 1e-13) but a sensor bias would otherwise become a step at the
    zero-padded record ends and leak into band 0 near them.
    """
    modes = np.asarray(modes, dtype=np.float64)
    if modes.ndim != 2 or modes.shape[0] != len(MODES):
        raise ValueError(f"modes must be (3, N) for {MODES}, got shape {modes.shape}")
    if not np.isfinite(modes).all():
        raise ValueError("modes contain NaN or inf")
    return signal_band_power(modes - modes.mean(axis=1, keepdims=True), config)


def future_band_energy(
    modes: np.ndarray,
    sample_rate_hz: float = 500.0,
    horizon_s: float = 0.5,
    config: CwtConfig | None = None,
) -> TargetEnergy:
    """Training target: ``E[i,m,b] = mean(P[m,b,i+1 … i+H])``, H = horizon_s·fs."""
    config = _config(sample_rate_hz, config)
    h = window_samples(horizon_s, config.sample_rate_hz)
    return _windowed(modes_band_power(modes, config), start=1, length=h, config=config)


def past_band_energy(
    modes: np.ndarray,
    sample_rate_hz: float = 500.0,
    window_s: float = 0.14,
    config: CwtConfig | None = None,
) -> TargetEnergy:
    """Seed's real-time baseline, offline: ``mean(P[m,b,i-W+1 … i])``, W = window_s·fs."""
    config = _config(sample_rate_hz, config)
    w = window_samples(window_s, config.sample_rate_hz)
    return _windowed(modes_band_power(modes, config), start=1 - w, length=w, config=config)


def current_band_power(
    modes: np.ndarray, sample_rate_hz: float = 500.0, config: CwtConfig | None = None
) -> TargetEnergy:
    """Instantaneous band power ``P[m,b,i]`` (a one-sample window)."""
    config = _config(sample_rate_hz, config)
    return _windowed(modes_band_power(modes, config), start=0, length=1, config=config)


def _config(sample_rate_hz: float, config: CwtConfig | None) -> CwtConfig:
    if config is None:
        return CwtConfig(sample_rate_hz=sample_rate_hz)
    if not math.isclose(config.sample_rate_hz, sample_rate_hz):
        raise ValueError(
            f"sample_rate_hz={sample_rate_hz} disagrees with config ({config.sample_rate_hz})"
        )
    return config


def _windowed(power: np.ndarray, *, start: int, length: int, config: CwtConfig) -> TargetEnergy:
    """Mean of ``power`` (3, 4, N) over samples i+start … i+start+length-1, as (N, 3, 4)."""
    n = power.shape[-1]
    first = np.arange(n) + start  # first sample of each row's window
    inside = (first >= 0) & (first + length <= n)
    mean = np.full(power.shape, np.nan)
    if inside.any():
        sums = window_sums(power, length)  # sums[..., j] = Σ power[..., j:j+length]
        mean[..., inside] = sums[..., first[inside]] / length
    valid = window_validity(n, start=start, length=length, config=config)
    energy = np.ascontiguousarray(np.moveaxis(mean, -1, 0), dtype=np.float32)
    assert energy.shape[1:] == (len(MODES), len(BANDS_HZ))
    return TargetEnergy(energy, valid, start, length, config)


def window_validity(n_samples: int, *, start: int, length: int, config: CwtConfig
                    ) -> np.ndarray:
    """(N,) bool: the rows of an N-sample record whose window (samples i+start ...
    i+start+length-1) lies inside the record and outside the cone of influence. It needs
    no transform, so a streamed evaluation knows which rows it can score up front."""
    first = np.arange(n_samples) + start
    inside = (first >= 0) & (first + length <= n_samples)
    trusted = trusted_samples(n_samples, config)
    # Whole window trusted <=> its first and last samples are (the trusted set is an interval).
    valid = inside.copy()
    valid[inside] = trusted[first[inside]] & trusted[first[inside] + length - 1]
    return valid


def window_sums(x: np.ndarray, length: int) -> np.ndarray:
    """``out[..., j] = Σ x[..., j:j+length]`` for j = 0 … N-length, vectorised.

    Prefix sums restart every ``length`` samples, so rounding error scales with the
    energy in the two blocks a window touches, not with all the energy before it: a
    quiet stretch after a violent one keeps its relative precision.
    """
    n = x.shape[-1]
    n_blocks = -(-n // length) + 1  # one spare zero block for the last windows
    padded = np.zeros((*x.shape[:-1], n_blocks * length))
    padded[..., :n] = x
    blocks = padded.reshape(*x.shape[:-1], n_blocks, length)
    before = np.cumsum(blocks, axis=-1) - blocks  # Σ of the block's samples before offset r
    totals = blocks.sum(axis=-1, keepdims=True)
    # A window starting at block k, offset r: rest of block k plus block k+1 before r.
    sums = totals[..., :-1, :] - before[..., :-1, :] + before[..., 1:, :]
    return sums.reshape(*x.shape[:-1], -1)[..., : n - length + 1]
