"""Input faults on a recorded bus: the daemon survives, flags, recovers and counts.

Seven seconds of Track B sensor traffic, one fault injected per case into a copy of the
frames, the daemon run over it in lockstep (the harness: tests/daemon_faults.py).
"""

from __future__ import annotations

import math

import can
import pytest

from hil.canbus import e2e
from hil.canbus.bus_facts import PredictorState, Reason
from hil.canbus.codec import RejectKind
from tests.daemon_faults import (
    CODEC,
    CONTRACT,
    CYCLE_S,
    DATA_END_S,
    FAULT_S,
    HEAVE_SIGNALS,
    SIM_S,
    START_S,
    SteppedClockBus,
    assert_flags_and_recovers,
    assert_one_fault,
    assert_one_more_restart,
    assert_same_predictions,
    assert_survived,
    at,
    clone,
    drop_imu,
    fixtures,
    run_daemon,
)

clean_frames, runner, window_s, baseline = fixtures()


# ------------------------------------------------------------------------------ cases
def test_baseline_clean_run(baseline, window_s):
    assert_survived(baseline)
    c = baseline.daemon.predictor.counters
    assert not c.faults and not c.ignored and not baseline.daemon.receiver.rejects
    assert c.samples == round(SIM_S * 500) and c.samples_filled == 0
    # Valid from one window after the first sample to the end.
    first_valid = next(s for s in baseline.cycles if s.valid)
    assert first_valid.t - START_S == pytest.approx(window_s, abs=2 * CYCLE_S)
    assert all(s.valid for s in baseline.cycles if first_valid.t <= s.t < DATA_END_S)
    # The traffic ends 2 ms before DATA_END_S: stale from 20 ms after that on.
    tail = [s for s in baseline.cycles if s.t > DATA_END_S - 0.002 + 0.020]
    assert tail and all(Reason.STALE_INPUT.value in s.reasons for s in tail)


def test_final_frames_say_stopping(baseline):
    last = baseline.statuses[-1]
    assert not last.valid and last.reasons == {Reason.STOPPING.value}
    assert all(Reason.STOPPING.value not in s.reasons for s in baseline.cycles)
    assert last.heave.not_available == HEAVE_SIGNALS
    t_final, final = baseline.heartbeats[-1]
    assert final.values["PredictorState"] == PredictorState.STOPPING
    assert t_final == last.t  # sent with the final status, after the last cycle
    assert t_final >= baseline.cycles[-1].t
    # Earlier heartbeats: Starting until the first valid cycle, Running while valid, and
    # Degraded once the traffic has stopped (invalid after having been valid).
    first_valid = next(s.t for s in baseline.cycles if s.valid)
    stale_s = DATA_END_S - 0.002 + 0.020
    expected = [(PredictorState.STARTING if t < first_valid else
                 PredictorState.RUNNING if t < stale_s else PredictorState.DEGRADED)
                for t, _ in baseline.heartbeats[:-1]]
    assert [h.values["PredictorState"] for _, h in baseline.heartbeats[:-1]] == expected
    assert {PredictorState.STARTING, PredictorState.RUNNING} <= set(expected)
    # Every 100 ms (every 10th cycle).
    assert len(baseline.heartbeats) - 1 == math.ceil(len(baseline.cycles) / 10)


def test_imu_gap_is_stale_then_warming_up(runner, clean_frames, window_s, baseline):
    # 32 samples (64 ms) lost: longer than the 20 ms gap limit, and a multiple of the counter
    # modulo, so the alive counter continues without a jump and only the gap shows.
    gap_s = 0.064
    run = run_daemon(runner, drop_imu(clean_frames, FAULT_S, FAULT_S + gap_s))
    assert_survived(run)
    limit_s = run.daemon.config.imu_gap_limit_ms * 1e-3
    stale_s = FAULT_S - 0.002 + limit_s  # the last sample, plus the limit
    resume_s = FAULT_S + gap_s
    assert_flags_and_recovers(run, stale_s, Reason.STALE_INPUT, window_s,
                              recover_after_s=resume_s - stale_s + window_s, latched=False)
    in_gap = [s for s in run.cycles if stale_s < s.t < resume_s]
    assert in_gap and all(Reason.STALE_INPUT.value in s.reasons for s in in_gap)
    warming = [s for s in run.cycles if resume_s < s.t < resume_s + window_s - CYCLE_S]
    assert all(s.reasons == {Reason.WARMING_UP.value} for s in warming)
    # Not yet stale one cycle before the limit.
    assert next(s for s in reversed(run.cycles) if s.t < stale_s).valid
    c = run.daemon.predictor.counters
    assert not c.faults and not run.daemon.receiver.rejects
    assert c.samples == round(SIM_S * 500) - 32
    assert_one_more_restart(run, baseline)
    assert len(in_gap) >= 4  # 46 ms between the limit and the data's return
    # The counter agrees with the frames (it also holds the first and the trailing cycles).
    assert c.reasons[Reason.STALE_INPUT.value] == sum(
        Reason.STALE_INPUT.value in s.reasons for s in run.cycles)


def _stalled(frames: list[can.Message], t0_s: float, t1_s: float) -> list[can.Message]:
    """The sender stalls in [t0, t1) and then sends its backlog at once: every frame of the
    stall, in order, stamped as it reached the kernel, in the half millisecond before t1."""
    out, k = [], 0
    for m in frames:
        if t0_s - 1e-6 <= m.timestamp < t1_s - 1e-6:
            out.append(clone(m, timestamp=t1_s - 0.0005 + k * 1e-6))
            k += 1
        else:
            out.append(m)
    assert k > 100  # 50 of each IMU stream and 10 wheel speeds
    return out


def test_a_sender_stall_that_loses_nothing_keeps_the_window(runner, clean_frames, baseline):
    # 100 ms without a frame, then all of them: stale while it lasts (past the 20 ms limit),
    # valid again within two cycles of the backlog, and the window intact: from then on the
    # same predictions as without the stall.
    stall_s = 0.100
    resume_s = FAULT_S + stall_s
    run = run_daemon(runner, _stalled(clean_frames, FAULT_S, resume_s))
    assert_survived(run)
    stale_s = FAULT_S - 0.002 + run.daemon.config.imu_gap_limit_ms * 1e-3
    in_stall = [s for s in run.cycles if stale_s + CYCLE_S < s.t < resume_s - 0.001]
    assert len(in_stall) >= 6
    assert all(not s.valid and Reason.STALE_INPUT.value in s.reasons for s in in_stall)
    assert not any(Reason.WARMING_UP.value in s.reasons for s in in_stall)  # no new window
    recovered = next(s for s in run.cycles if s.t > resume_s and s.valid)
    assert recovered.t - resume_s <= 2 * CYCLE_S + 1e-6, recovered.t - resume_s
    c, c0 = run.daemon.predictor.counters, baseline.daemon.predictor.counters
    assert c.window_restarts == c0.window_restarts and not c.faults
    assert c.silences_bridged == c0.silences_bridged + 1
    assert c.samples == c0.samples  # nothing lost, nothing filled
    # After the backlog, what the daemon sends is what it sent without the stall.
    later = [i for i, s in enumerate(run.cycles) if s.t >= recovered.t]
    assert len(later) > 300
    energies, energies0 = run.energies(), baseline.energies()
    for i in later:
        assert run.cycles[i].valid == baseline.cycles[i].valid
        assert energies[i] == pytest.approx(energies0[i], abs=0.051, nan_ok=True)


@pytest.mark.parametrize(("gap_samples", "jumps"), [(30, 0), (12, 2)])
def test_imu_gap_and_the_counter(runner, clean_frames, window_s, gap_samples, jumps):
    # 30 samples (60 ms) lost: longer than the counter's wrap (16 periods), so the counter
    # on the first frames after the gap (15 on) says nothing and its check starts afresh:
    # the gap is stale input, no E2E error. 12 lost (24 ms): the counter jumps by 13, which
    # it can tell: besides the gap each IMU stream reports one counter jump.
    gap_s = gap_samples * 0.002
    run = run_daemon(runner, drop_imu(clean_frames, FAULT_S, FAULT_S + gap_s))
    assert_survived(run)
    stale_s = FAULT_S - 0.002 + 0.020
    resume_s = FAULT_S + gap_s
    assert Reason.STALE_INPUT.value in next(s for s in run.cycles if s.t > stale_s).reasons
    after_resume = next(s for s in run.cycles if s.t > resume_s)
    assert (Reason.INPUT_E2E.value in after_resume.reasons) == bool(jumps)
    recovered = next(s for s in run.cycles if s.t > resume_s and s.valid)
    assert recovered.t - resume_s == pytest.approx(window_s, abs=3 * CYCLE_S)
    assert run.daemon.predictor.counters.faults == ({"counter_jump": jumps} if jumps else {})
    assert run.daemon.receiver.rejects == ({RejectKind.COUNTER_JUMP: jumps} if jumps else {})


def test_one_lost_sample_is_interpolated(runner, clean_frames, baseline):
    run = run_daemon(runner, drop_imu(clean_frames, FAULT_S, FAULT_S + 0.002))
    assert_survived(run)
    assert [s.valid for s in run.cycles] == [s.valid for s in baseline.cycles]
    c = run.daemon.predictor.counters
    assert c.samples_filled == 1
    assert c.samples == round(SIM_S * 500)  # the filled one included
    assert not c.faults and not run.daemon.receiver.rejects
    assert c.window_restarts == baseline.daemon.predictor.counters.window_restarts


def test_bad_crc(runner, clean_frames, window_s, baseline):
    frames = list(clean_frames)
    i = at(frames, "ImuAccel", FAULT_S)
    data = bytearray(frames[i].data)
    data[4] ^= 0x10  # a payload bit; the CRC byte stays as it was
    frames[i] = clone(frames[i], data=bytes(data))
    run = run_daemon(runner, frames)
    assert_one_fault(run, baseline, window_s, FAULT_S, Reason.INPUT_E2E, {"bad_crc": 1})
    assert run.daemon.receiver.rejects == {RejectKind.BAD_CRC: 1}


def test_counter_jump_from_lost_samples(runner, clean_frames, window_s):
    # 3 samples lost: the counter advances by 4 > E2E_MaxDeltaCounter 2, in both IMU streams.
    run = run_daemon(runner, drop_imu(clean_frames, FAULT_S, FAULT_S + 0.006))
    assert_survived(run)
    resume_s = FAULT_S + 0.006  # the first frame after the hole carries the jump
    assert_flags_and_recovers(run, resume_s, Reason.INPUT_E2E, window_s)
    assert run.daemon.predictor.counters.faults == {"counter_jump": 2}
    assert run.daemon.receiver.rejects == {RejectKind.COUNTER_JUMP: 2}


def test_counter_jump_from_rewritten_counter(runner, clean_frames, window_s):
    frames = list(clean_frames)
    i = at(frames, "ImuAccel", FAULT_S)
    decoded = CODEC.decode(frames[i])
    frames[i] = CODEC.encode("ImuAccel", decoded.values, decoded.counter + 5,
                             timestamp=FAULT_S).message
    run = run_daemon(runner, frames)
    assert_survived(run)
    assert_flags_and_recovers(run, FAULT_S, Reason.INPUT_E2E, window_s)
    # The receiver resynchronises on the bad counter, so the next, correct frame jumps back
    # (by 12): one rewritten counter costs two rejects.
    assert run.daemon.predictor.counters.faults == {"counter_jump": 2}
    assert run.daemon.receiver.rejects == {RejectKind.COUNTER_JUMP: 2}


def _foreign(n: int, t0_s: float, span_s: float, frame_id: int) -> list[can.Message]:
    return [can.Message(timestamp=t0_s + span_s * k / n, arbitration_id=frame_id,
                        is_extended_id=False, data=bytes(8)) for k in range(n)]


def test_unknown_ids_are_filtered(runner, clean_frames, baseline):
    frames = clean_frames + _foreign(50, START_S + 2.0, 1.0, 0x300)
    run = run_daemon(runner, frames)  # kernel_filters=True (the default)
    assert_survived(run)
    assert_same_predictions(run, baseline)
    assert not run.daemon.predictor.counters.ignored
    assert not run.daemon.receiver.rejects
    assert run.bus.remaining == 0


def test_unknown_ids_counted_without_filters(runner, clean_frames, baseline):
    frames = clean_frames + _foreign(50, START_S + 2.0, 1.0, 0x300)
    run = run_daemon(runner, frames, kernel_filters=False)
    assert_survived(run)
    assert_same_predictions(run, baseline)
    c = run.daemon.predictor.counters
    assert c.ignored == {"unknown_id": 50}
    assert not c.faults
    assert run.daemon.receiver.rejects == {RejectKind.UNKNOWN_ID: 50}


def test_wrong_dlc(runner, clean_frames, window_s, baseline):
    frames = list(clean_frames)
    i = at(frames, "ImuAccel", FAULT_S)
    frames[i] = clone(frames[i], data=bytes(frames[i].data)[:7], dlc=7)
    run = run_daemon(runner, frames)
    assert_one_fault(run, baseline, window_s, FAULT_S, Reason.INPUT_E2E, {"wrong_dlc": 1})
    assert run.daemon.receiver.rejects == {RejectKind.WRONG_DLC: 1}


def test_flood_of_unrelated_frames(runner, clean_frames, baseline):
    n = 20_000
    frames = clean_frames + _foreign(n, START_S + 2.0, 2.0, 0x123)
    run = run_daemon(runner, frames, kernel_filters=False)
    assert_survived(run)
    assert_same_predictions(run, baseline)  # unrelated frames are no input fault
    assert run.daemon.keeper.missed_total == 0
    assert run.daemon.predictor.counters.ignored == {"unknown_id": n}
    assert not run.daemon.predictor.counters.faults
    assert run.daemon.receiver.rejects == {RejectKind.UNKNOWN_ID: n}


def test_out_of_order_timestamp(runner, clean_frames, window_s, baseline):
    # ReplayBus serves frames sorted by timestamp, so the frame is stamped back in time
    # only after the bus has sorted the list: it still arrives after its predecessor
    # (at FAULT_S - 2 ms), but says it was received 1 ms before that.
    frames = list(clean_frames)
    i = at(frames, "ImuAccel", FAULT_S)
    frames[i] = late = clone(frames[i])

    def stamp_back(_frames):
        late.timestamp = FAULT_S - 0.003

    run = run_daemon(runner, frames, mutate=stamp_back)
    assert_one_fault(run, baseline, window_s, FAULT_S - 0.002, Reason.INPUT_TIMING,
                     {"out_of_order": 1})
    assert run.daemon.store.fault_counts == {"out_of_order": 1}
    assert not run.daemon.receiver.rejects  # the frame itself is sound


def test_a_step_back_of_the_timestamp_clock_costs_one_window(runner, clean_frames, window_s,
                                                             baseline):
    # Every frame after the step is 0.5 s "older" than its predecessors; judged against each
    # other they are in order again, so only the first one of each stream is a fault.
    def stepped_wall(clock):  # time.time() steps back with the kernel's stamps
        return lambda: clock.now() - (SteppedClockBus.step_s if clock.now() >= FAULT_S else 0)

    run = run_daemon(runner, list(clean_frames), bus_type=SteppedClockBus,
                     wall_of=stepped_wall)
    assert_one_fault(run, baseline, window_s, FAULT_S, Reason.INPUT_TIMING,
                     {"out_of_order": 3})


def test_a_backlog_of_old_frames_is_stale_not_fresh(runner, clean_frames):
    # The frames' kernel timestamps say they are 10 s old when the daemon takes them (it
    # fell behind, or drains an old socket): however fast they arrive now, never valid.
    run = run_daemon(runner, list(clean_frames), wall_of=lambda clock: lambda: clock.now() + 10)
    assert_survived(run)
    assert not any(s.valid for s in run.statuses)
    assert all(Reason.STALE_INPUT.value in s.reasons for s in run.cycles)
    assert run.daemon.predictor.counters.samples == len(clean_frames) * 5 // 11  # all taken


def test_out_of_range_value(runner, clean_frames, window_s, baseline):
    frames = list(clean_frames)
    i = at(frames, "ImuAccel", FAULT_S)
    decoded = CODEC.decode(frames[i])
    spec = CONTRACT.message("ImuAccel")
    phys = {**decoded.values, "AccelZ_mps2": 160.0,  # 16.3 g, beyond the ±16 g range
            spec.crc_signal: 0, spec.counter_signal: decoded.counter}
    raw = CONTRACT.cantools_message("ImuAccel").encode(phys, scaling=True, strict=False)
    data = bytes(e2e.protect(raw, decoded.counter, spec.data_ids))
    frames[i] = clone(frames[i], data=data)
    assert CODEC.decode(frames[i]).kind is RejectKind.OUT_OF_RANGE  # a sound frame otherwise
    run = run_daemon(runner, frames)
    assert_one_fault(run, baseline, window_s, FAULT_S, Reason.INPUT_OUT_OF_RANGE,
                     {"out_of_range": 1})
    first = next(s for s in run.cycles if s.t > FAULT_S)
    assert Reason.INPUT_E2E.value not in first.reasons
    assert run.daemon.receiver.rejects == {RejectKind.OUT_OF_RANGE: 1}
