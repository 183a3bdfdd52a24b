"""Evaluation plumbing: rows, units of the baselines, the per-condition table."""

from __future__ import annotations

import numpy as np
import torch

from hil.drive import DriveRecord
from hil.model.evaluate import Condition, evaluate_conditions, evaluate_drive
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


def test_persistence_of_a_stationary_signal_equals_the_target() -> None:
    torch.manual_seed(0)
    models = {"net": (PIGCNN(), FeatureConfig())}
    result = evaluate_drive(stationary_drive(), models, stride=10)
    assert len(result.rows) > 50
    assert result.rows.min() >= FeatureConfig().history_samples
    assert set(result.predictions) == {"net", "real-time baseline", "persistence"}
    for pred in result.predictions.values():
        assert pred.shape == result.target.shape == (len(result.rows), 12)
        assert np.all(np.isfinite(pred))
    # Same signal in the IMU and the truth, stationary: the past 0.5 s predicts the next
    # 0.5 s, in the model's output space, within 2 % (units of baselines and targets agree).
    persistence, target = result.predictions["persistence"], result.target
    loud = target > 0.05
    np.testing.assert_allclose(persistence[loud], target[loud], rtol=0.02)
    # The channels the tones live in are the loud ones: heave 3-8, pitch 0-3, roll 8-15 Hz.
    assert loud[:, 1].all() and loud[:, 4].all() and loud[:, 10].all()


def test_conditions_give_one_r_row_each() -> None:
    torch.manual_seed(0)
    models = {"net": (PIGCNN(), FeatureConfig())}
    conds = [Condition("track_b", 60.0, 5500.0)]
    r = evaluate_conditions(conds, models, stride=10, duration_s=8.0)
    assert set(r) == {"net", "real-time baseline", "persistence"}
    assert r["persistence"].shape == (1, 12)
    # Bilateral Track B: heave is excited, so its R values exist.
    assert np.all(np.isfinite(r["persistence"][0, :4]))
