"""Sensor faults in well-formed frames: dropouts, a stuck or saturated IMU, a stream at half
rate, jumps of the time stamps. Each is flagged in the status frame of the first cycle at
which it can be told from a working sensor (the check's own limit), and the prediction comes
back by itself one window after the fault ends.

The harness (seven seconds of Track B on a recorded bus, lockstep clock):
tests/daemon_faults.py.
"""

from __future__ import annotations

import can
import pytest

from hil.canbus import e2e
from hil.canbus.bus_facts import Reason
from hil.canbus.codec import Decoded
from tests.daemon_faults import (
    CODEC,
    CONTRACT,
    CYCLE_S,
    DATA_END_S,
    EPS,
    FAULT_S,
    ID,
    SteppedClockBus,
    assert_flags_and_recovers,
    assert_one_more_restart,
    assert_survived,
    at,
    clone,
    fixtures,
    run_daemon,
)

clean_frames, runner, window_s, baseline = fixtures()

IMU_PERIOD_S = 0.002
IMU = ("ImuAccel", "ImuRate")


def with_values(msg: can.Message, **values: float) -> can.Message:
    """``msg`` with some physical values changed, its counter kept and its CRC right: a
    frame only the values can tell from a good one."""
    decoded = CODEC.decode(msg)
    assert isinstance(decoded, Decoded)
    spec = CONTRACT.message(decoded.name)
    phys = {**decoded.values, **values, spec.crc_signal: 0,
            spec.counter_signal: decoded.counter}
    raw = CONTRACT.cantools_message(decoded.name).encode(phys, scaling=True, strict=False)
    out = clone(msg, data=bytes(e2e.protect(raw, decoded.counter, spec.data_ids)))
    assert isinstance(CODEC.decode(out), Decoded)
    return out


def freeze(frames: list[can.Message], names: tuple[str, ...], t0_s: float, t1_s: float,
           signals: tuple[str, ...] | None = None) -> list[can.Message]:
    """Frames of ``names`` stamped in [t0, t1) repeat the values of the one at t0 (all of
    them, or only ``signals``)."""
    out = list(frames)
    for name in names:
        held = CODEC.decode(out[at(out, name, t0_s)]).values
        keep = {s: held[s] for s in (signals or held)}
        fid = ID[name]
        for i, m in enumerate(out):
            if m.arbitration_id == fid and t0_s - EPS <= m.timestamp < t1_s - EPS:
                out[i] = with_values(m, **keep)
    return out


def stretch(frames: list[can.Message], names: tuple[str, ...], t0_s: float,
            factor: float = 2.0) -> list[can.Message]:
    """From ``t0`` on, ``names`` are sent by a sensor whose clock runs ``factor`` times
    slower: each frame (counter unchanged) comes ``factor`` times as late after t0; those
    that would come after the data ends are gone."""
    ids = {ID[n] for n in names}
    out = []
    for m in frames:
        if m.arbitration_id in ids and m.timestamp >= t0_s - EPS:
            t = t0_s + factor * (m.timestamp - t0_s)
            if t < DATA_END_S - EPS:
                out.append(clone(m, timestamp=t))
        else:
            out.append(m)
    return out


def drop(frames: list[can.Message], names: tuple[str, ...], t0_s: float, t1_s: float
         ) -> list[can.Message]:
    ids = {ID[n] for n in names}
    return [m for m in frames
            if not (m.arbitration_id in ids and t0_s - EPS <= m.timestamp < t1_s - EPS)]


def first_flagged(run, reason: Reason, after_s: float):
    return next(s for s in run.cycles if s.t > after_s and reason.value in s.reasons)


def assert_no_frame_lost(run) -> None:
    """Every input frame the bus carried was stored or counted: none vanished."""
    d = run.daemon
    assert d.listener.received == sum(d.store.stored.values()) + sum(
        d.store.fault_counts.values()) - d.store.fault_counts.get("ring_overflow", 0)


# --------------------------------------------------------------------------- stuck
ACCEL_AXES = ("AccelX_mps2", "AccelY_mps2", "AccelZ_mps2")


@pytest.mark.parametrize(("names", "signals", "limit"), [
    (IMU, None, "stuck_limit_ms"),  # the whole IMU
    (("ImuAccel",), ACCEL_AXES, "stuck_limit_ms"),  # the accelerometer
    (("ImuAccel",), ("AccelZ_mps2",), "stuck_axis_limit_ms"),  # one axis
], ids=["whole-imu", "accelerometer", "one-axis"])
def test_stuck_imu(runner, clean_frames, window_s, baseline, names, signals, limit):
    stuck_s = 0.3
    run = run_daemon(runner, freeze(clean_frames, names, FAULT_S, FAULT_S + stuck_s, signals))
    assert_survived(run)
    limit_s = getattr(run.daemon.config, limit) * 1e-3
    # The value at FAULT_S is the first of the run; the last one needed comes a limit less
    # one sample later.
    detect_s = FAULT_S + limit_s - IMU_PERIOD_S
    end_s = FAULT_S + stuck_s
    assert_flags_and_recovers(run, detect_s, Reason.INPUT_STUCK, window_s,
                              recover_after_s=end_s - detect_s + window_s, latched=False)
    during = [s for s in run.cycles if detect_s < s.t < end_s]
    assert len(during) >= 5 and all(Reason.INPUT_STUCK.value in s.reasons for s in during)
    c = run.daemon.predictor.counters
    assert c.faults == {"stuck": 1}  # one episode, however many cycles it lasted
    assert not run.daemon.receiver.rejects  # every frame itself was sound
    assert_no_frame_lost(run)


# ----------------------------------------------------------------------- saturated
def test_saturated_sample(runner, clean_frames, window_s, baseline):
    frames = list(clean_frames)
    i = at(frames, "ImuAccel", FAULT_S)
    frames[i] = with_values(frames[i], AccelZ_mps2=156.905)  # the 16 g rail, in range
    run = run_daemon(runner, frames)
    assert_survived(run)
    assert_flags_and_recovers(run, FAULT_S, Reason.INPUT_SATURATED, window_s)
    assert run.daemon.predictor.counters.faults == {"saturated": 1}
    assert not run.daemon.receiver.rejects
    assert_one_more_restart(run, baseline)


def test_configured_full_scale(runner, clean_frames, window_s, baseline):
    # A part with a 100 m/s² rail: the DBC's range says nothing about it.
    frames = list(clean_frames)
    i = at(frames, "ImuAccel", FAULT_S)
    frames[i] = with_values(frames[i], AccelX_mps2=-100.0)
    run = run_daemon(runner, frames, accel_full_scale_mps2=100.0)
    assert_flags_and_recovers(run, FAULT_S, Reason.INPUT_SATURATED, window_s)
    unset = run_daemon(runner, frames)
    assert not unset.daemon.predictor.counters.faults  # within the default ±16 g
    # Track B's bumps reach 87.7 m/s² vertically: an 8 g part would clip them, and that
    # is flagged where it happens.
    eight_g = run_daemon(runner, list(clean_frames), accel_full_scale_mps2=78.45)
    assert eight_g.daemon.predictor.counters.faults["saturated"] >= 1


# -------------------------------------------------------------------------- timing
def test_imu_at_half_rate(runner, clean_frames, window_s):
    run = run_daemon(runner, stretch(clean_frames, IMU, FAULT_S))
    assert_survived(run)
    # Each of the last 8 intervals twice as long, and the span of the last 16 more than
    # 1.5 times what the counter says: 8 stretched intervals reach it (16 + 8 = 1.5 x 16,
    # in floating point on either side), 9 pass it.
    assert run.daemon.predictor.timing["ImuAccel"].config.intervals == 8
    detect_s = FAULT_S + 8 * 2 * IMU_PERIOD_S
    before = [s for s in run.cycles if s.t < detect_s]
    assert before[-1].valid
    first = first_flagged(run, Reason.INPUT_TIMING, FAULT_S)
    assert 0 <= first.t - detect_s <= 2 * IMU_PERIOD_S + CYCLE_S + EPS and not first.valid
    assert all(Reason.INPUT_TIMING.value in s.reasons and not s.valid
               for s in run.cycles if first.t <= s.t < DATA_END_S)
    assert run.daemon.predictor.counters.faults == {"timing_ImuAccel": 1, "timing_ImuRate": 1}
    assert_no_frame_lost(run)


def test_wheel_speeds_at_half_rate(runner, clean_frames, window_s, baseline):
    run = run_daemon(runner, stretch(clean_frames, ("WheelSpeeds",), FAULT_S))
    assert_survived(run)
    wheel_period_s = 0.010
    detect_s = FAULT_S + 8 * 2 * wheel_period_s  # as for the IMU: 8 or 9 stretched
    first = first_flagged(run, Reason.INPUT_TIMING, FAULT_S)
    assert 0 <= first.t - detect_s <= 2 * wheel_period_s + CYCLE_S + EPS
    assert [s for s in run.cycles if s.t < detect_s][-1].valid
    assert run.daemon.predictor.counters.faults == {"timing_WheelSpeeds": 1}
    # Wheel speeds 20 ms apart are not stale (timeout 50 ms), and the IMU window stays.
    assert Reason.STALE_INPUT.value not in first.reasons
    restarts = run.daemon.predictor.counters.window_restarts
    assert restarts == baseline.daemon.predictor.counters.window_restarts


class JumpedClockBus(SteppedClockBus):
    step_s = -0.5  # the stamps jump 0.5 s ahead (a realtime clock stepped forward)


def test_time_stamps_jump_forward(runner, clean_frames, window_s, baseline):
    def jumped_wall(clock):
        return lambda: clock.now() + 0.5 * (clock.now() >= FAULT_S)

    run = run_daemon(runner, list(clean_frames), bus_type=JumpedClockBus, wall_of=jumped_wall)
    assert_survived(run)
    # Flagged at once (the stamps outran the arrivals), the reason held a window.
    assert_flags_and_recovers(run, FAULT_S, Reason.INPUT_TIMING, window_s)
    assert run.daemon.predictor.counters.faults == {
        "timing_ImuAccel": 1, "timing_ImuRate": 1, "timing_WheelSpeeds": 1}
    assert_no_frame_lost(run)


# ------------------------------------------------------------------------- dropouts
def test_one_imu_stream_stops(runner, clean_frames, window_s, baseline):
    gap_s = 0.064  # a multiple of the counter modulo: no counter jump when it returns
    run = run_daemon(runner, drop(clean_frames, ("ImuAccel",), FAULT_S, FAULT_S + gap_s))
    assert_survived(run)
    stale_s = FAULT_S - IMU_PERIOD_S + run.daemon.config.imu_gap_limit_ms * 1e-3
    resume_s = FAULT_S + gap_s
    assert_flags_and_recovers(run, stale_s, Reason.STALE_INPUT, window_s,
                              recover_after_s=resume_s - stale_s + window_s, latched=False)
    assert not run.daemon.predictor.counters.faults  # a silence is no frame fault
    # The ImuRate halves without a partner were dropped, not paired with later ones.
    assert run.daemon.predictor.counters.samples == baseline.daemon.predictor.counters.samples - 32


def test_wheel_speeds_stop(runner, clean_frames, window_s, baseline):
    gap_s = 0.16  # 16 frames: the alive counter goes on without a jump when they return
    run = run_daemon(runner, drop(clean_frames, ("WheelSpeeds",), FAULT_S, FAULT_S + gap_s))
    assert_survived(run)
    last_s = FAULT_S - 0.010
    stale_s = last_s + run.daemon.config.wheel_timeout_ms * 1e-3
    before = [s for s in run.cycles if s.t < stale_s]
    assert before[-1].valid
    first = first_flagged(run, Reason.STALE_INPUT, FAULT_S)
    assert 0 <= first.t - stale_s <= CYCLE_S + EPS and not first.valid
    # Back with the first wheel frame: the IMU window was never interrupted.
    resume_s = FAULT_S + gap_s
    back = next(s for s in run.cycles if s.t > stale_s and s.valid)
    assert 0 <= back.t - resume_s <= CYCLE_S + EPS
    assert all(Reason.STALE_INPUT.value in s.reasons for s in run.cycles
               if first.t <= s.t < back.t)


def test_all_inputs_stop(runner, clean_frames, window_s, baseline):
    gap_s = 0.064
    run = run_daemon(runner, drop(clean_frames, (*IMU, "WheelSpeeds"), FAULT_S,
                                  FAULT_S + gap_s))
    assert_survived(run)
    stale_s = FAULT_S - IMU_PERIOD_S + run.daemon.config.imu_gap_limit_ms * 1e-3
    resume_s = FAULT_S + gap_s
    assert_flags_and_recovers(run, stale_s, Reason.STALE_INPUT, window_s,
                              recover_after_s=resume_s - stale_s + window_s, latched=False)
    assert_one_more_restart(run, baseline)
