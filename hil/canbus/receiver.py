"""Stateful receive path: codec + per-stream alive-counter check, E2E state and freshness."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import can

from hil.canbus.codec import Codec, Decoded, Rejected, RejectKind
from hil.canbus.e2e import (
    COUNTER_MODULO,
    CheckStatus,
    CounterCheck,
    E2EStateMachine,
    StateMachineConfig,
    StreamState,
)

# Rejects of a standard data frame with a stream's identifier: errors of that stream. (An
# extended or error frame whose id bits happen to equal a stream's id is not one.)
_STREAM_ERRORS = {RejectKind.BAD_CRC, RejectKind.WRONG_DLC, RejectKind.OUT_OF_RANGE}
_SEQUENCE_REJECTS = {
    CheckStatus.WRONG_SEQUENCE: RejectKind.COUNTER_JUMP,
    CheckStatus.REPEATED: RejectKind.REPEATED,
}


@dataclass(frozen=True, slots=True)
class StreamHealth:
    name: str
    state: StreamState
    fresh: bool
    age_s: float | None
    frames_ok: int
    frames_rejected: int

    @property
    def valid(self) -> bool:
        return self.fresh and self.state is StreamState.VALID


class _Stream:
    def __init__(self, name: str, max_delta: int, cycle_time_s: float, timeout_s: float,
                 sm_config: StateMachineConfig | None) -> None:
        self.name = name
        self.counter = CounterCheck(max_delta)
        self.sm = E2EStateMachine(sm_config)
        self.timeout_s = timeout_s
        self.counter_wrap_s = COUNTER_MODULO * cycle_time_s
        self.last_rx_s: float | None = None
        self.last_frame_s: float | None = None  # the last decoded frame, repeats included
        self.frames_ok = 0
        self.frames_rejected = 0
        self.resyncs = 0


class FrameReceiver:
    """Decode frames, check alive counters, and keep per-stream health.

    Counts every rejected frame by kind in :attr:`rejects`. The stream's freshness uses the
    ``now`` the caller passes (the injected clock), never the wall clock.
    """

    def __init__(self, codec: Codec, *, timeout_cycles: float = 3.0,
                 sm_config: StateMachineConfig | None = None) -> None:
        self.codec = codec
        self.rejects: Counter[RejectKind] = Counter()
        self.accepted: Counter[str] = Counter()
        self._streams = {
            name: _Stream(name, spec.max_delta_counter, spec.cycle_time_s,
                          timeout_cycles * spec.cycle_time_s, sm_config)
            for name, spec in codec.contract.messages.items()
            if spec.protected
        }

    def receive(self, msg: can.Message, now_s: float) -> Decoded | Rejected:
        """``now_s`` is the receiver's clock at reception; freshness is judged on it."""
        result = self.codec.decode(msg)
        if isinstance(result, Rejected):
            self._reject(result)
            return result
        stream = self._streams.get(result.name)
        if stream is None:
            self.accepted[result.name] += 1
            return result
        if stream.last_frame_s is not None and \
                now_s - stream.last_frame_s >= stream.counter_wrap_s:
            # After a silence as long as the counter's wrap (16 periods) it cannot tell a
            # jump from the frames it missed: start its check afresh, as E2E profile 2
            # resynchronises after a timeout. The silence itself is the caller's to report
            # (stale input); a shorter hole is still a counter jump when it is one.
            stream.counter.reset()
            stream.resyncs += 1
        stream.last_frame_s = now_s
        status = stream.counter.check(result.counter)
        stream.sm.update(status)
        if status is not CheckStatus.REPEATED:  # a stuck sender does not keep a stream fresh
            stream.last_rx_s = now_s
        kind = _SEQUENCE_REJECTS.get(status)
        if kind is not None:
            rejected = Rejected(kind, result.frame_id, result.timestamp,
                                f"{result.name}: counter {result.counter} after a {status.value}")
            self.rejects[kind] += 1
            stream.frames_rejected += 1
            return rejected
        stream.frames_ok += 1
        self.accepted[result.name] += 1
        # Built directly: dataclasses.replace is five times the cost, once per frame.
        return Decoded(result.name, result.frame_id, result.timestamp, result.counter,
                       result.values, result.not_available, status)

    def _reject(self, rejected: Rejected) -> None:
        self.rejects[rejected.kind] += 1
        if rejected.kind not in _STREAM_ERRORS:  # not a data frame of that stream at all
            return
        spec = self.codec.contract.by_id(rejected.frame_id)
        if spec is None or spec.name not in self._streams:
            return
        stream = self._streams[spec.name]
        stream.frames_rejected += 1
        # Any failed check of a protected frame counts as an error in the stream's window.
        stream.sm.update(CheckStatus.WRONG_CRC)

    def health(self, name: str, now_s: float) -> StreamHealth:
        stream = self._streams[name]
        age = None if stream.last_rx_s is None else now_s - stream.last_rx_s
        fresh = age is not None and age <= stream.timeout_s
        return StreamHealth(name, stream.sm.state, fresh, age, stream.frames_ok,
                            stream.frames_rejected)

    def stream_names(self) -> list[str]:
        return list(self._streams)

    def resyncs(self, name: str) -> int:
        """How often the stream's counter check started afresh after a silence of a wrap."""
        return self._streams[name].resyncs

    def state_transitions(self, name: str) -> int:
        return self._streams[name].sm.transitions
