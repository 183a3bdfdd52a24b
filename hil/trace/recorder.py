"""Everything on a bus into a trace file, with a tally of what it was.

The recorder writes every frame it receives, in arrival order, with the bus's timestamps
(SocketCAN's kernel receive times on a real interface), through python-can's writer for the
file's format; unknown, corrupt and foreign frames are written too, because a bench recording
is evidence. Beside the file it counts frames per message and checks each stream's CRC and
alive counter like any receiver (:class:`~hil.canbus.receiver.FrameReceiver`), so the end
of a recording says what was on the bus and what was wrong with it.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from hil.canbus.codec import Codec, Decoded
from hil.canbus.receiver import FrameReceiver
from hil.clock import Clock


@dataclass
class RecordReport:
    frames: Counter[str] = field(default_factory=Counter)  # message name or 0x... -> frames
    rejects: Counter[str] = field(default_factory=Counter)  # reject kind -> frames
    first_s: float | None = None  # bus timestamps of the first and last frame
    last_s: float | None = None
    wall_s: float = 0.0
    interrupted: bool = False

    @property
    def total(self) -> int:
        return sum(self.frames.values())

    @property
    def span_s(self) -> float:
        return 0.0 if self.first_s is None or self.last_s is None else self.last_s - self.first_s

    def as_dict(self) -> dict[str, object]:
        return {"frames": self.total, "by_message": dict(sorted(self.frames.items())),
                "rejects": dict(sorted(self.rejects.items())),
                "first_timestamp_s": self.first_s, "span_s": round(self.span_s, 6),
                "wall_s": round(self.wall_s, 3), "interrupted": self.interrupted}


class Recorder:
    def __init__(self, bus: can.BusABC, writer: can.Listener, codec: Codec, clock: Clock, *,
                 progress: Callable[[RecordReport], None] | None = None,
                 progress_every_s: float = 1.0) -> None:
        self.bus, self.writer, self.codec, self.clock = bus, writer, codec, clock
        self.receiver = FrameReceiver(codec)
        self.report = RecordReport()
        self.progress, self.progress_every_s = progress, progress_every_s

    def run(self, stop: threading.Event, duration_s: float | None = None,
            max_frames: int | None = None) -> RecordReport:
        """Record until ``stop`` is set, ``duration_s`` has passed or ``max_frames`` were
        written; then write what is still queued and return."""
        rep = self.report
        start = self.clock.now()
        next_progress = start + self.progress_every_s
        while not stop.is_set():
            now = self.clock.now()
            if duration_s is not None and now - start >= duration_s:
                break
            if max_frames is not None and rep.total >= max_frames:
                break
            wait = 0.05 if duration_s is None else max(0.0, min(0.05, start + duration_s - now))
            msg = self.bus.recv(timeout=wait)
            if msg is not None:
                self.take(msg)
            if self.progress is not None and self.clock.now() >= next_progress:
                next_progress += self.progress_every_s
                self.progress(rep)
        rep.interrupted = stop.is_set()
        while (max_frames is None or rep.total < max_frames) and (
                msg := self.bus.recv(timeout=0)) is not None:
            self.take(msg)
        rep.wall_s = self.clock.now() - start
        return rep

    def take(self, msg: can.Message) -> None:
        self.writer.on_message_received(msg)
        rep = self.report
        if rep.first_s is None:
            rep.first_s = msg.timestamp
        rep.last_s = msg.timestamp
        result = self.receiver.receive(msg, msg.timestamp)
        if isinstance(result, Decoded):
            rep.frames[result.name] += 1
            return
        rep.rejects[str(result.kind)] += 1
        rep.frames[self.codec.contract.label(msg.arbitration_id, extended=msg.is_extended_id,
                                             error=msg.is_error_frame)] += 1
