"""The recorder on a recorded bus (ReplayBus, ManualClock): every frame written in arrival
order, good or bad, and the tally says what was wrong."""

from __future__ import annotations

import threading

import can

from hil.canbus.codec import Codec
from hil.canbus.contract import load_contract
from hil.canbus.replay import ReplayBus
from hil.clock import ManualClock
from hil.trace.recorder import Recorder

CODEC = Codec(load_contract())


class _Keep(can.Listener):
    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)


def _imu(k: int, t_s: float) -> can.Message:
    return CODEC.encode("ImuAccel", {"AccelX_mps2": 0.1 * k, "AccelY_mps2": 0.0,
                                     "AccelZ_mps2": 9.81}, k % 16, timestamp=t_s).message


def test_everything_is_written_and_the_faults_are_counted():
    frames = [_imu(k, 0.002 * k) for k in range(10)]
    del frames[5]  # a lost frame: the next counter jumps by 2 (within the DBC's allowance)
    frames[7] = _imu(3, frames[7].timestamp)  # an old counter: a replayed frame
    frames.append(can.Message(timestamp=0.03, is_error_frame=True))
    frames.append(can.Message(timestamp=0.031, arbitration_id=0x555, data=b"\x00",
                              is_extended_id=False))
    clock = ManualClock(0.0)
    keep = _Keep()
    report = Recorder(ReplayBus(frames, clock), keep, CODEC, clock).run(
        threading.Event(), duration_s=1.0)
    assert [bytes(m.data) for m in keep.frames] == [bytes(m.data) for m in frames]
    assert report.total == 11
    assert report.frames == {"ImuAccel": 9, "error frame": 1, "0x555": 1}
    # The lost frame is within the DBC's counter allowance; the replayed one fails, and so
    # does the genuine frame after it (the receiver resynchronises on it).
    assert report.rejects == {"counter_jump": 2, "error_frame": 1, "unknown_id": 1}
    assert report.first_s == 0.0 and report.last_s == 0.031
    assert clock.now() == 1.0 and not report.interrupted


def test_it_stops_on_max_frames_and_on_the_stop_event():
    frames = [_imu(k, 0.002 * k) for k in range(50)]
    clock = ManualClock(0.0)
    keep = _Keep()
    report = Recorder(ReplayBus(frames, clock), keep, CODEC, clock).run(
        threading.Event(), max_frames=20)
    assert report.total == 20 and len(keep.frames) == 20
    stop = threading.Event()
    stop.set()
    keep = _Keep()
    report = Recorder(ReplayBus(frames, ManualClock(1.0)), keep, CODEC, ManualClock(1.0)).run(
        stop)
    # Stopped at once, but what was already queued on the bus is still written.
    assert report.interrupted and report.total == 50
