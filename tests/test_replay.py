"""ReplayBus: recorded frames served at their timestamps on a ManualClock (the other
direction, frames onto a live bus, is tests/test_trace_player.py)."""

from __future__ import annotations

import can
import pytest

from hil.canbus.replay import ReplayBus
from hil.clock import ManualClock


def _msg(t_s: float, frame_id: int = 0x0A0) -> can.Message:
    return can.Message(timestamp=t_s, arbitration_id=frame_id, is_extended_id=False,
                       data=bytes([int(t_s * 100) % 256]))


def test_frames_arrive_at_their_time_and_a_timeout_moves_the_clock():
    clock = ManualClock(9.0)
    bus = ReplayBus([_msg(10.02), _msg(10.0), _msg(10.01)], clock)
    assert bus.recv(timeout=0.5) is None and clock.now() == 9.5  # nothing due yet
    first = bus.recv(timeout=1.0)
    assert first.timestamp == 10.0 and clock.now() == 10.0  # sorted; clock at the frame
    assert bus.recv(timeout=0.005) is None and clock.now() == pytest.approx(10.005)
    assert bus.recv(timeout=None).timestamp == 10.01  # no timeout: the next frame, whenever
    assert bus.recv(timeout=0) is None and clock.now() == 10.01  # not due: nothing, no wait
    assert bus.remaining == 1
    assert bus.recv(timeout=1.0).timestamp == 10.02 and bus.remaining == 0


def test_filters_apply_and_sent_frames_are_kept_with_the_clock_time():
    clock = ManualClock(0.0)
    bus = ReplayBus([_msg(1.0, 0x123), _msg(2.0, 0x0A0)], clock,
                    can_filters=[{"can_id": 0x0A0, "can_mask": 0x7FF, "extended": False}])
    got = bus.recv(timeout=5.0)
    assert got.arbitration_id == 0x0A0 and clock.now() == 2.0  # 0x123 skipped
    bus.send(can.Message(arbitration_id=0x200, is_extended_id=False, data=b"\x01"))
    assert [(m.arbitration_id, m.timestamp) for m in bus.sent] == [(0x200, 2.0)]
    bus.shutdown()
