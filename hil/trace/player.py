"""Frames onto a live bus at their recorded times.

Each frame's send time is computed from its own timestamp against one origin on a monotonic
clock (``origin + (t - t_first) / speed``), never from the previous frame's, so errors do not
accumulate over an hour of replay. The wait is a sleep to ``spin_s`` before the deadline and a
busy wait for the rest: a plain sleep here overshoots by 90 µs at the median and 250 µs at
the 99th percentile, the spin brings both under 10 µs for about a tenth of a core (docs/
traces.md). How late each frame went out is kept in a histogram.

Frames the bus cannot carry (error frames; CAN FD on a classic bus) are skipped and counted,
as are frames the bus refuses (a full transmit queue): a replay never stops on one frame.

A loop replays the same frames again; :class:`LoopCounters` continues each protected
message's alive counter from pass to pass so a receiver sees no jump at the seam.
"""

from __future__ import annotations

import gc
import threading
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import can

from hil.canbus.contract import BusContract, MessageSpec
from hil.canbus.e2e import COUNTER_MODULO, counter_of, profile2_crc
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
    rewritten: int = 0  # frames sent with a continued alive counter and its CRC (a loop)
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
            "out_of_order": self.out_of_order, "counters_rewritten": self.rewritten,
            "trace_span_s": round(self.trace_span_s, 6), "wall_s": round(self.wall_s, 6),
            "send_lateness_s": self.lateness.summary(),
            "last_frame_lateness_s": self.last_lateness_s,
            "interrupted": self.interrupted,
        }


class _Stream:
    """One protected message's counter across the passes of a loop."""

    __slots__ = ("first", "last", "offset", "seen", "spec")

    def __init__(self, spec: MessageSpec) -> None:
        self.spec = spec
        self.first: int | None = None  # recorded counter of its first frame in a pass
        self.last: int | None = None  # counter of the last frame handed on (rewritten)
        self.offset = 0  # added to the recorded counters in this pass
        self.seen = False  # a frame of it in this pass


def _continuation(first: int, last: int) -> int:
    """The offset that makes a recorded ``first`` follow ``last``, the last counter sent."""
    return (last + 1 - first) % COUNTER_MODULO


class LoopCounters:
    """Alive counters and E2E CRCs that continue across the passes of a looped trace.

    The first pass goes out as recorded. In each later pass a message's recorded counters are
    shifted by one offset (modulo 16), chosen so that its first frame follows the last one
    sent, and the CRC is computed again for the new counter (profile 2 takes the data ID by
    counter). A shift rather than a renumbering keeps what the recording holds within a pass:
    a lost frame stays a lost frame, and a frame recorded with a bad CRC is sent with a CRC
    bad by the same bits. Frames the DBC does not protect, unknown ids, and frames no
    receiver would decode as the message (extended, remote, error, FD, wrong length) pass
    unchanged.

    Messages of one sender at one cycle time share a counter between them (ImuAccel and
    ImuRate name one IMU sample, the predictor's four outputs one cycle), so they share one
    offset when it suits them all: a pass that ends between ImuAccel and ImuRate of a sample
    then continues ImuRate with one frame lost (within its ``E2E_MaxDeltaCounter``) instead
    of pairing every later sample's halves wrongly. A member the group's offset does not suit
    continues on its own.
    """

    def __init__(self, contract: BusContract) -> None:
        groups: dict[tuple[tuple[str, ...], float], list[_Stream]] = {}
        self._by_id: dict[int, _Stream] = {}
        for spec in contract.messages.values():
            if spec.protected:
                stream = _Stream(spec)
                self._by_id[spec.frame_id] = stream
                groups.setdefault((spec.senders, spec.cycle_time_s), []).append(stream)
        self._groups = list(groups.values())
        self.passes = 0

    def begin_pass(self) -> None:
        self.passes += 1
        for group in self._groups:
            for stream in group:
                stream.seen = False
            if self.passes > 1:
                _plan_offsets(group)

    def rewrite(self, msg: can.Message) -> can.Message:
        """``msg`` as this pass sends it: the same object when nothing changes."""
        stream = self._by_id.get(msg.arbitration_id)
        if (stream is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame
                or msg.is_fd or len(msg.data) != stream.spec.length_bytes):
            return msg
        recorded = counter_of(msg.data)
        if not stream.seen:
            stream.seen = True
            if stream.last is not None and recorded != stream.first:
                # Not the frame the plan was made for (a source that changed between passes).
                stream.offset = _continuation(recorded, stream.last)
            stream.first = recorded
        counter = (recorded + stream.offset) % COUNTER_MODULO
        stream.last = counter
        if counter == recorded:
            return msg
        data_ids = stream.spec.data_ids
        data = bytearray(msg.data)
        crc_error = data[0] ^ profile2_crc(data, data_ids)  # 0 for a frame recorded intact
        data[1] = (data[1] & 0xF0) | counter
        data[0] = profile2_crc(data, data_ids) ^ crc_error
        return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                           is_extended_id=False, dlc=msg.dlc, data=data, channel=msg.channel,
                           is_rx=msg.is_rx)


def _plan_offsets(group: list[_Stream]) -> None:
    """Offsets for a pass: the one shared offset that gives the most members a seam within
    their tolerance (a counter step of 1 to max delta), the smallest total step among equals;
    the others continue on their own."""
    known = [(s, s.first, s.last) for s in group if s.first is not None and s.last is not None]
    if not known:
        return

    def step(first: int, last: int, offset: int) -> int:
        return (first + offset - last) % COUNTER_MODULO

    def fits(stream: _Stream, first: int, last: int, offset: int) -> bool:
        return 1 <= step(first, last, offset) <= stream.spec.max_delta_counter

    best: tuple[int, int] | None = None
    shared = 0
    for candidate in sorted({_continuation(first, last) for _, first, last in known}):
        steps = [step(f, la, candidate) for s, f, la in known if fits(s, f, la, candidate)]
        score = (len(steps), -sum(steps))
        if best is None or score > best:
            best, shared = score, candidate
    for stream in group:
        stream.offset = shared  # a member never sent yet starts anywhere: keep it paired
    for stream, first, last in known:
        if not fits(stream, first, last, shared):
            stream.offset = _continuation(first, last)


class Player:
    """Replays ``source()`` (called once per pass, so a file can be read again for
    ``loop``) onto ``bus``. With ``counters``, each frame goes through it before it is sent
    (:class:`LoopCounters`: a loop without counter jumps)."""

    def __init__(self, bus: can.BusABC, source: Callable[[], Iterable[can.Message]],
                 clock: Clock, window: ReplayWindow | None = None, *,
                 spin_s: float = DEFAULT_SPIN_S,
                 progress: Callable[[ReplayReport, float], None] | None = None,
                 counters: LoopCounters | None = None) -> None:
        self.bus, self.source, self.clock = bus, source, clock
        self.window = window or ReplayWindow()
        self.spin_s = spin_s
        self.progress = progress
        self.counters = counters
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
        counters = self.counters
        while True:
            if counters is not None:
                counters.begin_pass()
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
                recorded = msg
                if counters is not None:
                    msg = counters.rewrite(msg)
                self._wait_until(due)
                try:
                    self.bus.send(msg)
                except can.CanError as exc:
                    rep.skipped[f"send failed: {_short(exc)}"] += 1
                    continue
                if msg is not recorded:
                    rep.rewritten += 1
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
