"""Scores in stated spaces: the sensor floor, the fraction of the ceiling, the report."""

from __future__ import annotations

import math

import numpy as np

from hil.model.ceiling import CEILING
from hil.model.evaluate import Condition, ConditionResult, DrivePredictions
from hil.model.features import to_model_space
from hil.model.report import stated_scores
from hil.model.scores import FLOOR_SI, fraction_of_ceiling, sensor_floor_si
from hil.sim.sensors import SensorConfig
from hil.spectral.cwt import CwtConfig
from hil.spectral.targets import modes_band_power


def test_the_floor_is_the_band_power_of_the_imu_noise() -> None:
    sensors = SensorConfig()
    rng = np.random.default_rng(0)
    n = 60 * 500
    noise = np.stack([rng.normal(0, sensors.accel_noise_mps2, n),
                      rng.normal(0, math.radians(sensors.gyro_noise_dps), n),
                      rng.normal(0, math.radians(sensors.gyro_noise_dps), n)])
    k = CwtConfig().coi_samples()
    measured = modes_band_power(noise, CwtConfig())[..., k:-k].mean(axis=-1)
    # The CWT's bands overlap a little at their edges: within 12 % (measured).
    np.testing.assert_allclose(measured, sensor_floor_si(sensors), rtol=0.15)
    assert 2e-5 < FLOOR_SI[0, 0] < 3e-5  # heave 0.5-3 Hz: 0.05² x 2.5 / 250 m²/s⁴


def test_fraction_of_the_ceiling() -> None:
    assert math.isclose(fraction_of_ceiling(0.6, 0.8), 0.75)
    assert math.isnan(fraction_of_ceiling(0.6, float("nan")))
    assert math.isnan(fraction_of_ceiling(0.6, 0.0))


def _result(speed_kmh: float, seed: int) -> ConditionResult:
    rng = np.random.default_rng(seed)
    truth = 10.0 ** rng.uniform(-4, 1, (200, 3, 4))
    noisy = truth * 10.0 ** rng.normal(0, 0.5, truth.shape)
    drive = DrivePredictions(rows=np.arange(200), target=to_model_space(truth).reshape(200, 12))
    drive.predictions = {"perfect": drive.target.copy(),
                         "noisy": to_model_space(noisy).reshape(200, 12)}
    drive.ceiling_at = np.arange(0, 200, 2)
    drive.ceiling_si = np.sqrt(truth * noisy)[::2]  # between the two
    return ConditionResult(Condition("t", speed_kmh, 5500.0), drive, smooth_road=True)


def test_stated_scores_by_speed_and_as_fractions() -> None:
    scores = stated_scores([_result(30.0, 1), _result(60.0, 2), _result(60.0, 3)])
    assert scores["ceiling"] == CEILING
    for space in ("log_floor", "linear"):
        s = scores[space]
        assert set(s["by_speed"]["noisy"]) == {"30", "60"}
        # float32 round trip of the model space: 1 to 1e-6
        assert abs(s["mean_r"]["perfect"] - 1.0) < 1e-5
        ceiling = s["mean_r"][CEILING]
        assert s["mean_r"]["noisy"] < ceiling < 1.0
        assert s["fraction_of_ceiling"]["noisy"] == s["mean_r"]["noisy"] / ceiling
        by = s["by_speed"]["noisy"]["60"] / s["by_speed"][CEILING]["60"]
        assert s["fraction_of_ceiling_by_speed"]["noisy"]["60"] == by
        # 60 km/h is the mean of its two conditions
        per = np.nanmean(np.array(s["pearson_r_by_condition"]["noisy"]), axis=1)
        assert math.isclose(s["by_speed"]["noisy"]["60"], per[1:].mean())
