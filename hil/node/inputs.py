"""The receive side: a listener that decodes input frames and stores them, nothing else.

Each input message (ImuAccel, ImuRate, WheelSpeeds) has a preallocated ring of
time-stamped entries: the frame's own timestamp (the kernel's receive time on SocketCAN),
the daemon clock's time at reception, the alive counter and the physical values (NaN for
SNA). The control cycle reads what is new since its last read with :meth:`InputStore.take`.

Rejected frames, and frames whose timestamp goes back in time within their stream (or is
no time at all: NaN, infinite), are stored as :class:`Fault` events and counted by kind; the
cycle decides what they mean.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np

from hil.canbus.bus_facts import (
    ACCEL_SIGNALS,
    IMU_ACCEL_MESSAGE,
    IMU_RATE_MESSAGE,
    INPUT_MESSAGES,
    RATE_SIGNALS,
    WHEEL_MESSAGE,
    WHEEL_SIGNALS,
)
from hil.canbus.codec import Decoded, Rejected
from hil.canbus.contract import load_contract
from hil.canbus.receiver import FrameReceiver
from hil.clock import Clock

INPUT_SIGNALS = dict(zip(INPUT_MESSAGES, (ACCEL_SIGNALS, RATE_SIGNALS, WHEEL_SIGNALS),
                         strict=True))
OUT_OF_ORDER = "out_of_order"
RING_OVERFLOW = "ring_overflow"


@dataclass(frozen=True, slots=True)
class Entries:
    """A run of ring entries, oldest first."""

    frame_time_s: np.ndarray  # (n,) the frame's timestamp (kernel receive time)
    rx_time_s: np.ndarray  # (n,) the daemon clock at reception
    delay_s: np.ndarray  # (n,) kernel -> listener delay (wall clock minus frame time)
    counter: np.ndarray  # (n,) alive counter
    values: np.ndarray  # (n, k) physical values, NaN = SNA

    def __len__(self) -> int:
        return len(self.counter)


class SignalRing:
    """Preallocated ring of one message's entries; ``written`` counts every append."""

    def __init__(self, signals: tuple[str, ...], capacity: int) -> None:
        self.signals = signals
        self.capacity = capacity
        self._frame_time = np.zeros(capacity)
        self._rx_time = np.zeros(capacity)
        self._delay = np.zeros(capacity)
        self._counter = np.zeros(capacity, dtype=np.int16)
        self._values = np.zeros((capacity, len(signals)))
        self.written = 0

    def append(self, frame_time_s: float, rx_time_s: float, delay_s: float, counter: int,
               values: list[float]) -> None:
        i = self.written % self.capacity
        self._frame_time[i] = frame_time_s
        self._rx_time[i] = rx_time_s
        self._delay[i] = delay_s
        self._counter[i] = counter
        self._values[i] = values
        self.written += 1

    def since(self, cursor: int) -> tuple[Entries, int]:
        """Entries from index ``cursor`` on, and how many of them the ring already
        overwrote (lost to a reader that fell more than ``capacity`` behind)."""
        start = max(cursor, self.written - self.capacity)
        idx = np.arange(start, self.written) % self.capacity
        entries = Entries(self._frame_time[idx], self._rx_time[idx], self._delay[idx],
                          self._counter[idx].astype(np.int64), self._values[idx])
        return entries, start - cursor

    def latest(self) -> tuple[float, np.ndarray] | None:
        """(frame time on the daemon clock: receive time minus kernel delay, values) of the
        newest entry."""
        if self.written == 0:
            return None
        i = (self.written - 1) % self.capacity
        return float(self._rx_time[i] - self._delay[i]), self._values[i].copy()


@dataclass(frozen=True, slots=True)
class Fault:
    rx_time_s: float
    kind: str  # a RejectKind value, OUT_OF_ORDER or RING_OVERFLOW
    stream: str | None  # the input message it concerns, None for unrelated frames
    detail: str


@dataclass(frozen=True, slots=True)
class InputSnapshot:
    """What arrived since the previous cycle: the cycle's ``inputs``."""

    imu_accel: Entries
    imu_rate: Entries
    wheel_latest: tuple[float, np.ndarray] | None  # newest WheelSpeeds (frame time, values)
    faults: tuple[Fault, ...]
    wheel_speeds: Entries | None = None  # the new WheelSpeeds frames (their timing)


class InputStore:
    def __init__(self, capacity_s: float = 2.0, rates_hz: dict[str, float] | None = None
                 ) -> None:
        """``rates_hz``: each input message's rate, which sizes its ring (default: the DBC's)."""
        rates = rates_hz or {n: load_contract().message(n).rate_hz for n in INPUT_MESSAGES}
        self.rings = {name: SignalRing(signals, max(16, int(capacity_s * rates[name])))
                      for name, signals in INPUT_SIGNALS.items()}
        self._cursors = dict.fromkeys(self.rings, 0)
        self._faults: list[Fault] = []
        self.fault_counts: Counter[str] = Counter()
        self.stored: Counter[str] = Counter()
        self._last_frame_time: dict[str, float] = {}

    def fault(self, fault: Fault) -> None:
        self._faults.append(fault)
        self.fault_counts[fault.kind] += 1

    def store(self, name: str, frame_time_s: float, rx_time_s: float, delay_s: float,
              counter: int, values: list[float]) -> None:
        if not math.isfinite(frame_time_s):
            # NaN compares false with every time, so stored it would let the next frame
            # pass the order check whatever its time; inf would make it the newest frame
            # forever. No time is a fault, and the order stays judged on the last real one.
            self.fault(Fault(rx_time_s, OUT_OF_ORDER, name,
                             f"{name}: timestamp {frame_time_s} is not a time"))
            return
        last = self._last_frame_time.get(name)
        self._last_frame_time[name] = frame_time_s
        if last is not None and frame_time_s < last:
            # Flagged and dropped; later frames are judged against this one, so a step of
            # the timestamp clock (SocketCAN stamps with the realtime clock) costs one fault
            # per stream, not every frame until the clock has caught up.
            self.fault(Fault(rx_time_s, OUT_OF_ORDER, name,
                             f"{name}: timestamp {frame_time_s:.6f} s before the previous "
                             f"frame's {last:.6f} s"))
            return
        self.rings[name].append(frame_time_s, rx_time_s, delay_s, counter, values)
        self.stored[name] += 1

    def take(self) -> InputSnapshot:
        """Everything new since the previous call."""
        got = {}
        for name, ring in self.rings.items():
            entries, lost = ring.since(self._cursors[name])
            self._cursors[name] = ring.written
            if lost:
                self.fault(Fault(float(entries.rx_time_s[0]) if len(entries) else 0.0,
                                 RING_OVERFLOW, name, f"{name}: {lost} entries overwritten "
                                 "before the cycle read them"))
            got[name] = entries
        faults, self._faults = tuple(self._faults), []
        return InputSnapshot(got[IMU_ACCEL_MESSAGE], got[IMU_RATE_MESSAGE],
                             self.rings[WHEEL_MESSAGE].latest(), faults, got[WHEEL_MESSAGE])


def rejected_message(receiver: FrameReceiver, msg: can.Message, rejected: Rejected
                     ) -> str | None:
    """The contract message a rejected frame is a bad copy of; None for a foreign id and
    for extended or error frames whose id bits happen to match one."""
    if msg.is_extended_id or msg.is_error_frame:
        return None
    spec = receiver.codec.contract.by_id(rejected.frame_id)
    return None if spec is None else spec.name


class InputListener(can.Listener):
    """Decode (through the receiver's codec and counter checks) and store; never raises."""

    def __init__(self, receiver: FrameReceiver, store: InputStore, clock: Clock,
                 wall: Callable[[], float] = time.time, frame_timestamps: bool = True) -> None:
        self.receiver = receiver
        self.store = store
        self.clock = clock
        # The clock frame timestamps are on: python-can gives wall-clock (epoch) times, the
        # kernel's receive time on SocketCAN. The delay wall - timestamp is how long a frame
        # waited before the daemon took it (a backlog shows as old input, not fresh).
        # frame_timestamps=False: an interface whose stamps are on another clock; the
        # arrival at the listener is then the frame's time.
        self.wall = wall
        self.frame_timestamps = frame_timestamps
        self.bus_errors = 0
        self.received = 0  # every frame handed to the listener
        self.other_frames: Counter[str] = Counter()  # valid contract frames that are no input

    def on_message_received(self, msg: can.Message) -> None:
        self.handle(msg, self.clock.now())

    def handle(self, msg: can.Message, now_s: float) -> Decoded | Rejected:
        """Decode, store an input frame or record a fault; return what the receiver made of
        the frame, for a listener that also wants the other frames (the damper ECU's)."""
        self.received += 1
        result = self.receiver.receive(msg, now_s)
        if isinstance(result, Rejected):
            name = rejected_message(self.receiver, msg, result)
            stream = name if name in INPUT_SIGNALS else None
            self.store.fault(Fault(now_s, result.kind.value, stream, result.detail))
            return result
        signals = INPUT_SIGNALS.get(result.name)
        if signals is None:  # a valid frame of the contract that is not an input: ignored
            self.other_frames[result.name] += 1
            return result
        values = [result.values.get(s, float("nan")) for s in signals]
        delay_s = max(0.0, self.wall() - result.timestamp) if self.frame_timestamps else 0.0
        self.store.store(result.name, result.timestamp, now_s, delay_s, result.counter, values)
        return result

    def on_error(self, exc: Exception) -> None:
        self.bus_errors += 1
