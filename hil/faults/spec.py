"""What a fault is: ``KIND:TARGET[=ARG]@START[+DURATION]``, checked against the DBC.

Times are seconds (``3``, ``3s``, ``250ms``) from the run's origin (a replay's first frame
sent, a closed loop's track time 0); without ``+DURATION`` a fault lasts to the end. For the
HTTP endpoint ``@+0.5`` means half a second from now.

==================  ===========================================================  =========
kind                what the sender does, from START for DURATION                 ARG
==================  ===========================================================  =========
drop:MSG            sends none of MSG's frames (a dropout)
delay:MSG=ARG       sends each MSG frame ARG later (its order among MSG kept)      seconds
repeat:MSG=ARG      sends each MSG frame ARG more times, same counter             count (1)
freeze-counter:MSG  sends MSG with its alive counter frozen (CRC recomputed)
corrupt-crc:MSG     sends MSG with a wrong CRC
stick:MSG.SIG=ARG   holds signal SIG at ARG, or at its value at START (CRC right)  value
slow:MSG=ARG        a sensor clock ARG times slower: every ARG-th frame, with      factor (2)
                    consecutive counters
burst:ID=ARG        adds ARG frames per second of frame ID (unrelated traffic)     rate
==================  ===========================================================  =========
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass

from hil.canbus.bus_facts import (
    PRED_HEARTBEAT_MESSAGE,
    PRED_STATUS_MESSAGE,
    PRED_VALID_SIGNAL,
    PREDICTION_MESSAGES,
)
from hil.canbus.contract import BusContract

KINDS = ("drop", "delay", "repeat", "freeze-counter", "corrupt-crc", "stick", "slow", "burst")
_NEEDS_ARG = {"delay"}
_DEFAULT_ARG = {"repeat": 1.0, "slow": 2.0, "burst": 4000.0}
_SYNTAX = "KIND:TARGET[=ARG]@START[+DURATION], e.g. drop:ImuAccel@3+0.2"
_TIME = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(ms|s)?\s*$")


class FaultSpecError(ValueError):
    """A fault that cannot be injected; the message is one line naming it and why."""

    def __init__(self, text: str, why: str) -> None:
        super().__init__(f"fault {text!r}: {why}")
        self.text, self.why = text, why


@dataclass(frozen=True)
class FaultSpec:
    kind: str
    message: str | None  # the DBC message (None for a burst)
    signal: str | None  # stick only
    arg: float | None  # see the table; None = the kind's default (stick: held value)
    start_s: float
    duration_s: float | None  # None: to the end
    frame_id: int  # the message's id, or the burst's
    relative: bool = False  # START counted from when the fault was given (the endpoint)
    text: str = ""

    @property
    def end_s(self) -> float:
        return math.inf if self.duration_s is None else self.start_s + self.duration_s

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    def at(self, origin_s: float) -> FaultSpec:
        """A relative fault placed on the run's time line (given at ``origin_s``)."""
        if not self.relative:
            return self
        return FaultSpec(self.kind, self.message, self.signal, self.arg,
                         origin_s + self.start_s, self.duration_s, self.frame_id, False,
                         self.text)


def seconds(text: str, what: str, fault: str) -> float:
    m = _TIME.match(text)
    if m is None:
        raise FaultSpecError(fault, f"{what} {text!r} is not a time (3, 3s, 250ms)")
    value = float(m.group(1))
    return value / 1000.0 if m.group(2) == "ms" else value


#: The closed loop's first fault names (``--inject stale@10-10.5``), as injector faults on
#: the daemon's transmissions.
LEGACY = {"stale": tuple(f"drop:{m}" for m in (*PREDICTION_MESSAGES, PRED_STATUS_MESSAGE,
                                               PRED_HEARTBEAT_MESSAGE)),
          "corrupt": (f"corrupt-crc:{PREDICTION_MESSAGES[0]}",),
          "invalid": (f"stick:{PRED_STATUS_MESSAGE}.{PRED_VALID_SIGNAL}=0",)}
_LEGACY = re.compile(r"^(stale|corrupt|invalid)@([0-9.]+)s?-([0-9.]+)s?$")


def parse_faults(text: str, contract: BusContract) -> list[FaultSpec]:
    """:func:`parse_fault`, or a legacy ``stale|corrupt|invalid@T0-T1`` (several faults)."""
    m = _LEGACY.match(text.strip())
    if m is None:
        return [parse_fault(text, contract)]
    kind, t0, t1 = m.group(1), float(m.group(2)), float(m.group(3))
    if not t1 > t0:
        raise FaultSpecError(text, "it must end after it starts")
    return [dataclasses.replace(parse_fault(f"{f}@{t0!r}+{t1 - t0!r}", contract), text=text)
            for f in LEGACY[kind]]


def parse_fault(text: str, contract: BusContract) -> FaultSpec:
    """The fault ``text`` describes; :class:`FaultSpecError` (one line) when the DBC has no
    such message or signal, or the text does not follow the syntax."""
    if "@" not in text:
        raise FaultSpecError(text, f"no @START ({_SYNTAX})")
    head, when = text.rsplit("@", 1)
    relative = when.startswith("+")
    when = when[1:] if relative else when
    start_text, _, dur_text = when.partition("+")
    start_s = seconds(start_text, "start", text)
    duration_s = seconds(dur_text, "duration", text) if dur_text else None
    if duration_s is not None and duration_s <= 0:
        raise FaultSpecError(text, "the duration must be positive")
    kind, _, rest = head.partition(":")
    kind = kind.strip()
    if kind not in KINDS:
        raise FaultSpecError(text, f"kind {kind!r} is not one of {', '.join(KINDS)}")
    target, _, arg_text = rest.partition("=")
    target = target.strip()
    if not target:
        raise FaultSpecError(text, f"no target ({_SYNTAX})")
    arg = None
    if arg_text:
        if kind == "delay":
            arg = seconds(arg_text, "delay", text)
        else:
            try:
                arg = float(arg_text)
            except ValueError:
                raise FaultSpecError(text, f"{arg_text!r} is not a number") from None
    elif kind in _NEEDS_ARG:
        raise FaultSpecError(text, f"{kind} needs =ARG (e.g. {kind}:ImuAccel=30ms@3)")
    arg = _DEFAULT_ARG.get(kind) if arg is None else arg
    if kind == "burst":
        try:
            frame_id = int(target, 0)
        except ValueError:
            raise FaultSpecError(text, f"a burst's target is a frame id (0x7E0), got "
                                 f"{target!r}") from None
        if not 0 <= frame_id <= 0x7FF:
            raise FaultSpecError(text, f"0x{frame_id:X} is not an 11-bit id")
        if contract.by_id(frame_id) is not None:
            raise FaultSpecError(text, f"0x{frame_id:X} is {contract.by_id(frame_id).name}"
                                 " of the contract; a burst is unrelated traffic")
        return _checked(FaultSpec(kind, None, None, arg, start_s, duration_s, frame_id,
                                  relative, text))
    name, _, signal = target.partition(".")
    if name not in contract.messages:
        raise FaultSpecError(text, f"no message {name!r} in {contract.path.name} (known: "
                             f"{', '.join(sorted(contract.messages))})")
    spec = contract.message(name)
    if kind == "stick":
        if not signal or signal not in spec.payload_signals:
            raise FaultSpecError(text, "stick needs MESSAGE.SIGNAL, one of "
                                 + ", ".join(f"{name}.{s}" for s in spec.payload_signals))
    elif signal:
        raise FaultSpecError(text, f"{kind} applies to a whole message, not a signal")
    if kind in ("freeze-counter", "corrupt-crc") and not spec.protected:
        raise FaultSpecError(text, f"{name} carries no alive counter or CRC")
    return _checked(FaultSpec(kind, name, signal or None, arg, start_s, duration_s,
                              spec.frame_id, relative, text))


def _checked(spec: FaultSpec) -> FaultSpec:
    text = spec.text
    if spec.kind == "repeat" and not (spec.arg >= 1 and float(spec.arg).is_integer()):
        raise FaultSpecError(text, "repeat takes a whole count of 1 or more")
    if spec.kind == "slow" and not (spec.arg >= 2 and float(spec.arg).is_integer()):
        raise FaultSpecError(text, "slow takes a whole factor of 2 or more")
    if spec.kind == "burst" and not 0 < spec.arg <= 20000:
        raise FaultSpecError(text, "a burst rate is 1 to 20000 frames per second")
    if spec.kind == "delay" and not spec.arg > 0:
        raise FaultSpecError(text, "the delay must be positive")
    if spec.arg is not None and not math.isfinite(spec.arg):
        raise FaultSpecError(text, "the argument must be finite")
    return spec
