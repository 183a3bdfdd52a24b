"""The ECU's receive side with its mode logic: stale, corrupted and invalid predictions each
drop preview to skyhook within one 5 ms control cycle; a lost IMU goes to the fail-safe."""

from __future__ import annotations

import can
import numpy as np
import pytest

from hil.canbus.bus_facts import TRAVEL_SIGNALS
from hil.canbus.codec import Packer
from hil.canbus.receiver import FrameReceiver
from hil.clock import ManualClock
from sim_ecu.inputs import EcuListener
from sim_ecu.modes import DamperMode, ModeManager
from tests.ecu_traffic import CODEC, ENERGY_DB, traffic

ECU_CYCLE_S = 0.005


def run(messages: list[can.Message], t_end_s: float):
    """Deliver frames at their times; step the mode logic every 5 ms. (t, decision)s."""
    clock = ManualClock(0.0)
    listener = EcuListener(FrameReceiver(CODEC), clock, wall=clock.now)
    modes = ModeManager()
    decisions, i = [], 0
    for k in range(round(t_end_s / ECU_CYCLE_S)):
        t = k * ECU_CYCLE_S
        while i < len(messages) and messages[i].timestamp <= t:
            clock.sleep_until(messages[i].timestamp)
            listener.on_message_received(messages[i])
            i += 1
        clock.sleep_until(t)
        decisions.append((t, modes.step(t, listener.health())))
    return listener, modes, decisions


def first(decisions, mode, after_s=0.0):
    return next(t for t, d in decisions if t > after_s and d.mode is mode)


def test_healthy_predictions_reach_preview_and_carry_their_energies():
    listener, _, decisions = run(traffic(2.0), 2.0)
    assert first(decisions, DamperMode.PREVIEW) == pytest.approx(0.5, abs=0.011)
    assert all(d.mode is DamperMode.PREVIEW for t, d in decisions if t > 0.52)
    np.testing.assert_allclose(listener.latest.energy_db, ENERGY_DB, atol=0.026)
    assert listener.latest.horizon_ms == 500.0
    assert listener.latest.gate == pytest.approx(0.5, abs=0.004)
    assert listener.predictions_valid >= 199 and listener.predictions_invalid == 0


def test_stale_predictions_drop_to_skyhook_within_one_cycle():
    _, _, decisions = run(traffic(2.0, predictions_until_s=1.0), 2.0)
    last_frame_s = 0.991  # the last prediction set, sent at 0.99 s + 1 ms
    dropped = first(decisions, DamperMode.SKYHOOK, after_s=0.9)
    assert last_frame_s + 0.050 <= dropped <= last_frame_s + 0.050 + ECU_CYCLE_S + 1e-9
    assert "FaultPredStale" in dict(decisions)[dropped].faults


def test_a_corrupted_prediction_frame_drops_to_skyhook_in_the_next_cycle():
    listener, _, decisions = run(traffic(3.0, corrupt_at_s=1.0), 3.0)
    dropped = first(decisions, DamperMode.SKYHOOK, after_s=0.9)
    assert 1.001 <= dropped <= 1.001 + ECU_CYCLE_S
    assert "FaultPredE2E" in dict(decisions)[dropped].faults
    assert listener.store.fault_counts["bad_crc"] == 1
    # Back to preview after the fault window and a healthy half second.
    back = first(decisions, DamperMode.PREVIEW, after_s=dropped)
    assert 1.5 < back < 1.6


def test_an_invalid_status_drops_to_skyhook_in_the_next_cycle():
    _, _, decisions = run(traffic(2.0, invalid_from_s=1.0), 2.0)
    dropped = first(decisions, DamperMode.SKYHOOK, after_s=0.9)
    assert 1.001 <= dropped <= 1.001 + ECU_CYCLE_S
    assert "FaultPredInvalid" in dict(decisions)[dropped].faults
    assert all(d.mode is DamperMode.SKYHOOK for t, d in decisions if t >= dropped)


def test_a_lost_imu_goes_to_the_fail_safe_current():
    _, modes, decisions = run(traffic(2.0, imu_until_s=1.0), 2.0)
    failsafe = first(decisions, DamperMode.FAILSAFE, after_s=0.9)
    assert 0.998 + 0.020 <= failsafe <= 0.998 + 0.020 + ECU_CYCLE_S + 1e-9
    assert [tr.new for tr in modes.transitions][-1] is DamperMode.FAILSAFE


def test_travel_frames_are_kept_two_deep_in_metres():
    clock = ManualClock(0.0)
    listener = EcuListener(FrameReceiver(CODEC), clock, wall=clock.now)
    packer = Packer(CODEC)
    for k, mm in enumerate((5.0, 7.5, -12.25)):
        clock.sleep_until(k * 0.005)
        values = dict(zip(TRAVEL_SIGNALS, (mm, -mm, 0.0, 100.0), strict=True))
        listener.on_message_received(packer.pack("SuspensionTravel", values,
                                                 timestamp=k * 0.005).message)
    old, new = listener.take().travel
    assert (old.frame_time_s, new.frame_time_s) == pytest.approx((0.005, 0.010))
    np.testing.assert_allclose(old.travel_m, [0.0075, -0.0075, 0.0, 0.1], atol=2.5e-5)
    np.testing.assert_allclose(new.travel_m, [-0.01225, 0.01225, 0.0, 0.1], atol=2.5e-5)
