"""Evaluation plumbing: rows, units of the baselines, the per-condition table."""

from __future__ import annotations

import numpy as np
import torch

from hil.drive import DriveRecord
from hil.model.evaluate import (
    Condition,
    evaluate_conditions,
    evaluate_drive,
    pearson_by_condition,
)
from hil.model.features import FeatureConfig
from hil.model.network import PIGCNN
from hil.units import GRAVITY_MPS2


def stationary_drive(seconds: float = 12.0) -> DriveRecord:
    """IMU and truth carry the same steady 5 Hz heave, 2 Hz pitch and 10 Hz roll."""
    fs = 500.0
    t = np.arange(int(seconds * fs)) / fs
    heave = 1.5 * np.sin(2 * np.pi * 5 * t)
    pitch = 0.02 * np.sin(2 * np.pi * 2 * t)
    roll = 0.01 * np.sin(2 * np.pi * 10 * t)
    accel = np.column_stack([np.zeros_like(t), np.zeros_like(t), GRAVITY_MPS2 + heave])
    rate = np.column_stack([roll, pitch, np.zeros_like(t)])
    n = len(t)
    return DriveRecord(fs, t, accel, rate, np.full((n, 4), 15.0), np.full(n, 15.0),
                       heave, pitch, roll)


def test_causal_baselines_are_steady_and_in_the_right_bands() -> None:
    torch.manual_seed(0)
    models = {"net": (PIGCNN(), FeatureConfig())}
    result = evaluate_drive(stationary_drive(), models, stride=10)
    assert len(result.rows) > 50
    assert result.rows.min() >= FeatureConfig().history_samples
    assert set(result.predictions) == {"net", "real-time baseline", "persistence"}
    for pred in result.predictions.values():
        assert pred.shape == result.target.shape == (len(result.rows), 12)
        assert np.all(np.isfinite(pred))
    # A stationary signal: the causal baselines are steady, and loud exactly where the
    # truth is (heave 3-8, pitch 0-3, roll 8-15 Hz).
    loud = result.target > 0.05
    assert loud[:, 1].all() and loud[:, 4].all() and loud[:, 10].all()
    for name in ("persistence", "real-time baseline"):
        pred = result.predictions[name]
        for ch in (1, 4, 10):
            # A truncated (one-sided) wavelet is no longer analytic: |W|² ripples at 2f.
            # Over the 0.14 s window the 2 Hz pitch tone keeps a 3.5 % ripple.
            assert pred[:, ch].std() < 0.05 * pred[:, ch].mean(), (name, ch)
            # Louder than every channel of its mode that carries no tone.
            mode = ch // 4
            others = [c for c in range(4 * mode, 4 * mode + 4) if not loud[0, c]]
            assert all(pred[:, ch].mean() > 3 * pred[:, c].mean() for c in others)


def test_baselines_do_not_see_the_future() -> None:
    drive = stationary_drive()
    burst = drive.imu_accel_mps2.copy()
    burst[4000:, 2] += 5.0 * np.sin(2 * np.pi * 12 * np.arange(len(burst) - 4000) / 500)
    later = DriveRecord(500.0, drive.time_s, burst, drive.imu_rate_radps,
                        drive.wheel_speed_mps, drive.vehicle_speed_mps,
                        drive.heave_accel_mps2, drive.pitch_rate_radps, drive.roll_rate_radps)
    models = {"net": (PIGCNN(), FeatureConfig())}
    a = evaluate_drive(drive, models, stride=10)
    b = evaluate_drive(later, models, stride=10)
    before = a.rows < 4000
    for name in ("net", "real-time baseline", "persistence"):
        np.testing.assert_allclose(a.predictions[name][before], b.predictions[name][before],
                                   rtol=1e-4, atol=1e-6)
        assert not np.allclose(a.predictions[name][~before], b.predictions[name][~before])


def test_conditions_give_one_r_row_each() -> None:
    torch.manual_seed(0)
    models = {"net": (PIGCNN(), FeatureConfig())}
    conds = [Condition("track_b", 60.0, 5500.0)]
    results = evaluate_conditions(conds, models, stride=10, duration_s=14.0)
    assert results[0].smooth_road and results[0].drive.truth == "body"
    # The bump at 100 m and the pothole at 200 m, each crossed by both axles.
    assert [(e.kind, e.axle) for e in results[0].drive.events] == [
        ("bump", "front"), ("bump", "rear"), ("pothole", "front"), ("pothole", "rear")]
    r = pearson_by_condition(results)
    assert set(r) == {"net", "real-time baseline", "persistence"}
    assert r["persistence"].shape == (1, 12)
    # Bilateral Track B: heave and pitch are excited, so their R values exist; the body
    # does not roll at all, and a correlation with a constant is NaN, not noise.
    assert np.all(np.isfinite(r["persistence"][0, :8]))
    assert np.all(np.isnan(r["persistence"][0, 8:]))
    # The realised power peaks after the first contact (6 s in at 60 km/h).
    d = results[0].drive
    assert 6.0 < d.time_s[np.argmax(d.realised[:, 1])] < 7.0
