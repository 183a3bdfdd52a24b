"""Two frame sequences compared frame by frame: identifier, frame type, DLC, data, and the
timestamps relative to each sequence's first frame (a format that keeps only relative
time still compares equal)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import can

#: The coarsest timestamp resolution among the formats (ASC, candump and TRC: 1 µs), with a
#: margin for the float rounding of Unix-epoch timestamps.
DEFAULT_TOLERANCE_S = 2e-6


@dataclass(frozen=True)
class TraceComparison:
    expected: int
    actual: int
    max_time_error_s: float
    first_difference: str | None  # None when equal

    @property
    def equal(self) -> bool:
        return self.first_difference is None

    def __str__(self) -> str:
        if self.equal:
            return (f"{self.actual} frames equal, timing within "
                    f"{self.max_time_error_s * 1e6:.2f} µs")
        return self.first_difference or ""


def frame_key(msg: can.Message) -> tuple[int, bool, bool, bool, int, bytes]:
    return (msg.arbitration_id, bool(msg.is_extended_id), bool(msg.is_error_frame),
            bool(msg.is_remote_frame), msg.dlc, bytes(msg.data))


def compare_traces(expected: Iterable[can.Message], actual: Iterable[can.Message],
                   tolerance_s: float = DEFAULT_TOLERANCE_S) -> TraceComparison:
    n_exp = n_act = 0
    t0_exp = t0_act = 0.0
    worst = 0.0
    first: str | None = None
    exp_iter, act_iter = iter(expected), iter(actual)
    while True:
        e = next(exp_iter, None)
        a = next(act_iter, None)
        if e is None and a is None:
            break
        if e is not None:
            n_exp += 1
        if a is not None:
            n_act += 1
        if first is not None or e is None or a is None:
            continue  # keep counting both sides
        if n_exp == 1:
            t0_exp, t0_act = e.timestamp, a.timestamp
        if frame_key(e) != frame_key(a):
            first = (f"frame {n_exp}: expected {_show(e)}, got {_show(a)}")
            continue
        err = abs((a.timestamp - t0_act) - (e.timestamp - t0_exp))
        worst = max(worst, err)
        if err > tolerance_s:
            first = (f"frame {n_exp} (0x{e.arbitration_id:03X}): at "
                     f"{a.timestamp - t0_act:.6f} s, expected {e.timestamp - t0_exp:.6f} s")
    if first is None and n_exp != n_act:
        first = f"{n_act} frames, expected {n_exp}"
    return TraceComparison(n_exp, n_act, worst, first)


def _show(msg: can.Message) -> str:
    if msg.is_error_frame:
        return "an error frame"
    return f"0x{msg.arbitration_id:03X} [{msg.dlc}] {bytes(msg.data).hex(' ')}"
