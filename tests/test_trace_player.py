"""The player: frames at their recorded times (speed, window, loop, filters), no drift, and
nothing that a bus refuses stops it. On a ManualClock the schedule is exact, so the send
times of what a ReplayBus receives are the schedule itself."""

from __future__ import annotations

import itertools
import threading

import can
import pytest

from hil.canbus.replay import ReplayBus
from hil.clock import ManualClock, MonotonicClock
from hil.trace.player import Player, ReplayWindow, play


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
