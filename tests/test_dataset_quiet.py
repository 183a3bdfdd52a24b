"""The plan's quiet runs: appended, so the seed's runs stay as they were."""

from __future__ import annotations

import pytest

from hil.dataset.plan import QUIET, DatasetPlan, plan_runs


def test_quiet_runs_are_appended_and_leave_the_other_runs_unchanged():
    plain = plan_runs(DatasetPlan(runs=12))
    quiet = plan_runs(DatasetPlan(runs=12, quiet_runs=6))
    assert len(plain) == 12 and len(quiet) == 18
    assert [(s.scenario, s.split) for s in quiet[:12]] == [(s.scenario, s.split) for s in plain]
    extra = quiet[12:]
    assert {s.category for s in extra} == {QUIET}
    assert all(not s.scenario.obstacles for s in extra)
    assert {s.scenario.road_class for s in extra} == {None, "A"}
    assert any(s.split == "val" for s in extra) and any(s.split == "train" for s in extra)


def test_quiet_plan_fields_are_checked():
    with pytest.raises(ValueError):
        DatasetPlan(quiet_runs=-1)
    with pytest.raises(ValueError):
        DatasetPlan(quiet_steady_keep=0.0)


def test_the_speed_and_mass_envelope_is_drawn_from_and_checked():
    runs = plan_runs(DatasetPlan(runs=30, speed_kmh=(10.0, 130.0),
                                 total_mass_kg=(3000.0, 9000.0)))
    speeds = [v for s in runs for _, v in s.scenario.speed.points]
    masses = [s.scenario.total_mass_kg for s in runs]
    assert 10.0 <= min(speeds) < 30.0 and 100.0 < max(speeds) <= 130.0
    assert 3000.0 <= min(masses) < 4500.0 and 6500.0 < max(masses) <= 9000.0
    with pytest.raises(ValueError, match="speed_kmh must be a range"):
        DatasetPlan(speed_kmh=(130.0, 10.0))
    with pytest.raises(ValueError, match="total_mass_kg must be a range"):
        DatasetPlan(total_mass_kg=(500.0, 9000.0))
