"""Hostile CAN traffic for tests/test_fuzz_ingest.py, and its oracle.

A :class:`Recipe` names one frame to put on the bus: a :class:`Mutation` and 64 bits of
entropy for its details (which stream, which id, which bits). Hypothesis draws lists of
them (:func:`recipes`); :func:`random_recipes` gives the same from a seed, for the runs that
want volume and not search. A :class:`Traffic` turns recipes into ``can.Message`` objects
beside genuine sensor traffic (ImuAccel and ImuRate every 2 ms, WheelSpeeds every 10 ms),
with its own alive counters and clock, and asks its :class:`Oracle` what the receive path
must make of each frame.

The oracle is written from the bus contract's rules, not from the codec: classification in
the codec's documented order (error, remote, FD, extended, unknown id, DLC, CRC, range,
alive counter), raw values unpacked by cantools, the CRC from cantools' own profile-2
implementation, and per input stream the time-order rule (a frame stamped before the
previous frame of its stream, or stamped with no time at all, NaN or infinite, is a fault).

``python -m tests.fuzz_frames [libFuzzer flags]`` runs the same receive path under atheris
(coverage-guided, from raw bytes) when atheris is installed.
"""

from __future__ import annotations

import math
import random
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import can
from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import strategies as st

from dbc import DEFAULT_DBC_PATH
from hil.canbus import e2e
from hil.canbus.codec import SNA, Codec, RejectKind
from hil.canbus.contract import BusContract, MessageSpec, load_contract
from hil.node.inputs import INPUT_SIGNALS, OUT_OF_ORDER, RING_OVERFLOW

CONTRACT = load_contract()
CODEC = Codec(CONTRACT)
INPUTS = tuple(INPUT_SIGNALS)  # ImuAccel, ImuRate, WheelSpeeds
IMU = ("ImuAccel", "ImuRate")
PROTECTED = tuple(n for n, s in CONTRACT.messages.items() if s.protected)
OTHERS = tuple(n for n in PROTECTED if n not in INPUTS)  # contract traffic that is no input
CONTRACT_IDS = tuple(sorted(s.frame_id for s in CONTRACT.messages.values()))
FD_LENGTHS = (12, 16, 20, 24, 32, 48, 64)
IMU_PERIOD_S = CONTRACT.message("ImuAccel").cycle_time_s
WHEEL_EVERY = round(CONTRACT.message("WheelSpeeds").cycle_time_s / IMU_PERIOD_S)

#: The kinds a receiver reject can have, and the faults an InputStore can record.
REJECT_KINDS = frozenset(k.value for k in RejectKind)
STORE_FAULT_KINDS = REJECT_KINDS | {OUT_OF_ORDER, RING_OVERFLOW}
OK = "ok"  # receiver outcome prefix: "ok:<message>"
STORED, OTHER = "stored", "other"  # ingest outcome prefixes: "stored:<input>", "other:<msg>"


class Mutation(StrEnum):
    VALID = "valid"  # a genuine input frame with the stream's next counter
    FOREIGN_STD = "foreign_std"  # an 11-bit id the contract does not know, 0..8 random bytes
    EXTENDED = "extended"  # a 29-bit id (some with a contract id's bits), random bytes
    ERROR = "error"  # an error frame
    REMOTE = "remote"  # a remote frame, any id (the inputs' too), DLC 0..8
    FD = "fd"  # a CAN FD frame, 0..8 or 12..64 bytes, any id, some a genuine payload
    CONTRACT_NOISE = "contract_noise"  # a contract id with random bytes, any DLC 0..8
    WRONG_DLC = "wrong_dlc"  # a genuine frame cut or padded to another length, or a DLC
    BAD_CRC = "bad_crc"  # a genuine frame with 1..3 bits flipped
    REPLAY = "replay"  # the stream's last accepted frame again, byte for byte
    JUMP = "jump"  # a genuine frame whose counter moved by 0..15 from the receiver's last
    OUT_OF_RANGE = "out_of_range"  # an IMU frame with values beyond the sensor's range
    RAW = "raw"  # CRC and counter right, raw values anywhere (SNA, extremes, limits)
    TIMESTAMP = "timestamp"  # a genuine input frame stamped far past/future, 0, <0, NaN, inf
    OTHER = "other"  # a genuine frame of a contract message that is no input


#: Mutations that never touch an input stream's data frames (foreign traffic).
FOREIGN = (Mutation.FOREIGN_STD, Mutation.EXTENDED, Mutation.ERROR, Mutation.REMOTE,
           Mutation.FD, Mutation.CONTRACT_NOISE, Mutation.WRONG_DLC, Mutation.BAD_CRC,
           Mutation.REPLAY, Mutation.JUMP, Mutation.RAW, Mutation.OTHER)
_SEQUENCE = frozenset({OK, RejectKind.REPEATED.value, RejectKind.COUNTER_JUMP.value})
#: What the receiver may make of each mutation (``ok`` = any accepted frame); the oracle
#: says which one exactly, and :class:`Traffic` checks it is one of these.
ALLOWED: dict[Mutation, frozenset[str]] = {
    Mutation.VALID: _SEQUENCE,
    Mutation.FOREIGN_STD: frozenset({RejectKind.UNKNOWN_ID.value}),
    Mutation.EXTENDED: frozenset({RejectKind.EXTENDED_ID.value}),
    Mutation.ERROR: frozenset({RejectKind.ERROR_FRAME.value}),
    Mutation.REMOTE: frozenset({RejectKind.REMOTE_FRAME.value}),
    Mutation.FD: frozenset({RejectKind.FD_FRAME.value}),
    Mutation.CONTRACT_NOISE: _SEQUENCE | {RejectKind.WRONG_DLC.value, RejectKind.BAD_CRC.value,
                                          RejectKind.OUT_OF_RANGE.value},
    Mutation.WRONG_DLC: frozenset({RejectKind.WRONG_DLC.value}),
    Mutation.BAD_CRC: frozenset({RejectKind.BAD_CRC.value}),
    Mutation.REPLAY: frozenset({RejectKind.REPEATED.value, OK}),
    Mutation.JUMP: _SEQUENCE,
    Mutation.OUT_OF_RANGE: frozenset({RejectKind.OUT_OF_RANGE.value}),
    Mutation.RAW: _SEQUENCE | {RejectKind.OUT_OF_RANGE.value},
    Mutation.TIMESTAMP: _SEQUENCE,
    Mutation.OTHER: _SEQUENCE,
}


@dataclass(frozen=True, slots=True)
class Recipe:
    mutation: Mutation
    entropy: int


RECIPE_BYTES = 9  # one for the mutation, eight for its entropy


def recipes(mutations: Sequence[Mutation] = tuple(Mutation), *, size: int
            ) -> st.SearchStrategy[list[Recipe]]:
    """Exactly ``size`` recipes, drawn as one byte string. (As a list of ``size`` drawn
    recipes, Hypothesis spends about 0.1 ms per recipe, more than the frame's whole trip
    through the receive path; a byte string costs a few microseconds. Hypothesis keeps an
    example within 8 KiB, so about 800 recipes at most.) Shrinking moves the bytes to zero:
    towards the first of ``mutations`` and entropy 0."""
    kinds = tuple(mutations)

    def parse(blob: bytes) -> list[Recipe]:
        return [Recipe(kinds[blob[i] % len(kinds)],
                       int.from_bytes(blob[i + 1:i + RECIPE_BYTES], "little"))
                for i in range(0, len(blob), RECIPE_BYTES)]

    n = size * RECIPE_BYTES
    return st.binary(min_size=n, max_size=n).map(parse)


def random_recipes(n: int, seed: int, mutations: Sequence[Mutation] = tuple(Mutation)
                   ) -> list[Recipe]:
    r = random.Random(seed)
    return [Recipe(r.choice(mutations), r.getrandbits(64)) for _ in range(n)]


# ---------------------------------------------------------------------------- oracle
@dataclass(frozen=True, slots=True)
class _Sig:
    name: str
    signal: object  # cantools Signal
    lo: float
    hi: float
    tol: float
    sna: int | None
    raw_lo: int
    raw_hi: int


def _sig_table(contract: BusContract, spec: MessageSpec) -> list[_Sig]:
    message = contract.cantools_message(spec.name)
    out = []
    for name in spec.payload_signals:
        sig = message.get_signal_by_name(name)
        sna = next((int(raw) for raw, label in (sig.choices or {}).items()
                    if str(label) == SNA), None)
        n = sig.length
        raw_lo, raw_hi = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if sig.is_signed \
            else (0, (1 << n) - 1)
        out.append(_Sig(name, sig, -math.inf if sig.minimum is None else sig.minimum,
                        math.inf if sig.maximum is None else sig.maximum,
                        abs(float(sig.scale)) / 2, sna, raw_lo, raw_hi))
    return out


def scaled(sig: _Sig, raw: float) -> float:
    """raw * factor + offset as a float (inf where a DBC's factor overflows a float)."""
    s = sig.signal
    value = raw * s.scale + s.offset
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def in_range(sig: _Sig, raw: float) -> bool:
    """The contract's range rule: finite and within [min, max] to half a step."""
    v = scaled(sig, raw)
    return math.isfinite(v) and sig.lo - sig.tol <= v <= sig.hi + sig.tol


class Oracle:
    """What the receiver and the listener must make of each frame, from the contract."""

    def __init__(self, contract: BusContract = CONTRACT) -> None:
        self.contract = contract
        self.sigs = {n: _sig_table(contract, s) for n, s in contract.messages.items()}
        self.last_counter: dict[str, int] = {}  # per stream: counter of the last decoded frame
        self.last_seen: dict[str, float] = {}  # per stream: when a frame last passed the codec
        self.last_time: dict[str, float] = {}  # per input: the previous orderable frame time

    def receive(self, msg: can.Message, now_s: float = 0.0) -> str:
        """The receiver's verdict on ``msg`` received at ``now_s`` (a RejectKind value or
        ``ok:<message>``); updates the streams' counter state as the receiver does."""
        if msg.is_error_frame:
            return RejectKind.ERROR_FRAME.value
        if msg.is_remote_frame:
            return RejectKind.REMOTE_FRAME.value
        if msg.is_fd:
            return RejectKind.FD_FRAME.value
        if msg.is_extended_id:
            return RejectKind.EXTENDED_ID.value
        spec = self.contract.by_id(msg.arbitration_id)
        if spec is None:
            return RejectKind.UNKNOWN_ID.value
        data = bytes(msg.data)
        if len(data) != spec.length_bytes or msg.dlc != spec.length_bytes:
            return RejectKind.WRONG_DLC.value
        if spec.protected and data[0] != compute_profile2_crc(data,
                                                              spec.data_ids[data[1] & 0x0F]):
            return RejectKind.BAD_CRC.value
        raw = self.contract.cantools_message(spec.name).decode(
            data, decode_choices=False, scaling=False)
        for sig in self.sigs[spec.name]:
            if not (sig.sna is not None and raw[sig.name] == sig.sna) \
                    and not in_range(sig, raw[sig.name]):
                return RejectKind.OUT_OF_RANGE.value
        if spec.protected:
            seen = self.last_seen.get(spec.name)
            if seen is not None and now_s - seen >= e2e.COUNTER_MODULO * spec.cycle_time_s:
                self.last_counter.pop(spec.name, None)  # a silence: the check starts afresh
            self.last_seen[spec.name] = now_s
            counter = data[1] & 0x0F
            last = self.last_counter.get(spec.name)
            self.last_counter[spec.name] = counter
            if last is not None:
                delta = (counter - last) % e2e.COUNTER_MODULO
                if delta == 0:
                    return RejectKind.REPEATED.value
                if delta > spec.max_delta_counter:
                    return RejectKind.COUNTER_JUMP.value
        return f"{OK}:{spec.name}"

    def ingest(self, outcome: str, timestamp: float) -> str:
        """The listener's verdict on a frame the receiver judged ``outcome``: the fault kind,
        ``stored:<input>`` or ``other:<message>``."""
        if not outcome.startswith(OK):
            return outcome
        name = outcome[len(OK) + 1:]
        if name not in INPUT_SIGNALS:
            return f"{OTHER}:{name}"
        ts = float(timestamp)
        if not math.isfinite(ts):  # no time at all: cannot be ordered, leaves the order be
            return OUT_OF_ORDER
        last = self.last_time.get(name)
        self.last_time[name] = ts  # later frames are judged against this one, kept or not
        return OUT_OF_ORDER if last is not None and ts < last else f"{STORED}:{name}"

    def fault_stream(self, msg: can.Message) -> str | None:
        """The input stream a fault of this frame concerns (None: no input's data frame)."""
        if msg.is_extended_id or msg.is_error_frame:
            return None
        spec = self.contract.by_id(msg.arbitration_id)
        return spec.name if spec is not None and spec.name in INPUT_SIGNALS else None


# --------------------------------------------------------------------------- traffic
@dataclass(frozen=True, slots=True)
class Frame:
    msg: can.Message
    mutation: Mutation | None  # None: genuine background traffic
    outcome: str  # Oracle.receive
    ingest: str  # Oracle.ingest
    stream: str | None  # Oracle.fault_stream

    @property
    def is_fault(self) -> bool:
        return not self.ingest.startswith((STORED, OTHER))


def _special_times(r: random.Random, now_s: float) -> float:
    return r.choice((
        now_s - r.uniform(1e-4, 5.0), now_s - 1e6, 0.0, -0.0, -1.0, -1e9, -1e300,
        now_s + r.uniform(1e-4, 5.0), now_s + 1e6, 1e300, 5e-324, math.nan, math.inf,
        -math.inf, now_s - IMU_PERIOD_S / 2, now_s,
    ))


class Traffic:
    """Genuine sensor traffic plus recipes' frames, on one clock (``now_s``), each frame
    judged by :attr:`oracle` as it is made."""

    def __init__(self, seed: int, start_s: float = 100.0) -> None:
        self.codec = CODEC
        self.oracle = Oracle(CONTRACT)
        self.rng = random.Random(seed)
        self.now_s = start_s
        self.next_counter = dict.fromkeys(PROTECTED, 0)  # the senders' alive counters
        self.last_decoded: dict[str, bytes] = {}  # per stream: newest frame past the codec
        self.ticks = 0

    # ------------------------------------------------------------------ genuine frames
    def _values(self, name: str, r: random.Random) -> dict[str, float]:
        if name == "ImuAccel":
            return {"AccelX_mps2": r.gauss(0.0, 0.5), "AccelY_mps2": r.gauss(0.0, 0.5),
                    "AccelZ_mps2": 9.81 + r.gauss(0.0, 0.5)}
        if name == "ImuRate":
            return {"RateX_dps": r.gauss(0.0, 3.0), "RateY_dps": r.gauss(0.0, 3.0),
                    "RateZ_dps": r.gauss(0.0, 3.0)}
        if name == "WheelSpeeds":
            return {s: 16.7 + r.gauss(0.0, 0.05) for s in INPUT_SIGNALS[name]}
        out = {}
        for sig in self.oracle.sigs[name]:
            if sig.signal.length == 1:
                out[sig.name] = float(r.getrandbits(1))
            else:
                out[sig.name] = sig.lo + r.random() * (sig.hi - sig.lo)
        return out

    def _genuine(self, name: str, r: random.Random, counter: int | None = None,
                 timestamp: float | None = None) -> can.Message:
        """A frame as its sender makes it (the codec's own encoder and E2E protection)."""
        if counter is None:
            counter = self.next_counter[name]
        self.next_counter[name] = (counter + 1) % e2e.COUNTER_MODULO
        ts = self.now_s if timestamp is None else timestamp
        return self.codec.encode(name, self._values(name, r), counter, timestamp=ts).message

    def _raw_frame(self, name: str, raw: dict[str, int]) -> can.Message:
        spec = CONTRACT.message(name)
        counter = self.next_counter[name]
        self.next_counter[name] = (counter + 1) % e2e.COUNTER_MODULO
        fields = {spec.crc_signal: 0, spec.counter_signal: counter, **raw}
        data = CONTRACT.cantools_message(name).encode(fields, scaling=False, strict=False,
                                                      padding=False)
        data = bytes(e2e.protect(data, counter, spec.data_ids))
        return can.Message(timestamp=self.now_s, arbitration_id=spec.frame_id,
                           is_extended_id=False, data=data)

    def _judge(self, msg: can.Message, mutation: Mutation | None) -> Frame:
        outcome = self.oracle.receive(msg, self.now_s)
        if mutation is not None:
            allowed = ALLOWED[mutation]
            coarse = OK if outcome.startswith(OK) else outcome
            assert coarse in allowed, f"{mutation}: made a frame judged {outcome}: {msg}"
        if outcome.startswith(OK) or outcome in _SEQUENCE:  # it got past the codec
            spec = CONTRACT.by_id(msg.arbitration_id)
            if spec is not None:
                self.last_decoded[spec.name] = bytes(msg.data)
        return Frame(msg, mutation, outcome, self.oracle.ingest(outcome, msg.timestamp),
                     self.oracle.fault_stream(msg))

    def tick_frames(self) -> list[Frame]:
        """This IMU period's genuine traffic, stamped now: an ImuAccel and an ImuRate frame
        with the same counter (one sample: ImuAccel's next, so hostile frames that moved
        either half's counter leave the next sample whole), and every 5th period a
        WheelSpeeds frame."""
        names = IMU if self.ticks % WHEEL_EVERY else (*IMU, "WheelSpeeds")
        counter = self.next_counter["ImuAccel"]
        return [self._judge(self._genuine(n, self.rng, counter if n in IMU else None), None)
                for n in names]

    def advance(self) -> None:
        """On to the next IMU period."""
        self.ticks += 1
        self.now_s += IMU_PERIOD_S

    # ----------------------------------------------------------------- hostile frames
    def make(self, recipe: Recipe, *, inputs: bool = True) -> Frame:
        """The recipe's frame. ``inputs=False`` leaves the input streams' data frames to
        the genuine traffic: only :data:`FOREIGN` mutations, aimed at the other contract
        messages (remote, error and FD frames still use any id)."""
        r = random.Random(recipe.entropy)
        m = recipe.mutation
        assert inputs or m in FOREIGN, m
        streams = PROTECTED if inputs else OTHERS
        msg = getattr(self, f"_make_{m.value}")(r, streams, inputs)
        return self._judge(msg, m)

    def _any_id(self, r: random.Random) -> tuple[int, bool]:
        kind = r.randrange(4)
        if kind == 0:
            return r.choice(CONTRACT_IDS), False
        if kind == 1:
            return r.randrange(0x800), False
        if kind == 2:
            return r.choice(CONTRACT_IDS), True
        return r.randrange(1 << 29), True

    def _make_valid(self, r, streams, inputs) -> can.Message:
        return self._genuine(r.choice(INPUTS), r)

    def _make_foreign_std(self, r, streams, inputs) -> can.Message:
        while (fid := r.randrange(0x800)) in CONTRACT_IDS:
            pass
        n = r.randint(0, 8)
        return can.Message(timestamp=self.now_s, arbitration_id=fid, is_extended_id=False,
                           data=r.randbytes(n))

    def _make_extended(self, r, streams, inputs) -> can.Message:
        fid = r.choice((r.randrange(1 << 29), r.choice(CONTRACT_IDS),
                        r.choice(CONTRACT_IDS) | (r.randrange(1, 1 << 18) << 11)))
        data = (bytes(self._genuine(r.choice(streams), r).data) if r.random() < 0.3
                else r.randbytes(r.randint(0, 8)))
        return can.Message(timestamp=self.now_s, arbitration_id=fid, is_extended_id=True,
                           data=data)

    def _make_error(self, r, streams, inputs) -> can.Message:
        fid, extended = self._any_id(r)
        return can.Message(timestamp=self.now_s, arbitration_id=fid, is_extended_id=extended,
                           is_error_frame=True, data=r.randbytes(r.choice((0, 8, 8, 3))),
                           is_remote_frame=r.random() < 0.2, check=False)

    def _make_remote(self, r, streams, inputs) -> can.Message:
        fid, extended = self._any_id(r)
        return can.Message(timestamp=self.now_s, arbitration_id=fid, is_extended_id=extended,
                           is_remote_frame=True, dlc=r.randint(0, 8),
                           is_fd=r.random() < 0.1, check=False)

    def _make_fd(self, r, streams, inputs) -> can.Message:
        fid, extended = self._any_id(r)
        if r.random() < 0.3:  # a genuine payload, sent as FD: still not this bus's frame
            name = r.choice(streams)
            fid, extended = CONTRACT.message(name).frame_id, False
            data = bytes(self._genuine(name, r).data)
        else:
            data = r.randbytes(r.choice((*range(9), *FD_LENGTHS)))
        return can.Message(timestamp=self.now_s, arbitration_id=fid, is_extended_id=extended,
                           is_fd=True, bitrate_switch=r.random() < 0.5,
                           error_state_indicator=r.random() < 0.1, data=data, check=False)

    def _make_contract_noise(self, r, streams, inputs) -> can.Message:
        spec = CONTRACT.message(r.choice(streams))
        n = spec.length_bytes if r.random() < 0.7 else r.randint(0, 8)
        dlc = n if r.random() < 0.9 else r.randint(0, 8)
        return can.Message(timestamp=self.now_s, arbitration_id=spec.frame_id,
                           is_extended_id=False, data=r.randbytes(n), dlc=dlc, check=False)

    def _make_wrong_dlc(self, r, streams, inputs) -> can.Message:
        name = r.choice(streams)
        spec = CONTRACT.message(name)
        data = bytes(self._genuine(name, r).data)
        if r.random() < 0.7:  # cut or padded: the data length and DLC agree, but are wrong
            n = r.choice([k for k in range(9) if k != spec.length_bytes])
            data = (data + r.randbytes(8))[:n]
            dlc = n
        else:  # the data is right, the DLC field says otherwise
            dlc = r.choice([k for k in range(16) if k != spec.length_bytes])
        return can.Message(timestamp=self.now_s, arbitration_id=spec.frame_id,
                           is_extended_id=False, data=data, dlc=dlc, check=False)

    def _make_bad_crc(self, r, streams, inputs) -> can.Message:
        name = r.choice(streams)
        spec = CONTRACT.message(name)
        good = self._genuine(name, r)
        data = bytearray(good.data)
        for _ in range(8):
            bad = bytearray(data)
            for bit in r.sample(range(8 * len(bad)), r.randint(1, 3)):
                bad[bit // 8] ^= 1 << (bit % 8)
            if bad[0] != compute_profile2_crc(bytes(bad), spec.data_ids[bad[1] & 0x0F]):
                break
        else:  # every try collided with a valid CRC: corrupt the CRC byte alone
            bad[0] = data[0] ^ (1 + r.randrange(255))
        return can.Message(timestamp=self.now_s, arbitration_id=spec.frame_id,
                           is_extended_id=False, data=bytes(bad))

    def _make_replay(self, r, streams, inputs) -> can.Message:
        name = r.choice(streams)
        data = self.last_decoded.get(name)
        if data is None:
            return self._genuine(name, r)
        return can.Message(timestamp=self.now_s, arbitration_id=CONTRACT.message(name).frame_id,
                           is_extended_id=False, data=data)

    def _make_jump(self, r, streams, inputs) -> can.Message:
        name = r.choice(streams)
        last = self.oracle.last_counter.get(name, self.next_counter[name])
        delta = r.choice((0, 1, 2, 3, 8, 15, r.randrange(16)))
        return self._genuine(name, r, counter=(last + delta) % e2e.COUNTER_MODULO)

    def _make_out_of_range(self, r, streams, inputs) -> can.Message:
        # The IMU's values beyond +-16 g or +-2000 deg/s (the wheel speeds have no raw
        # value out of range: their top one is SNA); without inputs, the other messages'.
        name = r.choice(IMU if inputs else _OUT_OF_RANGE_OTHERS)
        sigs = self.oracle.sigs[name]
        raw = {s.name: self._raw_in_range(s, r) for s in sigs}
        bad = [s for s in sigs if self._has_out_of_range(s)]
        for s in r.sample(bad, r.randint(1, len(bad))):
            raw[s.name] = self._raw_out_of_range(s, r)
        return self._raw_frame(name, raw)

    def _make_raw(self, r, streams, inputs) -> can.Message:
        name = r.choice(streams)
        return self._raw_frame(name, {s.name: self._raw_any(s, r)
                                      for s in self.oracle.sigs[name]})

    def _make_timestamp(self, r, streams, inputs) -> can.Message:
        return self._genuine(r.choice(INPUTS), r, timestamp=_special_times(r, self.now_s))

    def _make_other(self, r, streams, inputs) -> can.Message:
        return self._genuine(r.choice(OTHERS), r)

    # ------------------------------------------------------------------ raw values
    @staticmethod
    def _raw_bounds(s: _Sig) -> tuple[int, int]:
        """The raw interval the range rule accepts (scale > 0 in this contract)."""
        scale, offset = float(s.signal.scale), float(s.signal.offset)
        lo = max(s.raw_lo, math.ceil((s.lo - s.tol - offset) / scale))
        hi = min(s.raw_hi, math.floor((s.hi + s.tol - offset) / scale))
        while lo <= hi and not in_range(s, lo):
            lo += 1
        while hi >= lo and not in_range(s, hi):
            hi -= 1
        return lo, hi

    @classmethod
    def _has_out_of_range(cls, s: _Sig) -> bool:
        lo, hi = cls._raw_bounds(s)
        outside = (lo - s.raw_lo) + (s.raw_hi - hi)
        return outside - (s.sna is not None and not lo <= s.sna <= hi) > 0

    def _raw_in_range(self, s: _Sig, r: random.Random) -> int:
        lo, hi = self._raw_bounds(s)
        return r.choice((lo, hi, r.randint(lo, hi)))

    def _raw_out_of_range(self, s: _Sig, r: random.Random) -> int:
        lo, hi = self._raw_bounds(s)
        below = [v for v in (s.raw_lo, r.randint(s.raw_lo, lo - 1), lo - 1) if v < lo] \
            if lo > s.raw_lo else []
        above = [v for v in (s.raw_hi, r.randint(hi + 1, s.raw_hi), hi + 1) if v > hi] \
            if hi < s.raw_hi else []
        choices = [v for v in below + above if v != s.sna]
        assert choices, f"{s.name} has no raw value out of its range"
        return r.choice(choices)

    def _raw_any(self, s: _Sig, r: random.Random) -> int:
        lo, hi = self._raw_bounds(s)
        special = [s.raw_lo, s.raw_hi, 0, lo, hi, lo - 1, hi + 1, r.randint(lo, hi)]
        if s.sna is not None:
            special += [s.sna, s.sna]
        value = r.choice(special) if r.random() < 0.6 else r.randint(s.raw_lo, s.raw_hi)
        return min(max(value, s.raw_lo), s.raw_hi)


_OUT_OF_RANGE_OTHERS = tuple(n for n in OTHERS if any(
    Traffic._has_out_of_range(s) for s in _sig_table(CONTRACT, CONTRACT.message(n))))


# ----------------------------------------------------------- a contract with odd scalings
def odd_scaling_dbc(folder: Path) -> Path:
    """The bundled DBC with SuspensionTravel's signals replaced by two a DBC may declare but
    a sensor's data can break: TravelFL_mm a 32-bit IEEE float without a range (raw bits
    can be NaN or infinite) and TravelFR_mm with a factor of 1e305 (a raw value above 1797
    scales beyond the float range)."""
    text = DEFAULT_DBC_PATH.read_text()
    old = re.search(r"BO_ 192 SuspensionTravel: 8 Dampers\n(?: SG_ .*\n)+", text)
    assert old is not None
    text = text.replace(old.group(0), (
        "BO_ 192 SuspensionTravel: 8 Dampers\n"
        ' SG_ SuspensionTravel_CRC : 0|8@1+ (1,0) [0|255] "" DamperECU\n'
        ' SG_ SuspensionTravel_Counter : 8|4@1+ (1,0) [0|15] "" DamperECU\n'
        ' SG_ TravelFL_mm : 16|32@1- (1,0) [0|0] "mm" DamperECU\n'
        ' SG_ TravelFR_mm : 48|13@1+ (1e305,0) [-204.8|204.7] "mm" DamperECU\n'))
    text = re.sub(r'VAL_ 192 Travel\w+ 8191 "SNA" ;\n', "", text)
    text = re.sub(r"CM_ SG_ 192 Travel(RL|RR)_mm .*\n", "", text)
    text += "SIG_VALTYPE_ 192 TravelFL_mm : 1;\n"
    path = folder / "odd_scaling.dbc"
    path.write_text(text)
    return path


# ------------------------------------------------------------------------- atheris
def _atheris_main(argv: list[str]) -> None:
    """Raw bytes -> frames -> receiver and listener; raises on a crash or a miscount."""
    import atheris

    from hil.canbus.codec import Decoded, Rejected
    from hil.canbus.receiver import FrameReceiver
    from hil.clock import ManualClock
    from hil.node.inputs import InputListener, InputStore

    clock = ManualClock(100.0)
    receiver = FrameReceiver(Codec(CONTRACT))
    store = InputStore()
    listener = InputListener(receiver, store, clock, wall=clock.now)
    state = {"frames": 0}

    def one_input(data: bytes) -> None:
        fdp = atheris.FuzzedDataProvider(data)
        while fdp.remaining_bytes() > 0:
            flags = fdp.ConsumeIntInRange(0, 255)
            fid = (fdp.PickValueInList(list(CONTRACT_IDS)) if flags & 0x80
                   else fdp.ConsumeIntInRange(0, (1 << 29) - 1))
            length = fdp.ConsumeIntInRange(0, 64 if flags & 0x04 else 8)
            payload = fdp.ConsumeBytes(length)
            if flags & 0x40 and fid in CONTRACT_IDS:  # a valid CRC over whatever came
                spec = CONTRACT.by_id(fid)
                if len(payload) == spec.length_bytes:
                    payload = bytes(e2e.protect(payload, payload[1] & 0x0F, spec.data_ids))
            ts = fdp.ConsumeFloat() if flags & 0x20 else clock.now()
            msg = can.Message(timestamp=ts, arbitration_id=fid, is_extended_id=bool(flags & 1),
                              is_remote_frame=bool(flags & 2), is_fd=bool(flags & 4),
                              is_error_frame=bool(flags & 8), data=payload,
                              dlc=fdp.ConsumeIntInRange(0, 15) if flags & 0x10 else len(payload),
                              check=False)
            before = (sum(store.stored.values()) + sum(store.fault_counts.values())
                      + sum(listener.other_frames.values()))
            result = listener.handle(msg, clock.now())
            after = (sum(store.stored.values()) + sum(store.fault_counts.values())
                     + sum(listener.other_frames.values()))
            if after != before + 1:
                raise AssertionError(f"frame counted {after - before} times: {msg}")
            if isinstance(result, Rejected):
                if result.kind is RejectKind.MALFORMED or "\n" in result.detail:
                    raise AssertionError(f"{result}")
            elif not isinstance(result, Decoded) or not all(
                    math.isfinite(v) for v in result.values.values()):
                raise AssertionError(f"{result}")
            state["frames"] += 1
            if state["frames"] % 1000 == 0:  # libFuzzer's exit skips atexit: count as we go
                print(f"fuzz_frames: {state['frames']} frames", file=sys.stderr, flush=True)
            clock.advance(1e-4)
            if state["frames"] % 50 == 0:
                snap = store.take()
                if store._faults or any(f.kind not in STORE_FAULT_KINDS for f in snap.faults):
                    raise AssertionError("faults not drained, or of an unknown kind")

    # Coverage feedback from the receive path's own code only (instrument_all would
    # instrument numpy, cantools and Hypothesis too, at minutes of start-up).
    import inspect

    import hil.canbus.codec
    import hil.canbus.e2e
    import hil.canbus.receiver
    import hil.node.inputs

    for module in (hil.canbus.codec, hil.canbus.e2e, hil.canbus.receiver, hil.node.inputs):
        for _, obj in inspect.getmembers(module):
            if getattr(obj, "__module__", None) != module.__name__:
                continue
            funcs = [obj] if inspect.isfunction(obj) else [
                f for _, f in inspect.getmembers(obj, inspect.isfunction)
                if f.__module__ == module.__name__] if inspect.isclass(obj) else []
            for f in funcs:
                atheris.instrument_func(f)
    atheris.Setup(argv, one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    _atheris_main(sys.argv)
