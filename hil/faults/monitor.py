"""What a fault did to the daemon and the damper ECU, read off the bus.

:class:`FaultMonitor` is a listener on the same bus: it keeps the changes of the daemon's
PredStatus (PredValid and its reason bits) and of the ECU's DamperStatus (mode), on the
injector's run time line. :meth:`FaultMonitor.outcome` then says, per fault: how long after
the fault first acted the daemon flagged it (the first PredStatus with PredValid = 0) and the
ECU fell back (the first DamperStatus out of Preview), and how long after it last acted each
came back.
"""

from __future__ import annotations

import bisect
import threading
from collections.abc import Callable
from dataclasses import dataclass

import can

from hil.canbus.bus_facts import (
    DAMPER_MODE_SIGNAL,
    DAMPER_STATUS_MESSAGE,
    PRED_STATUS_MESSAGE,
    PRED_VALID_SIGNAL,
    REASON_PREFIX,
    DamperMode,
    Reason,
)
from hil.canbus.codec import Codec, Decoded
from hil.faults.injector import FaultState

PREVIEW = DamperMode.PREVIEW


def mode_name(value: int) -> str:
    """DamperStatus.DamperMode as the ECU's log spells it (``skyhook``)."""
    try:
        return DamperMode(value).name.lower().replace("_", "")
    except ValueError:
        return str(value)


@dataclass(frozen=True)
class FaultOutcome:
    fault: str
    frames: int  # frames the injector dropped, changed or added
    first_s: float | None  # run time the fault first acted
    last_s: float | None
    valid_before: bool | None  # the prediction was valid when it began
    detected_after_s: float | None  # first PredValid = 0 from first_s
    reasons: tuple[str, ...]  # the reason bits from then until valid again (horizon)
    ecu_mode_before: str | None
    ecu_fallback_after_s: float | None  # first DamperStatus out of Preview from first_s
    ecu_mode: str | None  # the mode it fell back to
    recovered_after_s: float | None  # first PredValid = 1 from last_s
    ecu_recovered_after_s: float | None  # first DamperStatus in Preview again from last_s

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


#: A flag or fallback later than this after the fault's last action is not its doing (the
#: end of a run, another fault).
REACTION_HORIZON_S = 0.5


class FaultMonitor(can.Listener):
    def __init__(self, codec: Codec, run_time: Callable[[], float],
                 horizon_s: float = REACTION_HORIZON_S) -> None:
        self.codec = codec
        self.run_time = run_time
        self.horizon_s = horizon_s
        self._lock = threading.Lock()
        # Changes only: (run time, value).
        self.status: list[tuple[float, tuple[bool, tuple[str, ...]]]] = []
        self.modes: list[tuple[float, int]] = []
        self._status_id = codec.contract.message(PRED_STATUS_MESSAGE).frame_id
        self._damper_id = codec.contract.message(DAMPER_STATUS_MESSAGE).frame_id

    def on_message_received(self, msg: can.Message) -> None:
        self.observe(msg, self.run_time())

    def observe(self, msg: can.Message, t_s: float) -> None:
        if msg.arbitration_id not in (self._status_id, self._damper_id):
            return
        decoded = self.codec.decode(msg)
        if not isinstance(decoded, Decoded):
            return
        with self._lock:
            if decoded.name == PRED_STATUS_MESSAGE:
                v = decoded.values
                value = (v.get(PRED_VALID_SIGNAL) == 1,
                         tuple(sorted(r.value.removeprefix(REASON_PREFIX) for r in Reason
                                      if v.get(r) == 1)))
                if not self.status or self.status[-1][1] != value:
                    self.status.append((t_s, value))
            else:
                mode = int(decoded.values.get(DAMPER_MODE_SIGNAL, -1))
                if not self.modes or self.modes[-1][1] != mode:
                    self.modes.append((t_s, mode))

    def prediction_now(self) -> dict[str, object] | None:
        """The daemon's prediction as its latest PredStatus says (valid, reasons, since
        when in run time); None before the first one."""
        with self._lock:
            if not self.status:
                return None
            since_s, (valid, reasons) = self.status[-1]
        return {"valid": valid, "reasons": list(reasons), "since_s": since_s}

    def outcomes(self, states: list[FaultState]) -> list[FaultOutcome]:
        """One outcome per fault as given: the states of one text (a legacy name's several
        faults) taken together."""
        merged: dict[str, FaultState] = {}
        for st in states:
            m = merged.setdefault(st.spec.text, FaultState(st.spec))
            if st.first_s is not None:
                m.first_s = st.first_s if m.first_s is None else min(m.first_s, st.first_s)
                m.last_s = st.last_s if m.last_s is None else max(m.last_s, st.last_s)
            m.frames += st.frames
        return [self.outcome(st) for st in merged.values()]

    def outcome(self, state: FaultState) -> FaultOutcome:
        with self._lock:
            status, modes = list(self.status), list(self.modes)
        first, last = state.first_s, state.last_s
        before = _value_at(status, first)
        mode_before = _value_at(modes, first)
        detected = reasons = fallback = ecu_mode = recovered = ecu_back = None
        if first is not None:
            until = (last if last is not None else first) + self.horizon_s
            hit = _first(status, first, lambda v: not v[0])
            if hit is not None and hit[0] <= until:
                detected, reasons = hit[0] - first, _reasons_while_invalid(status, hit[0],
                                                                           until)
            fell = _first(modes, first, lambda m: m != PREVIEW)
            if fell is not None and mode_before == PREVIEW and fell[0] <= until:
                fallback, ecu_mode = fell[0] - first, mode_name(fell[1])
        if last is not None and detected is not None:
            back = _first(status, first + detected, lambda v: v[0])
            if back is not None:
                recovered = max(0.0, back[0] - last)
        if last is not None and fallback is not None:
            again = _first(modes, first + fallback, lambda m: m == PREVIEW)
            if again is not None:
                ecu_back = max(0.0, again[0] - last)
        return FaultOutcome(
            state.spec.text, state.frames, first, last,
            None if before is None else before[0], detected, tuple(reasons or ()),
            None if mode_before is None else mode_name(mode_before),
            fallback, ecu_mode, recovered, ecu_back)


def _reasons_while_invalid(status, from_s: float, until_s: float) -> tuple[str, ...]:  # type: ignore[no-untyped-def]
    """Every reason bit of the invalid stretch that begins at ``from_s``, up to its end or
    ``until_s``: a fault whose first invalid status says only StaleInput (the sender
    stalled as it began) is still seen for what it is a cycle later."""
    seen: set[str] = set()
    i = max(0, bisect.bisect_right([t for t, _ in status], from_s) - 1)
    for t, (valid, reasons) in status[i:]:
        if t > until_s or (valid and t > from_s):
            break
        if not valid:
            seen.update(reasons)
    return tuple(sorted(seen))


def _value_at(changes: list[tuple[float, object]], t_s: float | None):  # type: ignore[no-untyped-def]
    """The value in force just before ``t_s``."""
    if t_s is None:
        return None
    i = bisect.bisect_left([t for t, _ in changes], t_s)
    return changes[i - 1][1] if i else None


def _first(changes, t_s: float, want):  # type: ignore[no-untyped-def]
    """The first change at or after ``t_s`` to a value ``want`` accepts, or the value in
    force at ``t_s`` if it does (time ``t_s``)."""
    i = bisect.bisect_right([t for t, _ in changes], t_s)
    if i and want(changes[i - 1][1]):
        return (t_s, changes[i - 1][1])
    for t, value in changes[i:]:
        if want(value):
            return (t, value)
    return None


def format_outcomes(outcomes: list[FaultOutcome]) -> str:
    """A table: one fault per line."""
    def ms(value: float | None) -> str:
        return "-" if value is None else f"{value * 1e3:.0f}"

    lines = [f"{'fault':34} {'frames':>6} {'flag ms':>8} {'reasons':24} {'ECU ms':>7} "
             f"{'to':9} {'back ms':>8} {'ECU back':>8}"]
    for o in outcomes:
        lines.append(f"{o.fault[:34]:34} {o.frames:6d} {ms(o.detected_after_s):>8} "
                     f"{','.join(o.reasons)[:24]:24} {ms(o.ecu_fallback_after_s):>7} "
                     f"{(o.ecu_mode or '-'):9} {ms(o.recovered_after_s):>8} "
                     f"{ms(o.ecu_recovered_after_s):>8}")
    return "\n".join(lines)
