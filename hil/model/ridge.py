"""A linear ridge baseline on causal band energies: the bar a CNN must clear.

Inputs, all from the first model's causal CWT power map of the IMU (so nothing after t),
each in log(E + floor) (:mod:`hil.model.scores`), for all 12 channels: the mean band
power of the past 0.14 s, of the past 0.5 s, and the **wheelbase term**, the mean over
[t - L/v, min(t, t - L/v + 0.5 s)] (L the wheelbase, v the measured wheel speed): what
the front axle met that the rear axle is about to meet. Plus speed. One ridge per output
channel, in log(E + floor). It is fitted on development roads only (dev_rough and
dev_proving over a grid of speeds and masses, :func:`development_scenarios`), never on a
test track: :func:`check_development` refuses Track A, Track B and anything sharing
their seed or road. Fitted on features with the paper's right-hand buffer it is the
NON-CAUSAL ridge of ``hil eval --protocol paper`` (its inputs then read data after t).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hil.errors import HilError
from hil.model.features import MODE_FEATURE_SCALE, FeatureConfig, band_sums, to_model_space
from hil.model.scores import FLOOR_SI, log_floor
from hil.spectral.targets import future_band_energy

if TYPE_CHECKING:
    from hil.drive import DriveRecord
    from hil.sim.scenario import Scenario

RIDGE = "ridge (wheelbase term)"
DEV_ROADS = ("dev_rough", "dev_proving")
DEV_SPEEDS_KMH = (15.0, 30.0, 60.0, 90.0, 120.0)
DEV_MASSES_KG = (3000.0, 5500.0, 9000.0)
RECENT_WINDOWS_S = (0.14, 0.5)
HORIZON_S = 0.5
SPEED_SCALE_MPS = 30.0
#: Slower than this the wheelbase term reads as if at this speed (L/v stays finite).
MIN_SPEED_MPS = 0.5
FIT_STRIDE = 25  # samples between fitted rows (50 ms)


def check_development(scenarios: Sequence[Scenario]) -> None:
    """Refuse a test track: by name, by seed, or by its road and obstacles."""
    from hil.sim.scenario import which_test_track

    for s in scenarios:
        if (track := which_test_track(s)) is not None:
            raise HilError(f"ridge baseline: {s.name} (seed {s.seed}) is test track {track} "
                           "or shares its seed or road; fit on development roads only")


def development_scenarios(duration_s: float | None = None) -> list[Scenario]:
    from hil.sim.scenario import load_scenario

    return [load_scenario(road).with_overrides(speed_kmh=v, total_mass_kg=m,
                                               duration_s=duration_s)
            for road in DEV_ROADS for v in DEV_SPEEDS_KMH for m in DEV_MASSES_KG]


def _window_means(power_si: np.ndarray, start: np.ndarray, stop: np.ndarray) -> np.ndarray:
    """Mean of (N, 3, 4) power over samples [start, stop] (inclusive, clipped to >= 0)."""
    csum = np.concatenate([np.zeros((1, *power_si.shape[1:])), np.cumsum(power_si, 0)])
    start = np.clip(start, 0, len(power_si) - 1)
    stop = np.clip(np.maximum(stop, start), 0, len(power_si) - 1)
    count = (stop - start + 1)[:, None, None]
    return (csum[stop + 1] - csum[start]) / count


def ridge_lag_samples(speed_mps: np.ndarray, wheelbase_m: float, fs: float) -> np.ndarray:
    """The wheelbase term's delay L/v in samples at each speed (v at least
    :data:`MIN_SPEED_MPS`): how far back the front axle met what the rear one meets now."""
    v = np.maximum(np.asarray(speed_mps, dtype=np.float64), MIN_SPEED_MPS)
    return np.round(wheelbase_m / v * fs).astype(int)


def ridge_features(power: np.ndarray, speed_mps: np.ndarray, wheelbase_m: float,
                   rows: np.ndarray, features: FeatureConfig) -> np.ndarray:
    """(R, 37) inputs at ``rows`` from a causal power map (C, S, N) in feature units."""
    fs = features.sample_rate_hz
    power_si = band_sums(power.astype(np.float64), features) / (MODE_FEATURE_SCALE**2)[:, None]
    rows = np.asarray(rows, dtype=int)
    parts = [log_floor(_window_means(power_si, rows - round(w * fs) + 1, rows))
             for w in RECENT_WINDOWS_S]
    v = np.maximum(speed_mps[rows].astype(np.float64), MIN_SPEED_MPS)
    first = rows - ridge_lag_samples(speed_mps[rows], wheelbase_m, fs)
    last = np.minimum(rows, first + round(HORIZON_S * fs) - 1)  # never past t
    parts.append(log_floor(_window_means(power_si, first, last)))
    flat = [p.reshape(len(rows), 12) for p in parts]
    return np.concatenate(flat + [(v / SPEED_SCALE_MPS)[:, None]], axis=1)


@dataclass(frozen=True)
class RidgeBaseline:
    features: FeatureConfig
    mean: np.ndarray  # (37,)
    scale: np.ndarray  # (37,)
    coef: np.ndarray  # (38, 12): standardised inputs and a bias -> log(E + floor)
    fitted_on: tuple[str, ...]
    alpha: float

    def predict_si(self, x: np.ndarray) -> np.ndarray:
        z = np.column_stack([(x - self.mean) / self.scale, np.ones(len(x))])
        y = (z @ self.coef).reshape(len(x), 3, 4)
        return np.maximum(np.exp(y) - FLOOR_SI, 0.0)

    def predict_model_space(self, power: np.ndarray, speed_mps: np.ndarray,
                            wheelbase_m: float, rows: np.ndarray) -> np.ndarray:
        """(R, 12) in the models' output space, like every other predictor."""
        x = ridge_features(power, speed_mps, wheelbase_m, rows, self.features)
        return to_model_space(self.predict_si(x)).reshape(len(rows), 12).astype(np.float32)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps({
            "kind": "ridge baseline", "features": self.features.as_dict(),
            "mean": self.mean.tolist(), "scale": self.scale.tolist(),
            "coef": self.coef.tolist(), "fitted_on": list(self.fitted_on),
            "alpha": self.alpha, "floor_si": FLOOR_SI.tolist()}, indent=1) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> RidgeBaseline:
        try:
            d = json.loads(Path(path).read_text())
            if d.get("kind") != "ridge baseline":
                raise ValueError("not a ridge baseline file")
            return cls(FeatureConfig.from_dict(d["features"]), np.array(d["mean"]),
                       np.array(d["scale"]), np.array(d["coef"]), tuple(d["fitted_on"]),
                       float(d["alpha"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise HilError(f"{path}: cannot read the ridge baseline ({exc})") from None


def training_rows(record: DriveRecord, features: FeatureConfig
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(inputs, log(E + floor) targets) of one development run, every 50 ms."""
    from hil.model.evaluate import DriveInputs

    target = future_band_energy(record.modes(), sample_rate_hz=record.sample_rate_hz)
    valid = target.valid.copy()
    valid[:features.history_samples] = False
    if features.future_samples:  # a buffered (non-causal) map needs its buffer recorded
        valid[len(valid) - features.future_samples:] = False
    rows = np.nonzero(valid)[0][::FIT_STRIDE]
    inputs = DriveInputs.of(record, features)
    x = ridge_features(inputs.power, inputs.speed_mps, wheelbase_of(record), rows, features)
    return x, log_floor(target.energy[rows].astype(np.float64)).reshape(len(rows), 12)


def wheelbase_of(record: DriveRecord) -> float:
    try:
        return float(record.meta["vehicle"]["wheelbase_m"])  # type: ignore[index]
    except (KeyError, TypeError):
        raise HilError("ridge baseline: the drive does not say its wheelbase "
                       "(meta vehicle.wheelbase_m)") from None


def fit_ridge(scenarios: Sequence[Scenario], features: FeatureConfig, alpha: float = 1.0,
              progress: Callable[[str], None] | None = None) -> RidgeBaseline:
    """Simulate the development runs and fit; refuses a test track before any work."""
    from hil.sim.run import simulate

    check_development(scenarios)
    xs, ys = [], []
    for s in scenarios:
        x, y = training_rows(simulate(s), features)
        xs.append(x)
        ys.append(y)
        if progress is not None:
            progress(s.name)
    x, y = np.concatenate(xs), np.concatenate(ys)
    mean, scale = x.mean(axis=0), np.maximum(x.std(axis=0), 1e-9)
    z = np.column_stack([(x - mean) / scale, np.ones(len(x))])
    penalty = alpha * np.eye(z.shape[1])
    penalty[-1, -1] = 0.0  # the bias is not shrunk
    coef = np.linalg.solve(z.T @ z + penalty, z.T @ y)
    labels = tuple(f"{s.name} {s.speed.points[0][1]:g} km/h {s.total_mass_kg:g} kg"
                   for s in scenarios)
    return RidgeBaseline(features, mean, scale, coef, labels, alpha)
