"""The fault injector: frames in, the frames a faulty sender would send out. No I/O.

``FaultInjector.process(msg, t_s)`` is called with each frame a node is about to send and
returns what goes on the bus instead (none, it, a changed copy, several); ``due(t_s)`` returns
the frames that fall due by ``t_s`` without a frame to carry them (delayed ones, bursts). A
changed frame is decoded and encoded again through the DBC, so its CRC and counter are right
unless the fault is about them.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field

import can

from hil.canbus import e2e
from hil.canbus.codec import Codec, Decoded
from hil.faults.spec import FaultSpec


@dataclass
class FaultState:
    """What one fault did: frames affected, when it first and last acted (run time)."""

    spec: FaultSpec
    frames: int = 0
    first_s: float | None = None
    last_s: float | None = None
    held: float | None = None  # stick: the value held
    counter: int | None = None  # freeze-counter: the frozen counter; slow: the next one
    seen: int = 0  # slow: frames of the message seen while active
    emitted: int = 0  # burst: frames sent so far

    def hit(self, t_s: float, n: int = 1) -> None:
        self.frames += n
        self.first_s = t_s if self.first_s is None else self.first_s
        self.last_s = t_s


@dataclass
class FaultInjector:
    codec: Codec
    states: list[FaultState] = field(default_factory=list)
    _delayed: list[tuple[float, int, can.Message]] = field(default_factory=list)
    _order: itertools.count = field(default_factory=itertools.count)

    @classmethod
    def of(cls, codec: Codec, specs: Iterable[FaultSpec]) -> FaultInjector:
        return cls(codec, [FaultState(s) for s in specs])

    def add(self, spec: FaultSpec) -> FaultState:
        state = FaultState(spec)
        self.states.append(state)
        return state

    @property
    def injected(self) -> Counter[str]:
        return Counter({s.spec.text: s.frames for s in self.states if s.frames})

    def process(self, msg: can.Message, t_s: float) -> list[can.Message]:
        frames = [msg]
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return frames
        for state in self.states:
            spec = state.spec
            if spec.kind == "burst" or spec.frame_id != msg.arbitration_id \
                    or not spec.active(t_s):
                continue
            frames = [out for f in frames for out in self._apply(state, f, t_s)]
            if not frames:
                break
        return frames

    def due(self, t_s: float) -> list[can.Message]:
        out = []
        while self._delayed and self._delayed[0][0] <= t_s:
            out.append(heapq.heappop(self._delayed)[2])
        for state in self.states:
            spec = state.spec
            if spec.kind != "burst" or t_s < spec.start_s:
                continue
            until = min(t_s, spec.end_s)
            total = math.floor((until - spec.start_s) * spec.arg) + 1
            for k in range(state.emitted, total):
                data = (k % 2**64).to_bytes(8, "little")
                out.append(can.Message(arbitration_id=spec.frame_id, is_extended_id=False,
                                       data=data))
            if total > state.emitted:
                state.hit(t_s, total - state.emitted)
                state.emitted = total
        return out

    # ------------------------------------------------------------------ kinds
    def _apply(self, state: FaultState, msg: can.Message, t_s: float) -> list[can.Message]:
        kind = state.spec.kind
        if kind == "drop":
            state.hit(t_s)
            return []
        if kind == "delay":
            state.hit(t_s)
            heapq.heappush(self._delayed, (t_s + state.spec.arg, next(self._order), msg))
            return []
        if kind == "repeat":
            state.hit(t_s)
            return [msg] + [_copy(msg) for _ in range(int(state.spec.arg))]
        if kind == "corrupt-crc":
            state.hit(t_s)
            data = bytearray(msg.data)
            data[0] ^= 0x5A  # the CRC byte: now it disagrees with the payload
            return [_copy(msg, bytes(data))]
        decoded = self.codec.decode(msg)
        if not isinstance(decoded, Decoded):
            return [msg]  # what the sender sends is already broken: leave it
        if kind == "stick":
            sig = state.spec.signal
            if state.held is None:
                state.held = state.spec.arg if state.spec.arg is not None \
                    else decoded.values.get(sig, math.nan)
            state.hit(t_s)
            return [self._encode(decoded, msg, decoded.counter, {sig: state.held})]
        if kind == "freeze-counter":
            if state.counter is None:
                state.counter = decoded.counter
            state.hit(t_s)
            return [self._encode(decoded, msg, state.counter, {})]
        if kind == "slow":
            k, state.seen = state.seen, state.seen + 1
            if state.counter is None:
                state.counter = decoded.counter
            state.hit(t_s)
            if k % int(state.spec.arg):
                return []
            counter, state.counter = state.counter, (state.counter + 1) % e2e.COUNTER_MODULO
            return [self._encode(decoded, msg, counter, {})]
        raise AssertionError(kind)

    def _encode(self, decoded: Decoded, msg: can.Message, counter: int,
                changes: dict[str, float]) -> can.Message:
        values = dict(decoded.values) | dict.fromkeys(decoded.not_available, math.nan)
        values |= changes
        return self.codec.encode(decoded.name, values, counter, timestamp=msg.timestamp,
                                 saturate=True).message


def _copy(msg: can.Message, data: bytes | None = None) -> can.Message:
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id,
                       data=bytes(msg.data) if data is None else data, dlc=msg.dlc,
                       is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch)
