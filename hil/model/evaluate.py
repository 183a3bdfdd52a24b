"""Offline evaluation on simulated tracks: the model against the seed's baselines.

Each (track, speed, mass) condition is simulated, the model predicts every ``stride``-th
valid sample from the IMU channels alone, and the future-energy target comes from the
body truth (docs/energy.md). Pearson R is computed per channel and condition in the
model's output space, log(1 + E), then averaged over the conditions (the seed's
cross-condition averaging, section 3.2).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from hil.drive import DriveRecord
from hil.model.features import (
    FeatureConfig,
    feature_maps,
    input_modes,
    power_map,
    to_model_space,
)
from hil.model.network import PIGCNN
from hil.model.train import pearson_per_channel
from hil.spectral.targets import future_band_energy, past_band_energy
from hil.units import DEG_PER_RAD

#: Window of the seed's real-time baseline (section 4.1) and of persistence.
REALTIME_WINDOW_S = 0.14
PERSISTENCE_WINDOW_S = 0.5


@dataclass
class DrivePredictions:
    rows: np.ndarray  # evaluated sample indices
    target: np.ndarray  # (R, 12) model space
    predictions: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (R, 12)


def predict(model: PIGCNN, features: FeatureConfig, record: DriveRecord, rows: np.ndarray,
            batch_size: int = 1024) -> np.ndarray:
    """The model's (R, 12) model-space predictions at ``rows`` of a drive."""
    modes = input_modes(record.imu_accel_mps2, record.imu_rate_radps, features)
    power = power_map(modes, features)
    speed = record.wheel_speed_mps.mean(axis=1).astype(np.float32)
    out = []
    model.eval()
    with torch.no_grad():
        for i in range(0, len(rows), batch_size):
            r = rows[i:i + batch_size]
            maps, energy = feature_maps(power, r, features)
            pred = model(torch.from_numpy(maps), torch.from_numpy(speed[r]),
                         torch.from_numpy(energy))
            out.append(pred.numpy())
    return np.concatenate(out) if out else np.zeros((0, 12), np.float32)


def baseline_inputs_si(record: DriveRecord, features: FeatureConfig) -> np.ndarray:
    """(3, N) IMU-derived channels in SI (m/s², rad/s): what the baselines may look at."""
    modes = input_modes(record.imu_accel_mps2, record.imu_rate_radps, features)
    return modes / np.array([1.0, DEG_PER_RAD, DEG_PER_RAD])[:, None]


def evaluate_drive(record: DriveRecord, models: dict[str, tuple[PIGCNN, FeatureConfig]],
                   stride: int = 5) -> DrivePredictions:
    target = future_band_energy(record.modes(), sample_rate_hz=record.sample_rate_hz)
    first = max(f.history_samples for _, f in models.values()) if models else 0
    valid = target.valid.copy()
    valid[:first] = False
    rows = np.nonzero(valid)[0][::stride]
    result = DrivePredictions(rows=rows, target=to_model_space(target.energy[rows]).reshape(
        len(rows), 12))
    for name, (model, features) in models.items():
        result.predictions[name] = predict(model, features, record, rows)
    some_features = next(iter(models.values()))[1] if models else FeatureConfig()
    observed = baseline_inputs_si(record, some_features)
    for name, window in (("real-time baseline", REALTIME_WINDOW_S),
                         ("persistence", PERSISTENCE_WINDOW_S)):
        past = past_band_energy(observed, sample_rate_hz=record.sample_rate_hz,
                                window_s=window)
        result.predictions[name] = to_model_space(
            np.nan_to_num(past.energy[rows])).reshape(len(rows), 12)
    return result


@dataclass
class Condition:
    track: str
    speed_kmh: float
    mass_kg: float


def evaluate_conditions(
    conditions: Sequence[Condition],
    models: dict[str, tuple[PIGCNN, FeatureConfig]],
    stride: int = 5,
    progress: Callable[[Condition], None] | None = None,
    duration_s: float | None = None,
) -> dict[str, np.ndarray]:
    """Pearson R (conditions, 12) per predictor; ``duration_s`` cuts each run short."""
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    per: dict[str, list[np.ndarray]] = {}
    for cond in conditions:
        scenario = load_scenario(cond.track).with_overrides(
            speed_kmh=cond.speed_kmh, total_mass_kg=cond.mass_kg, duration_s=duration_s)
        preds = evaluate_drive(simulate(scenario), models, stride=stride)
        for name, pred in preds.predictions.items():
            per.setdefault(name, []).append(pearson_per_channel(pred, preds.target))
        if progress is not None:
            progress(cond)
    return {name: np.array(rs) for name, rs in per.items()}
