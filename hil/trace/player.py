"""Frames onto a live bus at their recorded times.

Each frame's send time is computed from its own timestamp against one origin on a monotonic
clock (``origin + (t - t_first) / speed``), never from the previous frame's, so errors do not
accumulate over an hour of replay. The wait is a sleep to ``spin_s`` before the deadline and a
busy wait for the rest: a plain sleep here overshoots by 90 µs at the median and 250 µs at
the 99th percentile, the spin brings both under 10 µs for about a tenth of a core (docs/
traces.md). How late each frame went out is kept in a histogram.

Frames the bus cannot carry (error frames; CAN FD on a classic bus) are skipped and counted,
as are frames the bus refuses (a full transmit queue): a replay never stops on one frame.
"""

from __future__ import annotations

import gc
import threading
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import can

from hil.clock import Clock
from hil.histogram import LatencyHistogram

DEFAULT_SPIN_S = 200e-6
#: A frame stamped this close to a window edge is on it (the formats keep 1 µs).
_EDGE_S = 1e-6


@dataclass(frozen=True)
class ReplayWindow:
    """Which part of a trace to send, how fast, and which frames."""

    speed: float = 1.0
    start_s: float = 0.0  # from the trace's first frame
    duration_s: float | None = None
    loop: bool = False
    only_ids: frozenset[int] | None = None
    exclude_ids: frozenset[int] = frozenset()

    def __post_init__(self) -> None:
        if not self.speed > 0:
            raise ValueError(f"speed must be positive, got {self.speed}")
        if self.start_s < 0:
            raise ValueError(f"start must not be negative, got {self.start_s}")

    def wants(self, msg: can.Message) -> bool:
        fid = msg.arbitration_id
        return (self.only_ids is None or fid in self.only_ids) and fid not in self.exclude_ids


@dataclass
class ReplayReport:
    sent: Counter[int] = field(default_factory=Counter)  # frame id -> frames sent
    skipped: Counter[str] = field(default_factory=Counter)  # reason -> frames
    #: How late each frame was handed to the bus against its scheduled time (seconds).
    lateness: LatencyHistogram = field(default_factory=LatencyHistogram)
    passes: int = 0
    out_of_order: int = 0  # frames stamped before the one sent before them (sent at once)
    trace_span_s: float = 0.0  # trace time covered by what was sent, all passes
    wall_s: float = 0.0
    last_lateness_s: float = 0.0
    interrupted: bool = False

    @property
    def total_sent(self) -> int:
        return sum(self.sent.values())

    def as_dict(self) -> dict[str, object]:
        return {
            "sent": self.total_sent,
            "sent_by_id": {f"0x{k:03X}": v for k, v in sorted(self.sent.items())},
            "skipped": dict(self.skipped), "passes": self.passes,
            "out_of_order": self.out_of_order,
            "trace_span_s": round(self.trace_span_s, 6), "wall_s": round(self.wall_s, 6),
            "send_lateness_s": self.lateness.summary(),
            "last_frame_lateness_s": self.last_lateness_s,
            "interrupted": self.interrupted,
        }


class Player:
    """Replays ``source()`` (called once per pass, so a file can be read again for
    ``loop``) onto ``bus``."""

    def __init__(self, bus: can.BusABC, source: Callable[[], Iterable[can.Message]],
                 clock: Clock, window: ReplayWindow | None = None, *,
                 spin_s: float = DEFAULT_SPIN_S,
                 progress: Callable[[ReplayReport, float], None] | None = None) -> None:
        self.bus, self.source, self.clock = bus, source, clock
        self.window = window or ReplayWindow()
        self.spin_s = spin_s
        self.progress = progress
        self.report = ReplayReport()
        self._fd_ok = getattr(bus, "protocol", None) in (can.CanProtocol.CAN_FD,
                                                        can.CanProtocol.CAN_FD_NON_ISO)

    def run(self, stop: threading.Event | None = None) -> ReplayReport:
        # What exists now is never garbage: a full collection need not walk it mid-replay
        # (as the daemon does at start).
        gc.collect()
        gc.freeze()
        w, rep = self.window, self.report
        start_wall = self.clock.now()
        origin: float | None = None  # wall time of the window's start
        pass_offset_s = 0.0  # trace time of the passes before this one
        while True:
            first_ts: float | None = None
            last_rel = -1.0
            span = 0.0
            n_in_pass = 0
            for msg in self.source():
                if stop is not None and stop.is_set():
                    rep.interrupted = True
                    break
                if first_ts is None:
                    first_ts = msg.timestamp
                rel = msg.timestamp - first_ts - w.start_s
                if rel < -_EDGE_S:
                    continue
                if w.duration_s is not None and rel >= w.duration_s - _EDGE_S:
                    break
                rel = max(rel, 0.0)
                if not w.wants(msg):
                    rep.skipped["filtered"] += 1
                    continue
                if msg.is_error_frame:
                    rep.skipped["error frame"] += 1
                    continue
                if msg.is_fd and not self._fd_ok:
                    rep.skipped["CAN FD on a classic bus"] += 1
                    continue
                if rel < last_rel:
                    rep.out_of_order += 1
                    rel = last_rel
                last_rel = span = rel
                if origin is None:
                    origin = self.clock.now()
                due = origin + (pass_offset_s + rel) / w.speed
                self._wait_until(due)
                try:
                    self.bus.send(msg)
                except can.CanError as exc:
                    rep.skipped[f"send failed: {_short(exc)}"] += 1
                    continue
                late = self.clock.now() - due
                rep.lateness.record(late)
                rep.last_lateness_s = late
                rep.sent[msg.arbitration_id] += 1
                n_in_pass += 1
                if self.progress is not None and n_in_pass % 500 == 0:
                    self.progress(rep, pass_offset_s + rel)
            rep.passes += 1
            rep.trace_span_s = pass_offset_s + span
            # The next pass follows after one mean frame interval, as if the trace went on.
            pass_offset_s += span + (span / (n_in_pass - 1) if n_in_pass > 1 else 0.0)
            if rep.interrupted or not w.loop or n_in_pass == 0:
                break
        rep.wall_s = self.clock.now() - start_wall
        return rep

    def _wait_until(self, due: float) -> None:
        if self.spin_s > 0:
            self.clock.sleep_until(due - self.spin_s)
            while self.clock.now() < due:
                pass
        else:
            self.clock.sleep_until(due)


def play(bus: can.BusABC, messages: Iterable[can.Message], clock: Clock,
         stop: threading.Event | None = None, *, spin_s: float = 0.0) -> int:
    """Send ``messages`` once at their timestamps (relative to the first); return how many
    were sent."""
    return Player(bus, lambda: messages, clock, spin_s=spin_s).run(stop).total_sent


def _short(exc: Exception) -> str:
    text = str(exc).split("\n")[0]
    return text[:60]
