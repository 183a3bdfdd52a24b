"""The silent baseline (hil.model.flat_road): which rows are flat, false-trigger rates."""

from __future__ import annotations

import numpy as np
import pytest

from hil.drive import DriveEvent
from hil.model.evaluate import Condition, ConditionResult, DrivePredictions
from hil.model.features import to_model_space
from hil.model.flat_road import TRIGGER_LEVEL_SI, flat_road_stats, flat_rows, trigger_levels


def drive(predictions: dict[str, np.ndarray]) -> DrivePredictions:
    t = np.arange(0, 30, 0.1)
    quiet = to_model_space(np.full((len(t), 3, 4), 1e-4)).reshape(-1, 12)
    return DrivePredictions(rows=np.arange(len(t)), target=quiet.astype(np.float32),
                            predictions=predictions, time_s=t,
                            realised=quiet.astype(np.float32),
                            events=[DriveEvent(5.0, "bump", "both"),
                                    DriveEvent(20.0, "pothole", "both")])


def test_flat_rows_keep_clear_of_every_obstacle_both_ways() -> None:
    d = drive({})
    flat = dict(zip(np.round(d.time_s, 1), flat_rows(d), strict=True))
    # Clear: t + 0.5 s horizon + 0.5 s margin before the bump, and 3 s of settling after.
    assert flat[3.9] and not flat[4.1]
    assert not flat[7.9] and flat[8.1]
    assert flat[18.9] and not flat[19.1] and not flat[22.9] and flat[23.1]


def test_false_triggers_count_predictions_above_the_level_while_the_truth_is_quiet() -> None:
    n = 300
    loud = np.repeat(to_model_space(np.repeat(3 * TRIGGER_LEVEL_SI[:, None], 4, 1))[None],
                     n, 0).reshape(n, 12)
    honest = drive({})
    honest.predictions = {"honest": honest.target.copy(), "jumpy": loud.astype(np.float32)}
    stats = flat_road_stats([ConditionResult(Condition("t", 30, 5500), honest, True)])
    assert stats is not None and stats.rows == flat_rows(honest).sum()
    assert stats.any_false_trigger_rate == {"honest": 0.0, "jumpy": 1.0}
    np.testing.assert_allclose(stats.mean_energy["jumpy"][:4], 0.3, rtol=1e-5)
    np.testing.assert_allclose(stats.truth_mean_energy, 1e-4, rtol=1e-4)
    assert trigger_levels()[0] == pytest.approx(np.log1p(0.1))


def test_rough_roads_have_no_flat_stretches() -> None:
    d = drive({"x": np.zeros((300, 12), np.float32)})
    assert flat_road_stats([ConditionResult(Condition("t", 30, 5500), d, False)]) is None
