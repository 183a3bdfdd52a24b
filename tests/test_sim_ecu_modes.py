"""The damper ECU's mode logic: every prediction fault drops preview to skyhook in the
cycle that sees it, preview returns only after a healthy period, a lost IMU goes to the
fail-safe current, an internal fault to 0 A, and every transition is counted."""

from __future__ import annotations

import pytest

from sim_ecu.modes import DamperMode, InputHealth, ModeConfig, ModeManager

CYCLE_S = 0.005


def healthy(now_s: float, **changes) -> InputHealth:
    base = dict(last_valid_prediction_s=now_s, prediction_says_invalid=False,
                last_imu_s=now_s, last_wheel_s=now_s, last_travel_s=now_s)
    return InputHealth(**{**base, **changes})


def run(manager: ModeManager, t0_s: float, t1_s: float, health_at) -> list[tuple[float, object]]:
    """Step every 5 ms from t0 to t1; ``health_at(t)`` gives the inputs; (t, decision)s."""
    out = []
    n = round((t1_s - t0_s) / CYCLE_S)
    for k in range(n):
        t = t0_s + k * CYCLE_S
        out.append((t, manager.step(t, health_at(t))))
    return out


def first_time(decisions, mode: DamperMode) -> float:
    return next(t for t, d in decisions if d.mode is mode)


def test_preview_needs_a_healthy_period_after_start():
    m = ModeManager()
    start = InputHealth(last_imu_s=0.0, last_wheel_s=0.0, last_travel_s=0.0)
    assert m.step(0.0, start).mode is DamperMode.SKYHOOK
    decisions = run(m, 0.005, 2.0, lambda t: healthy(t) if t >= 1.0 else
                    InputHealth(last_imu_s=t, last_wheel_s=t, last_travel_s=t))
    assert first_time(decisions, DamperMode.PREVIEW) == pytest.approx(1.5)
    assert all(d.mode is DamperMode.SKYHOOK for t, d in decisions if t < 1.5 - 1e-9)
    assert all(d.mode is DamperMode.PREVIEW and not d.faults for t, d in decisions if t >= 1.5)


def _in_preview() -> ModeManager:
    m = ModeManager()
    run(m, 0.0, 1.0, healthy)
    assert m.mode is DamperMode.PREVIEW
    return m


def test_stale_predictions_drop_to_skyhook_within_one_cycle():
    m = _in_preview()
    last = 1.0  # no valid prediction after this
    decisions = run(m, 1.0, 1.2, lambda t: healthy(t, last_valid_prediction_s=last))
    dropped = first_time(decisions, DamperMode.SKYHOOK)
    # Stale once more than 50 ms have passed: the first cycle after 1.05 s.
    assert 1.05 - 1e-9 <= dropped <= 1.05 + CYCLE_S + 1e-9
    assert "FaultPredStale" in dict(decisions)[dropped].faults


def test_a_corrupted_prediction_frame_drops_preview_at_once_and_it_returns_later():
    m = _in_preview()
    decisions = run(m, 1.0, 2.0, lambda t: healthy(
        t, last_prediction_e2e_error_s=1.2 if t >= 1.2 else None))
    dropped = first_time(decisions, DamperMode.SKYHOOK)
    assert dropped == pytest.approx(1.2)
    assert "FaultPredE2E" in next(d for t, d in decisions if t == dropped).faults
    # The fault bit holds for the 50 ms window; preview returns 0.5 s after its last cycle.
    last_fault = max(t for t, d in decisions if "FaultPredE2E" in d.faults)
    assert 1.24 <= last_fault <= 1.25 + 1e-9
    back = next(t for t, d in decisions if t > 1.2 and d.mode is DamperMode.PREVIEW)
    assert back == pytest.approx(last_fault + 0.5, abs=1e-9)


def test_an_invalid_status_drops_preview_at_once():
    m = _in_preview()
    decision = m.step(1.0, healthy(1.0, prediction_says_invalid=True))
    assert decision.mode is DamperMode.SKYHOOK and decision.changed
    assert decision.faults == {"FaultPredInvalid"}


@pytest.mark.parametrize("fault", ["lost", "e2e"])
def test_a_lost_or_corrupt_imu_goes_to_the_fail_safe_current(fault):
    m = _in_preview()
    changes = ({"last_imu_s": 0.9} if fault == "lost" else {"last_imu_e2e_error_s": 1.0})
    decision = m.step(1.0, healthy(1.0, **changes))
    assert decision.mode is DamperMode.FAILSAFE
    assert ("FaultImuLost" if fault == "lost" else "FaultImuE2E") in decision.faults
    # The IMU back and predictions healthy throughout: preview again.
    assert m.step(1.1, healthy(1.1)).mode is DamperMode.PREVIEW


@pytest.mark.parametrize("fault", ["lost", "e2e"])
def test_lost_or_corrupt_travel_sensors_go_to_the_fail_safe_current(fault):
    # Without the dampers' travel no semi-active law knows which way a damper can push.
    m = _in_preview()
    changes = ({"last_travel_s": 0.97} if fault == "lost" else
               {"last_travel_e2e_error_s": 1.0})
    decision = m.step(1.0, healthy(1.0, **changes))
    assert decision.mode is DamperMode.FAILSAFE and "FaultActuator" in decision.faults
    assert m.step(1.005, healthy(1.005, last_travel_s=0.985)).mode is DamperMode.PREVIEW


def test_an_internal_fault_is_a_latched_hard_fault():
    m = _in_preview()
    assert m.step(1.0, healthy(1.0, internal_fault=True)).mode is DamperMode.HARD_FAULT
    decisions = run(m, 1.005, 2.0, healthy)
    assert all(d.mode is DamperMode.HARD_FAULT for _, d in decisions)


@pytest.mark.parametrize("requested", [DamperMode.PASSIVE, DamperMode.SKYHOOK])
def test_a_configured_mode_ignores_predictions_but_not_the_imu(requested):
    m = ModeManager(ModeConfig(requested=requested))
    decisions = run(m, 0.0, 1.0, lambda t: healthy(t, prediction_says_invalid=True))
    assert all(d.mode is requested for _, d in decisions)
    assert m.step(1.0, healthy(1.0, last_imu_s=None)).mode is DamperMode.FAILSAFE


def test_transitions_are_counted_with_time_and_reasons():
    m = _in_preview()
    start = m.transition_count
    m.step(1.0, healthy(1.0, prediction_says_invalid=True))
    m.step(1.005, healthy(1.005, last_imu_s=None))
    m.step(1.010, healthy(1.010, prediction_says_invalid=True))
    assert m.transition_count == start + 3
    last3 = m.transitions[-3:]
    assert [(tr.old, tr.new) for tr in last3] == [
        (DamperMode.PREVIEW, DamperMode.SKYHOOK), (DamperMode.SKYHOOK, DamperMode.FAILSAFE),
        (DamperMode.FAILSAFE, DamperMode.SKYHOOK)]
    assert last3[1].time_s == 1.005 and "FaultImuLost" in last3[1].faults
    # No transition while the mode holds.
    m.step(1.015, healthy(1.015, prediction_says_invalid=True))
    assert m.transition_count == start + 3


def test_configuration_is_checked():
    with pytest.raises(ValueError, match="requested mode"):
        ModeConfig(requested=DamperMode.FAILSAFE)
    with pytest.raises(ValueError, match="prediction_timeout_s"):
        ModeConfig(prediction_timeout_s=0.0)
