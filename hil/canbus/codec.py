"""Encode and decode the contract's frames through cantools, with E2E protection.

Decoding never raises: every bad input becomes a :class:`Rejected` with a kind a caller can
count. Encoding raises :class:`~hil.errors.EncodeError` for caller mistakes, or with
``saturate=True`` clamps out-of-range values (and maps NaN to the signal's SNA value) and
reports which signals it touched, which is what a real-time sender wants.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import can
from cantools.database.can import Message

from hil.canbus import e2e
from hil.canbus.contract import BusContract, MessageSpec
from hil.errors import EncodeError

SNA = "SNA"


class RejectKind(StrEnum):
    UNKNOWN_ID = "unknown_id"
    WRONG_DLC = "wrong_dlc"
    BAD_CRC = "bad_crc"
    COUNTER_JUMP = "counter_jump"
    REPEATED = "repeated"
    OUT_OF_RANGE = "out_of_range"
    REMOTE_FRAME = "remote_frame"
    ERROR_FRAME = "error_frame"
    EXTENDED_ID = "extended_id"
    FD_FRAME = "fd_frame"
    MALFORMED = "malformed"


@dataclass(frozen=True, slots=True)
class Decoded:
    """A frame that passed every stateless check. ``values`` are physical, in the DBC's units,
    without the CRC and counter; signals at their SNA raw value are in ``not_available``
    instead."""

    name: str
    frame_id: int
    timestamp: float
    counter: int
    values: Mapping[str, float]
    not_available: frozenset[str] = frozenset()
    e2e_status: e2e.CheckStatus | None = None  # set by FrameReceiver


@dataclass(frozen=True, slots=True)
class Rejected:
    kind: RejectKind
    frame_id: int
    timestamp: float
    detail: str


@dataclass(frozen=True, slots=True)
class Encoded:
    message: can.Message
    saturated: frozenset[str]
    not_available: frozenset[str]


@dataclass(frozen=True, slots=True)
class _SignalInfo:
    name: str
    minimum: float
    maximum: float
    tolerance: float  # half a quantisation step: the rounding of raw values
    sna_raw: int | None


@dataclass(frozen=True, slots=True)
class _Bits:
    """A signal as a shift and mask of the frame read as one little-endian integer."""

    name: str
    start: int
    mask: int
    sign_bit: int  # 0: unsigned
    conversion: Any  # cantools' own raw <-> physical conversion of the signal


def _bit_layout(message: Message) -> dict[str, _Bits] | None:
    """Every signal of ``message`` as shifts and masks, or None where only cantools' general
    path can handle it (big-endian, floating-point or multiplexed signals)."""
    if message.is_multiplexed():
        return None
    layout = {}
    for sig in message.signals:
        if sig.byte_order != "little_endian" or sig.is_float:
            return None
        layout[sig.name] = _Bits(sig.name, sig.start, (1 << sig.length) - 1,
                                 1 << (sig.length - 1) if sig.is_signed else 0, sig.conversion)
    return layout


class _MessageCodec:
    def __init__(self, spec: MessageSpec, message: Message, bit_layout: bool = True) -> None:
        self.spec = spec
        self.message = message
        self.bits = _bit_layout(message) if bit_layout else None
        self.signals: dict[str, _SignalInfo] = {}
        for name in spec.payload_signals:
            sig = message.get_signal_by_name(name)
            choices = sig.choices or {}
            sna = next((int(raw) for raw, label in choices.items() if str(label) == SNA), None)
            lo = sig.minimum if sig.minimum is not None else -math.inf
            hi = sig.maximum if sig.maximum is not None else math.inf
            self.signals[name] = _SignalInfo(name, lo, hi, abs(sig.scale) / 2, sna)
        self.physical = [message.get_signal_by_name(n) for n in spec.payload_signals]
        #: Per payload signal: name, shift, mask, sign bit, cantools' scale and offset (the
        #: same int or float objects its conversion computes with), the range widened by
        #: half a step, the SNA raw value (None: none).
        self.fields = None if self.bits is None else tuple(
            (n, self.bits[n].start, self.bits[n].mask, self.bits[n].sign_bit, sig.scale,
             sig.offset, self.signals[n].minimum - self.signals[n].tolerance,
             self.signals[n].maximum + self.signals[n].tolerance, self.signals[n].sna_raw)
            for n, sig in zip(spec.payload_signals, self.physical, strict=True))


def _as_float(value: float) -> float:
    """A scaled value as a float; an integer beyond the float range (cantools scales in
    integers when the DBC's factor and offset are integers) is an infinity."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def _fmt_id(frame_id: int) -> str:
    return f"0x{frame_id:03X}"


class Codec:
    """Stateless frame codec for one :class:`BusContract`; built once, used per frame.

    Frames of little-endian integer signals (all of the project's DBC) are packed and
    unpacked as one integer with precomputed shifts and masks, through cantools' own
    conversions of each signal: the same bytes and values as cantools' general path
    (``bit_layout=False``, which the tests hold it to): an ImuAccel frame decodes in 4.0
    instead of 7.3 µs and encodes in 7.5 instead of 11.1 µs on this machine."""

    def __init__(self, contract: BusContract, *, bit_layout: bool = True) -> None:
        self.contract = contract
        self._by_name = {
            name: _MessageCodec(spec, contract.cantools_message(name), bit_layout)
            for name, spec in contract.messages.items()
        }
        self._by_id = {c.spec.frame_id: c for c in self._by_name.values()}

    # ----------------------------------------------------------------- encode
    def encode(
        self,
        name: str,
        values: Mapping[str, float],
        counter: int,
        *,
        timestamp: float = 0.0,
        saturate: bool = False,
    ) -> Encoded:
        codec = self._by_name.get(name)
        if codec is None:
            raise EncodeError(f"no message {name!r} in {self.contract.path.name}")
        missing = [s for s in codec.spec.payload_signals if s not in values]
        extra = [s for s in values if s not in codec.signals]
        if missing or extra:
            raise EncodeError(f"{name}: missing signals {missing}, unknown signals {extra}")
        phys: dict[str, float | str] = {}
        saturated: set[str] = set()
        not_available: set[str] = set()
        for sig_name, info in codec.signals.items():
            value = float(values[sig_name])
            if math.isnan(value):
                if not saturate or info.sna_raw is None:
                    why = " (the signal has no SNA value)" if info.sna_raw is None else ""
                    raise EncodeError(f"{name}.{sig_name}: NaN{why}")
                phys[sig_name] = SNA
                not_available.add(sig_name)
                continue
            if value < info.minimum or value > info.maximum:
                if not saturate:
                    raise EncodeError(
                        f"{name}.{sig_name} = {value!r} outside [{info.minimum}, {info.maximum}]"
                    )
                value = min(max(value, info.minimum), info.maximum)
                saturated.add(sig_name)
            phys[sig_name] = value
        spec = codec.spec
        if spec.protected:
            phys[spec.crc_signal] = 0
            phys[spec.counter_signal] = counter % e2e.COUNTER_MODULO
        if codec.bits is not None:
            data = _pack(codec, phys)
        else:
            # strict=False: the ranges were checked (or saturated) above; cantools' own
            # check would repeat it at a quarter of the encode time.
            data = codec.message.encode(phys, scaling=True, padding=False, strict=False)
        if spec.protected:
            data = bytes(e2e.protect(data, counter, spec.data_ids))
        msg = can.Message(
            timestamp=timestamp,
            arbitration_id=spec.frame_id,
            is_extended_id=False,
            data=data,
        )
        return Encoded(msg, frozenset(saturated), frozenset(not_available))

    # ----------------------------------------------------------------- decode
    def decode(self, msg: can.Message) -> Decoded | Rejected:
        """Classify and decode one frame; never raises."""
        try:
            return self._decode(msg)
        except Exception as exc:  # a last line of defence: a loop must never die on input
            fid = getattr(msg, "arbitration_id", None)
            return Rejected(RejectKind.MALFORMED, fid if isinstance(fid, int) else -1,
                            float(getattr(msg, "timestamp", 0.0) or 0.0),
                            f"undecodable frame: {type(exc).__name__}: {exc}")

    def _decode(self, msg: can.Message) -> Decoded | Rejected:
        ts = float(msg.timestamp)
        fid = int(msg.arbitration_id)
        if msg.is_error_frame:
            return Rejected(RejectKind.ERROR_FRAME, fid, ts, f"error frame (class 0x{fid:X})")
        if msg.is_remote_frame:
            return Rejected(RejectKind.REMOTE_FRAME, fid, ts, f"remote frame {_fmt_id(fid)}")
        if msg.is_fd:
            return Rejected(RejectKind.FD_FRAME, fid, ts, f"CAN FD frame {_fmt_id(fid)}")
        if msg.is_extended_id:
            return Rejected(RejectKind.EXTENDED_ID, fid, ts, f"29-bit frame 0x{fid:08X}")
        codec = self._by_id.get(fid)
        if codec is None:
            return Rejected(RejectKind.UNKNOWN_ID, fid, ts, f"unknown frame id {_fmt_id(fid)}")
        spec = codec.spec
        data = bytes(msg.data)
        if len(data) != spec.length_bytes or msg.dlc != spec.length_bytes:
            return Rejected(RejectKind.WRONG_DLC, fid, ts,
                            f"{spec.name} ({_fmt_id(fid)}): DLC {msg.dlc} with {len(data)} "
                            f"data bytes, expected {spec.length_bytes}")
        if spec.protected and not e2e.crc_ok(data, spec.data_ids):
            return Rejected(RejectKind.BAD_CRC, fid, ts,
                            f"{spec.name} ({_fmt_id(fid)}): CRC 0x{data[0]:02X}, expected "
                            f"0x{e2e.profile2_crc(data, spec.data_ids):02X}")
        if codec.fields is not None:
            return _decode_fields(codec, data, fid, ts)
        raw = codec.message.decode(data, decode_choices=False, scaling=False)
        values: dict[str, float] = {}
        not_available: set[str] = set()
        for sig in codec.physical:
            raw_value = raw[sig.name]
            info = codec.signals[sig.name]
            if info.sna_raw is not None and raw_value == info.sna_raw:
                not_available.add(sig.name)
                continue
            value = _as_float(sig.conversion.raw_to_scaled(raw_value, decode_choices=False))
            # Not finite (a float signal's NaN or inf bits, a factor that overflows): out
            # of range whatever the DBC's range says, even when it gives none.
            if not (math.isfinite(value)
                    and info.minimum - info.tolerance <= value <= info.maximum + info.tolerance):
                return Rejected(RejectKind.OUT_OF_RANGE, fid, ts,
                                f"{spec.name}.{sig.name} = {value:g} outside "
                                f"[{info.minimum:g}, {info.maximum:g}]")
            values[sig.name] = value
        counter = e2e.counter_of(data) if spec.protected else 0
        return Decoded(spec.name, fid, ts, counter, values, frozenset(not_available))


def _decode_fields(codec: _MessageCodec, data: bytes, fid: int, ts: float
                   ) -> Decoded | Rejected:
    """The payload of a frame that passed its DLC and CRC checks, from its bits: what the
    cantools path gives (``raw * scale + offset`` is its linear conversion), inline."""
    assert codec.fields is not None
    word = int.from_bytes(data, "little")
    values: dict[str, float] = {}
    not_available: list[str] = []
    for name, start, mask, sign_bit, scale, offset, lo, hi, sna_raw in codec.fields:
        raw = (word >> start) & mask
        if raw & sign_bit:
            raw -= sign_bit << 1  # two's complement
        if raw == sna_raw:
            not_available.append(name)
            continue
        value = _as_float(raw * scale + offset)
        if not lo <= value <= hi:
            info = codec.signals[name]
            return Rejected(RejectKind.OUT_OF_RANGE, fid, ts,
                            f"{codec.spec.name}.{name} = {value:g} outside "
                            f"[{info.minimum:g}, {info.maximum:g}]")
        values[name] = value
    counter = e2e.counter_of(data) if codec.spec.protected else 0
    return Decoded(codec.spec.name, fid, ts, counter, values,
                   frozenset(not_available) if not_available else _NONE)


_NONE: frozenset[str] = frozenset()


def _pack(codec: _MessageCodec, phys: Mapping[str, float | str]) -> bytes:
    """``phys`` (physical values, ``SNA`` by name) as the frame's bytes, unused bits 0."""
    assert codec.bits is not None
    word = 0
    for name, value in phys.items():
        bits = codec.bits[name]
        if isinstance(value, str):
            raw = bits.conversion.choice_to_number(value)
        elif name in codec.signals:
            raw = bits.conversion.numeric_scaled_to_raw(value)
        else:  # the CRC and counter: raw already
            raw = int(value)
        word |= (int(raw) & bits.mask) << bits.start
    return word.to_bytes(codec.spec.length_bytes, "little")


class Packer:
    """Sender side: owns one alive counter per message and fills counter and CRC itself."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self._counters: dict[str, int] = {}

    def pack(self, name: str, values: Mapping[str, float], *, timestamp: float = 0.0,
             saturate: bool = False) -> Encoded:
        counter = self._counters.get(name, 0)
        encoded = self.codec.encode(name, values, counter, timestamp=timestamp, saturate=saturate)
        self._counters[name] = (counter + 1) % e2e.COUNTER_MODULO
        return encoded
