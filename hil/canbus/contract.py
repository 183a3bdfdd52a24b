"""Load the DBC and check it against the rules every later component relies on.

The DBC carries everything about a frame: layout and scaling (signals), who sends and
receives it (nodes), its period (``GenMsgCycleTime``, ms) and its E2E protection
(``E2E_Profile``, ``E2E_DataIDList``, ``E2E_MaxDeltaCounter``). This module turns that into
:class:`MessageSpec` records so no other module parses DBC attributes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

from dbc import DEFAULT_DBC_PATH
from hil.errors import ContractError

E2E_PROFILE_2 = "P02"
PROFILE2_DATA_IDS = 16


@dataclass(frozen=True, slots=True)
class MessageSpec:
    name: str
    frame_id: int
    length_bytes: int
    cycle_time_s: float
    senders: tuple[str, ...]
    receivers: tuple[str, ...]
    e2e_profile: str
    data_ids: tuple[int, ...]
    max_delta_counter: int
    crc_signal: str
    counter_signal: str
    payload_signals: tuple[str, ...]

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.cycle_time_s

    @property
    def protected(self) -> bool:
        return self.e2e_profile == E2E_PROFILE_2


@dataclass(frozen=True)
class BusContract:
    path: Path
    db: Database
    bitrate_bps: int
    messages: dict[str, MessageSpec]

    def __post_init__(self) -> None:
        object.__setattr__(self, "_by_id", {m.frame_id: m for m in self.messages.values()})

    def by_id(self, frame_id: int) -> MessageSpec | None:
        return self._by_id.get(frame_id)  # type: ignore[attr-defined]

    def label(self, frame_id: int, *, extended: bool = False, error: bool = False) -> str:
        """What a report calls a frame: its message name, ``0x...`` for an id the DBC does
        not know, or "error frame"."""
        if error:
            return "error frame"
        spec = None if extended else self.by_id(frame_id)
        return spec.name if spec is not None else f"0x{frame_id:03X}"

    def message(self, name: str) -> MessageSpec:
        try:
            return self.messages[name]
        except KeyError:
            known = ", ".join(sorted(self.messages))
            raise ContractError(
                f"no message {name!r} in {self.path.name} (known: {known})"
            ) from None

    def cantools_message(self, name: str) -> Message:
        return self.db.get_message_by_name(name)

    def sent_by(self, node: str) -> list[MessageSpec]:
        return [m for m in self.messages.values() if node in m.senders]


def _attr(message: Message, name: str, default: object = None) -> object:
    attributes = message.dbc.attributes if message.dbc is not None else {}
    if name in attributes:
        return attributes[name].value
    definitions = message.dbc.attribute_definitions if message.dbc is not None else {}
    # cantools keeps BA_DEF_DEF_ defaults on the database-level definitions.
    return default if name not in definitions else definitions[name].default_value


def _parse_data_ids(text: str, where: str) -> tuple[int, ...]:
    try:
        ids = tuple(int(tok, 0) for tok in text.replace(",", " ").split())
    except ValueError:
        raise ContractError(
            f"{where}: E2E_DataIDList is not a list of integers: {text!r}"
        ) from None
    if len(ids) != PROFILE2_DATA_IDS:
        raise ContractError(f"{where}: profile 2 needs 16 data IDs, got {len(ids)}")
    if any(not 0 <= i <= 0xFF for i in ids):
        raise ContractError(f"{where}: profile 2 data IDs are bytes (0..255): {text!r}")
    if len(set(ids)) != len(ids):
        raise ContractError(f"{where}: E2E_DataIDList repeats a data ID: {text!r}")
    return ids


def _spec(message: Message, path: Path) -> MessageSpec:
    where = f"{path.name}: message {message.name} (0x{message.frame_id:03X})"
    if message.is_extended_frame or message.is_fd or message.length > 8:
        raise ContractError(f"{where}: the bus is classic CAN with 11-bit identifiers")
    cycle_ms = message.cycle_time
    if not cycle_ms or cycle_ms <= 0:
        raise ContractError(f"{where}: GenMsgCycleTime must be a positive number of ms")
    profile = str(_attr(message, "E2E_Profile", "") or "")
    crc_name, counter_name = f"{message.name}_CRC", f"{message.name}_Counter"
    data_ids: tuple[int, ...] = ()
    if profile == E2E_PROFILE_2:
        data_ids = _parse_data_ids(str(_attr(message, "E2E_DataIDList", "")), where)
        crc = _signal(message, crc_name, where)
        counter = _signal(message, counter_name, where)
        if (crc.start, crc.length, crc.byte_order) != (0, 8, "little_endian"):
            raise ContractError(f"{where}: profile 2 puts the 8-bit CRC in byte 0")
        if (counter.start, counter.length, counter.byte_order) != (8, 4, "little_endian"):
            raise ContractError(f"{where}: profile 2 puts the 4-bit counter in bits 8..11")
    elif profile:
        raise ContractError(f"{where}: unsupported E2E_Profile {profile!r} (supported: P02)")
    max_delta = int(_attr(message, "E2E_MaxDeltaCounter", 2) or 2)  # type: ignore[call-overload]
    receivers = sorted({r for s in message.signals for r in s.receivers})
    e2e_signals = (crc_name, counter_name) if profile else ()
    payload = tuple(s.name for s in message.signals if s.name not in e2e_signals)
    return MessageSpec(
        name=message.name,
        frame_id=message.frame_id,
        length_bytes=message.length,
        cycle_time_s=cycle_ms / 1000.0,
        senders=tuple(message.senders),
        receivers=tuple(receivers),
        e2e_profile=profile,
        data_ids=data_ids,
        max_delta_counter=max_delta,
        crc_signal=crc_name if profile else "",
        counter_signal=counter_name if profile else "",
        payload_signals=payload,
    )


def _signal(message: Message, name: str, where: str):
    try:
        return message.get_signal_by_name(name)
    except KeyError:
        raise ContractError(f"{where}: missing signal {name}") from None


def load_contract(path: str | Path | None = None) -> BusContract:
    """Load and validate a DBC (the bundled one by default). Raises :class:`ContractError`."""
    return _load(Path(path).resolve() if path is not None else DEFAULT_DBC_PATH)


@cache
def _load(path: Path) -> BusContract:
    if not path.is_file():
        raise ContractError(f"DBC file not found: {path}")
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises several unrelated types for bad files
        first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ContractError(f"{path}: not a valid DBC: {first_line}") from None
    specs = {m.name: _spec(m, path) for m in db.messages}
    seen: dict[int, str] = {}
    for spec in specs.values():
        for data_id in spec.data_ids:
            if data_id in seen and seen[data_id] != spec.name:
                raise ContractError(
                    f"{path.name}: data ID 0x{data_id:02X} used by both {seen[data_id]} and "
                    f"{spec.name}; data IDs must be unique so a frame cannot pass as another"
                )
            seen[data_id] = spec.name
    attributes = db.dbc.attributes if db.dbc is not None else {}
    bitrate = attributes["Baudrate"].value if "Baudrate" in attributes else 500_000
    return BusContract(path=path, db=db, bitrate_bps=int(bitrate), messages=specs)
