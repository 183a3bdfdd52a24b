"""Scores in stated spaces: Pearson R in log(E + floor) and in linear E, and fractions of
the causal ceiling.

The floor is the sensor's noise level per channel: the band power that white IMU noise
(the simulator's :class:`hil.sim.sensors.SensorConfig` defaults: 0.05 m/s² and 0.15 deg/s
per sample at 500 Hz, plus the DBC's quantisation, LSB²/12) puts in each band, i.e.
``variance × band width / (fs/2)`` with the band clipped to the CWT's 0.5-20 Hz. Below it
an IMU-fed predictor cannot tell energy from noise, so differences there should not count.
White noise through the targets' CWT reads within 12 % of these values (band-edge overlap).
"""

from __future__ import annotations

import math

import numpy as np

from hil.model.features import from_model_space
from hil.sim.sensors import SensorConfig
from hil.spectral.bands import BANDS_HZ
from hil.spectral.cwt import CwtConfig


def sensor_floor_si(sensors: SensorConfig | None = None, cwt: CwtConfig | None = None
                    ) -> np.ndarray:
    """(3, 4) band power of the IMU's white noise, SI units² (heave m²/s⁴, rates rad²/s²)."""
    sensors, cwt = sensors or SensorConfig(), cwt or CwtConfig()
    accel_var = sensors.accel_noise_mps2**2 + sensors.accel_lsb_mps2**2 / 12
    gyro_var = math.radians(1.0) ** 2 * (sensors.gyro_noise_dps**2
                                         + sensors.gyro_lsb_dps**2 / 12)
    nyquist = cwt.sample_rate_hz / 2
    share = np.array([max(min(hi, cwt.f_max_hz) - max(lo, cwt.f_min_hz), 0.0) / nyquist
                      for lo, hi in BANDS_HZ])
    return np.array([accel_var, gyro_var, gyro_var])[:, None] * share[None, :]


#: The floor every log(E + floor) score uses.
FLOOR_SI = sensor_floor_si()


def log_floor(energy_si: np.ndarray) -> np.ndarray:
    """(..., 3, 4) SI energies -> log(E + floor)."""
    return np.log(np.maximum(energy_si, 0.0) + FLOOR_SI)


def pearson(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Pearson R per column of (R, C) arrays; NaN where either side does not vary."""
    p = pred - pred.mean(axis=0)
    t = truth - truth.mean(axis=0)
    denom = np.sqrt((p**2).sum(axis=0) * (t**2).sum(axis=0))
    flat = (truth.std(axis=0) <= 1e-9 * (np.abs(truth).max(axis=0) + 1e-300)) | (denom <= 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(flat, np.nan, (p * t).sum(axis=0) / np.where(denom > 0, denom, 1.0))


def scores_si(pred_si: np.ndarray, truth_si: np.ndarray) -> dict[str, np.ndarray]:
    """R per channel (12,) in both spaces from (R, 3, 4) SI energies; NaN on a channel
    whose truth never rises above the floor (roll on a bilateral track): nothing to predict."""
    n = len(truth_si)
    silent = (truth_si.reshape(n, 12) <= FLOOR_SI.reshape(12)).all(axis=0)
    return {key: np.where(silent, np.nan, r) for key, r in _scores(pred_si, truth_si).items()}


def _scores(pred_si: np.ndarray, truth_si: np.ndarray) -> dict[str, np.ndarray]:
    n = len(truth_si)
    return {
        "log_floor": pearson(log_floor(pred_si).reshape(n, 12),
                             log_floor(truth_si).reshape(n, 12)),
        "linear": pearson(pred_si.reshape(n, 12).astype(np.float64),
                          truth_si.reshape(n, 12).astype(np.float64)),
    }


def model_space_to_si(values: np.ndarray) -> np.ndarray:
    """(R, 12) predictions in the models' output space -> (R, 3, 4) SI energies."""
    return from_model_space(np.asarray(values, np.float64).reshape(len(values), 3, 4))


def fraction_of_ceiling(mean_r: float, ceiling_mean_r: float) -> float:
    """mean R / the ceiling's mean R; NaN when the ceiling is missing or not positive."""
    if not (math.isfinite(mean_r) and math.isfinite(ceiling_mean_r)) or ceiling_mean_r <= 0:
        return float("nan")
    return mean_r / ceiling_mean_r
