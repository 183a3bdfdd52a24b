"""The player: frames at their recorded times (speed, window, loop, filters), no drift, and
nothing that a bus refuses stops it. On a ManualClock the schedule is exact, so the send
times of what a ReplayBus receives are the schedule itself."""

from __future__ import annotations

import itertools
import threading

import can
import pytest

from hil.canbus import Codec, Decoded, FrameReceiver, Packer, RejectKind, load_contract
from hil.canbus.e2e import CheckStatus, StreamState, profile2_crc
from hil.canbus.replay import ReplayBus
from hil.clock import ManualClock, MonotonicClock
from hil.trace.player import LoopCounters, Player, ReplayReport, ReplayWindow, play

#: Against the wall clock (threads, processes, real sleeps): scripts/beside_busy_loop.sh
#: runs these beside a busy loop.
pytestmark = pytest.mark.realtime


def _msg(t_s: float, frame_id: int = 0x0A0, **kw) -> can.Message:
    return can.Message(timestamp=t_s, arbitration_id=frame_id, is_extended_id=False,
                       data=bytes([round(t_s * 1000) % 256]), **kw)


TRACE = [_msg(1000.0 + 0.002 * k, 0x0A0 if k % 5 else 0x0B0) for k in range(50)]  # 98 ms


def _sink(clock: ManualClock) -> ReplayBus:
    return ReplayBus([], clock)


def _run(window: ReplayWindow, frames=TRACE, clock_at: float = 50.0):
    clock = ManualClock(clock_at)
    bus = _sink(clock)
    report = Player(bus, lambda: frames, clock, window, spin_s=0.0).run()
    return bus.sent, report


def test_frames_go_out_at_their_recorded_spacing():
    sent, report = _run(ReplayWindow())
    assert [m.timestamp - 50.0 for m in sent] == pytest.approx(
        [m.timestamp - 1000.0 for m in TRACE], abs=1e-9)
    assert [bytes(m.data) for m in sent] == [bytes(m.data) for m in TRACE]
    assert report.total_sent == 50 and report.sent == {0x0A0: 40, 0x0B0: 10}
    assert report.passes == 1 and report.trace_span_s == pytest.approx(0.098)
    assert report.lateness.max_s == 0.0


def test_speed_start_and_duration_select_and_scale_the_trace():
    sent, _ = _run(ReplayWindow(speed=2.0, start_s=0.020, duration_s=0.040))
    # Trace times 20 ms .. 58 ms (the frame at 60 ms is past the window), twice as fast.
    assert len(sent) == 20
    assert sent[0].data == TRACE[10].data and sent[-1].data == TRACE[29].data
    assert sent[-1].timestamp - sent[0].timestamp == pytest.approx(0.038 / 2, abs=1e-9)


def test_a_loop_continues_the_timeline_one_frame_interval_after_the_end():
    stop = threading.Event()
    clock = ManualClock(0.0)
    bus = _sink(clock)
    passes = []

    def source():
        passes.append(1)
        if len(passes) == 3:
            stop.set()
        return TRACE

    report = Player(bus, source, clock, ReplayWindow(loop=True), spin_s=0.0).run(stop)
    assert report.passes == 3 and report.interrupted and len(bus.sent) == 100
    gap = bus.sent[50].timestamp - bus.sent[49].timestamp
    assert gap == pytest.approx(0.098 / 49, abs=1e-9)  # the mean interval, not zero, not 98 ms
    assert bus.sent[99].timestamp - bus.sent[0].timestamp == pytest.approx(0.098 * 2 + gap)


def test_filters_and_unsendable_frames_are_counted_not_sent():
    frames = [_msg(0.0), _msg(0.001, 0x0B0), _msg(0.002, 0x200),
              can.Message(timestamp=0.003, is_error_frame=True),
              can.Message(timestamp=0.004, arbitration_id=0x0A0, is_fd=True, data=bytes(12),
                          is_extended_id=False)]
    sent, report = _run(ReplayWindow(exclude_ids=frozenset({0x200})), frames)
    assert [m.arbitration_id for m in sent] == [0x0A0, 0x0B0]
    assert report.skipped == {"filtered": 1, "error frame": 1, "CAN FD on a classic bus": 1}
    sent, _ = _run(ReplayWindow(only_ids=frozenset({0x0B0})), frames)
    assert [m.arbitration_id for m in sent] == [0x0B0]


def test_a_frame_stamped_before_the_previous_one_goes_out_at_once():
    frames = [_msg(1.0), _msg(1.010), _msg(1.005), _msg(1.020)]
    sent, report = _run(ReplayWindow(), frames, clock_at=0.0)
    assert report.out_of_order == 1
    assert [m.timestamp for m in sent] == pytest.approx([0.0, 0.010, 0.010, 0.020])


class _SlowRefusingBus(ReplayBus):
    """Each send takes 0.7 ms of the clock; every 7th is refused (a full transmit queue)."""

    def __init__(self, clock: ManualClock) -> None:
        super().__init__([], clock)
        self.calls = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.calls += 1
        self.clock.advance(0.0007)
        if self.calls % 7 == 0:
            raise can.CanOperationError("Transmit buffer full")
        super().send(msg, timeout)


def test_no_drift_when_sending_costs_time_and_refusals_do_not_stop_it():
    frames = [_msg(0.002 * k) for k in range(1000)]  # 2 s at 2 ms
    clock = ManualClock(0.0)
    bus = _SlowRefusingBus(clock)
    report = Player(bus, lambda: frames, clock, spin_s=0.0).run()
    refused = 1000 // 7
    assert report.skipped == {"send failed: Transmit buffer full": refused}
    assert report.total_sent == 1000 - refused
    # Each frame is 0.7 ms late (its own send), never the sum of those before it.
    assert report.lateness.max_s == pytest.approx(0.0007, abs=1e-9)
    assert bus.sent[-1].timestamp == pytest.approx(1.998 + 0.0007, abs=1e-9)


def test_real_time_on_the_virtual_bus_keeps_order_and_spacing():
    rx = can.Bus(interface="virtual", channel="trace-player")
    tx = can.Bus(interface="virtual", channel="trace-player")
    try:
        frames = [_msg(5.0 + 0.02 * k) for k in range(6)]
        sent = play(tx, frames, MonotonicClock())
        got = [rx.recv(timeout=1.0) for _ in range(sent)]
    finally:
        rx.shutdown()
        tx.shutdown()
    assert sent == 6 and all(m is not None for m in got)
    assert [bytes(m.data) for m in got] == [bytes(m.data) for m in frames]
    spacing = [b.timestamp - a.timestamp for a, b in itertools.pairwise(got)]
    assert sum(spacing) == pytest.approx(0.1, abs=0.03)  # 5 gaps of 20 ms, real time


def test_a_window_rejects_nonsense():
    with pytest.raises(ValueError, match="speed"):
        ReplayWindow(speed=0.0)
    with pytest.raises(ValueError, match="start"):
        ReplayWindow(start_s=-1.0)


# ------------------------------------------------------------- a loop's alive counters

CONTRACT = load_contract()
CODEC = Codec(CONTRACT)
FOREIGN_ID = 0x7F0  # not in the DBC


def sensor_trace(samples: int = 50) -> list[can.Message]:
    """IMU pairs every 2 ms, WheelSpeeds every 10 ms and a foreign frame every 20 ms, packed
    as the sensors do (counters from 0) with values that change every frame."""
    packer = Packer(CODEC)
    out = []
    for k in range(samples):
        t_s = 1000.0 + 0.002 * k
        out.append(packer.pack("ImuAccel", {"AccelX_mps2": 0.01 * k, "AccelY_mps2": -0.5,
                                            "AccelZ_mps2": 9.81 + 0.005 * k},
                               timestamp=t_s).message)
        out.append(packer.pack("ImuRate", {"RateX_dps": 0.5 * k, "RateY_dps": -2.0,
                                           "RateZ_dps": 1.0}, timestamp=t_s).message)
        if k % 5 == 0:
            out.append(packer.pack("WheelSpeeds", dict.fromkeys(
                CONTRACT.message("WheelSpeeds").payload_signals, 16.0 + 0.1 * k),
                timestamp=t_s).message)
        if k % 10 == 0:
            out.append(can.Message(timestamp=t_s, arbitration_id=FOREIGN_ID,
                                   is_extended_id=False, data=bytes([k, 0x0F, 0xFF, k])))
    return out


def _loop(frames: list[can.Message], passes: int, counters: LoopCounters | None,
          ) -> tuple[list[can.Message], ReplayReport]:
    """``passes`` passes of ``frames`` through the player's loop, onto a ManualClock bus."""
    calls = []

    def source():
        calls.append(1)
        return frames if len(calls) <= passes else []  # an empty pass ends the loop

    clock = ManualClock(0.0)
    bus = _sink(clock)
    report = Player(bus, source, clock, ReplayWindow(loop=True), spin_s=0.0,
                    counters=counters).run()
    bus.shutdown()
    assert len(bus.sent) == passes * len(frames)
    return bus.sent, report


def _receive(sent: list[can.Message], contract=CONTRACT):
    """Every frame into a FrameReceiver at the time it was sent: its rejects and each
    stream's check statuses and counters, in order."""
    rx = FrameReceiver(Codec(contract))
    statuses: dict[str, list[CheckStatus]] = {}
    counters: dict[str, list[int]] = {}
    for msg in sent:
        result = rx.receive(msg, msg.timestamp)
        if isinstance(result, Decoded):
            statuses.setdefault(result.name, []).append(result.e2e_status)
            counters.setdefault(result.name, []).append(result.counter)
    return rx, statuses, counters


def _values(frames: list[can.Message]) -> list[tuple[int, dict[str, float]]]:
    out = []
    for msg in frames:
        decoded = CODEC.decode(msg)
        out.append((msg.arbitration_id, dict(decoded.values) if isinstance(decoded, Decoded)
                    else bytes(msg.data)))
    return out


def test_a_loop_continues_alive_counters_and_crcs_across_the_seam():
    frames = sensor_trace()
    sent, report = _loop(frames, 3, LoopCounters(CONTRACT))
    rx, statuses, counters = _receive(sent)
    # No counter jump, no repeat, no CRC error: only the foreign frames are not decoded.
    assert rx.rejects == {RejectKind.UNKNOWN_ID: 15}
    for name, n in (("ImuAccel", 150), ("ImuRate", 150), ("WheelSpeeds", 30)):
        assert statuses[name] == [CheckStatus.INITIAL] + [CheckStatus.OK] * (n - 1), name
        assert counters[name] == [k % 16 for k in range(n)], name
        assert rx.health(name, sent[-1].timestamp).state is StreamState.VALID
    # The payload is the recording's, pass after pass; foreign frames are byte for byte.
    n = len(frames)
    assert _values(sent[n:2 * n]) == _values(frames) == _values(sent[2 * n:])
    foreign = [bytes(m.data) for m in sent if m.arbitration_id == FOREIGN_ID]
    assert foreign == [bytes(m.data) for m in frames if m.arbitration_id == FOREIGN_ID] * 3
    # The first pass is the recording itself; later passes shift every sensor frame (50
    # samples and 10 wheel frames are not whole counter wraps).
    assert [bytes(m.data) for m in sent[:n]] == [bytes(m.data) for m in frames]
    assert report.rewritten == 2 * (n - 5) and report.passes == 4


def test_without_the_rewrite_the_same_loop_faults_at_each_seam():
    sent, report = _loop(sensor_trace(), 3, None)
    rx, statuses, _ = _receive(sent)
    # ImuAccel 1 -> 0, ImuRate 1 -> 0, WheelSpeeds 9 -> 0 at both seams.
    assert rx.rejects[RejectKind.COUNTER_JUMP] == 6 and report.rewritten == 0
    assert statuses["ImuAccel"].count(CheckStatus.INITIAL) == 1


def test_a_pass_that_ends_inside_an_imu_sample_keeps_the_pairs_paired():
    frames = sensor_trace(53)
    assert CODEC.decode(frames[-1]).name == "ImuRate"
    frames = frames[:-1]  # the recording stopped between the last sample's two halves
    sent, _ = _loop(frames, 2, LoopCounters(CONTRACT))
    rx, statuses, counters = _receive(sent)
    assert rx.rejects == {RejectKind.UNKNOWN_ID: 12}
    # ImuRate lost the one frame the recording lacks, within its tolerance, once.
    assert statuses["ImuRate"].count(CheckStatus.OK_SOME_LOST) == 1
    assert CheckStatus.OK_SOME_LOST not in statuses["ImuAccel"]
    # Each sample's halves still carry one counter, as the daemon's aligner pairs them.
    accel, rate = counters["ImuAccel"], counters["ImuRate"]
    assert len(rate) == 104 and accel[53:-1] == rate[52:]
    assert accel[53:] == [(53 + k) % 16 for k in range(53)]


def test_recorded_crc_errors_stay_errors_and_unprotected_frames_pass_unchanged(tmp_path):
    from tests.dbc_edits import unprotected_heartbeat_dbc

    contract = load_contract(unprotected_heartbeat_dbc(tmp_path, "hb.dbc"))
    frames = sensor_trace(20)
    bad = bytearray(frames[6].data)
    bad[0] ^= 0x5A
    frames[6] = can.Message(timestamp=frames[6].timestamp, arbitration_id=0x0A0,
                            is_extended_id=False, data=bad)
    heartbeat = contract.message("PredHeartbeat").frame_id
    frames.append(can.Message(timestamp=frames[-1].timestamp, arbitration_id=heartbeat,
                              is_extended_id=False, data=bytes([0x33, 0x07, 0x01, 0x00])))
    sent, _ = _loop(frames, 2, LoopCounters(contract))
    rx, _, _ = _receive(sent, contract)
    assert rx.rejects[RejectKind.BAD_CRC] == 2  # the recorded one, in both passes
    assert rx.rejects[RejectKind.COUNTER_JUMP] == 0
    assert bytes(sent[-1].data) == bytes([0x33, 0x07, 0x01, 0x00])
    n = len(frames)
    assert sent[n + 6].data[0] != frames[6].data[0]  # the counter moved, the CRC with it
    assert (sent[n + 6].data[0] ^ profile2_crc(sent[n + 6].data, contract.message(
        "ImuAccel").data_ids)) == 0x5A
