"""The bus facts more than one component relies on, read from the DBC.

The predictor's output (PredHeave, PredPitch, PredRoll, then PredStatus with the same alive
counter) is read by the damper ECU, the harness and the tools; the damper ECU's modes are
read by the fault monitor. Both nodes and the library take the names of those frames and
signals from here, so no node imports the other to learn what the bus carries, and no module
writes a bus fact a second time.

Each message and signal name the code uses is declared once below, the reason bits of
PredStatus and the fault bits of DamperStatus among them, and checked against the bundled DBC
at import; the rest is read from it: the band names and edges (parsed from the Pred* energy
signals), the dB range and step (their scaling and limits), and the DamperMode and
PredictorState enums (their value tables, checked against the member names the code uses,
so a renamed or renumbered value fails). The payload of every message
declared here must be exactly its declared signals, so a signal the DBC adds, drops or
renames (a reason bit, say) is named at once, not when a frame fails to encode. A DBC edit
that breaks one of these fails at import with a one-line :class:`~hil.errors.ContractError`;
:func:`check_contract` applies the same checks to another DBC a node is given.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass
from enum import IntEnum, StrEnum

from hil.canbus.contract import BusContract, load_contract
from hil.drive import MODES, WHEELS
from hil.errors import ContractError

# ------------------------------------------------------------------------------ messages
DAMPER_CMD_MESSAGE = "DamperCmd"
IMU_ACCEL_MESSAGE = "ImuAccel"
IMU_RATE_MESSAGE = "ImuRate"
WHEEL_MESSAGE = "WheelSpeeds"
#: The dampers' position sensors (the closed loop's plant sends them, the ECU reads them).
TRAVEL_MESSAGE = "SuspensionTravel"
#: The energy frames, one per mode in :data:`hil.drive.MODES` order.
PREDICTION_MESSAGES = ("PredHeave", "PredPitch", "PredRoll")
PRED_STATUS_MESSAGE = "PredStatus"
DAMPER_STATUS_MESSAGE = "DamperStatus"
PRED_HEARTBEAT_MESSAGE = "PredHeartbeat"

#: An ImuAccel and an ImuRate frame of one alive counter are one IMU sample.
IMU_MESSAGES = (IMU_ACCEL_MESSAGE, IMU_RATE_MESSAGE)
#: The sensor streams both nodes take in.
INPUT_MESSAGES = (*IMU_MESSAGES, WHEEL_MESSAGE)

# ------------------------------------------------------------------------------- signals
ACCEL_SIGNALS = ("AccelX_mps2", "AccelY_mps2", "AccelZ_mps2")
RATE_SIGNALS = ("RateX_dps", "RateY_dps", "RateZ_dps")
WHEEL_SIGNALS = tuple(f"WheelSpeed{w}_mps" for w in WHEELS)
TRAVEL_SIGNALS = tuple(f"Travel{w}_mm" for w in WHEELS)
CURRENT_SIGNALS = tuple(f"DamperCurrent{w}_A" for w in WHEELS)

PRED_VALID_SIGNAL = "PredValid"
MODEL_VERSION_SIGNAL = "ModelVersion"
GATE_LEVEL_SIGNAL = "GateLevel"
HORIZON_SIGNAL = "Horizon_ms"
INPUT_COUNTER_SIGNAL = "InputCounter"
DAMPER_MODE_SIGNAL = "DamperMode"
MODE_TRANSITIONS_SIGNAL = "ModeTransitions"
PREDICTOR_STATE_SIGNAL = "PredictorState"
UPTIME_SIGNAL = "Uptime_s"

#: How the DBC names reason and fault bits (a log line drops the prefix).
REASON_PREFIX = "Reason"
FAULT_PREFIX = "Fault"

_REASON_BITS = {  # Reason member -> PredStatus signal
    "STALE_INPUT": "ReasonStaleInput",
    "INPUT_E2E": "ReasonInputE2EError",
    "DEGRADED": "ReasonDegraded",
    "MODEL_SWAPPING": "ReasonModelSwapping",
    "SATURATED": "ReasonSaturated",
    "WARMING_UP": "ReasonWarmingUp",
    "INPUT_OUT_OF_RANGE": "ReasonInputOutOfRange",
    "INPUT_STUCK": "ReasonInputStuck",
    "INPUT_SATURATED": "ReasonInputSaturated",
    "INPUT_TIMING": "ReasonInputTiming",
    "STOPPING": "ReasonStopping",
}
_FAULT_BITS = {  # FaultBit member -> DamperStatus signal
    "PRED_STALE": "FaultPredStale",
    "PRED_E2E": "FaultPredE2E",
    "PRED_INVALID": "FaultPredInvalid",
    "IMU_LOST": "FaultImuLost",
    "IMU_E2E": "FaultImuE2E",
    "WHEEL_SPEED_LOST": "FaultWheelSpeedLost",
    "ACTUATOR": "FaultActuator",
    "INTERNAL": "FaultInternal",
}
#: The members of the value-table enums, by value (0, 1, ...); the DBC's labels must spell
#: the same words (``FailSafe`` for ``FAILSAFE``, ``HardFault`` for ``HARD_FAULT``).
_DAMPER_MODES = ("PASSIVE", "SKYHOOK", "PREVIEW", "FAILSAFE", "HARD_FAULT")
_PREDICTOR_STATES = ("STARTING", "RUNNING", "DEGRADED", "STOPPING")

#: Each message's payload, exactly (the energy frames' is parsed from the DBC: _bands).
_SIGNALS: dict[str, tuple[str, ...]] = {
    DAMPER_CMD_MESSAGE: CURRENT_SIGNALS,
    IMU_ACCEL_MESSAGE: ACCEL_SIGNALS,
    IMU_RATE_MESSAGE: RATE_SIGNALS,
    WHEEL_MESSAGE: WHEEL_SIGNALS,
    TRAVEL_MESSAGE: TRAVEL_SIGNALS,
    **dict.fromkeys(PREDICTION_MESSAGES, ()),
    PRED_STATUS_MESSAGE: (PRED_VALID_SIGNAL, MODEL_VERSION_SIGNAL, GATE_LEVEL_SIGNAL,
                          HORIZON_SIGNAL, INPUT_COUNTER_SIGNAL, *_REASON_BITS.values()),
    DAMPER_STATUS_MESSAGE: (DAMPER_MODE_SIGNAL, MODE_TRANSITIONS_SIGNAL,
                            *_FAULT_BITS.values()),
    PRED_HEARTBEAT_MESSAGE: (PREDICTOR_STATE_SIGNAL, UPTIME_SIGNAL),
}
#: All the messages declared here.
MESSAGES = tuple(_SIGNALS)

_ENERGY_SIGNAL = re.compile(r"(?P<mode>[A-Z][a-z]+)_(?P<lo>\d+)_(?P<hi>\d+)Hz_dB")


@dataclass(frozen=True)
class BusFacts:
    """What :func:`read_facts` reads from a DBC."""

    #: Band names as in the energy signals (``"0_3Hz"``), lowest first.
    bands: tuple[str, ...]
    #: Band edges [lo, hi) in Hz, from the names.
    band_edges_hz: tuple[tuple[float, float], ...]
    #: Each prediction message's energy signals, by band.
    band_signals: dict[str, tuple[str, ...]]
    db_min: float
    db_max: float
    db_step: float
    #: The labels of the DamperMode and PredictorState value tables, by value.
    damper_modes: tuple[str, ...]
    predictor_states: tuple[str, ...]


def read_facts(contract: BusContract) -> BusFacts:
    """The bus facts of ``contract``, checked against the names declared here; raises a
    one-line :class:`ContractError` naming the first disagreement."""
    where = contract.path.name
    for name, declared in _SIGNALS.items():
        have = contract.message(name).payload_signals  # ContractError if there is none
        if name in PREDICTION_MESSAGES:
            continue  # parsed by _bands
        missing = [s for s in declared if s not in have]
        if missing:
            raise ContractError(f"{where}: message {name} has no signal {missing[0]}, which "
                                "hil.canbus.bus_facts declares")
        extra = [s for s in have if s not in declared]
        if extra:
            raise ContractError(f"{where}: message {name} has signal {extra[0]}, which "
                                "hil.canbus.bus_facts does not declare")
    for message, bits in ((PRED_STATUS_MESSAGE, _REASON_BITS), (DAMPER_STATUS_MESSAGE,
                                                                  _FAULT_BITS)):
        for bit in bits.values():
            s = contract.cantools_message(message).get_signal_by_name(bit)
            if (s.length, s.is_signed, s.scale, s.offset) != (1, False, 1, 0):
                raise ContractError(f"{where}: {message}.{bit} must be an unsigned 1-bit flag")
    bands, band_signals = _bands(contract)
    db_min, db_max, db_step = _db_scale(contract, band_signals)
    return BusFacts(
        bands=bands,
        band_edges_hz=tuple(_edges(b) for b in bands),
        band_signals=band_signals,
        db_min=db_min, db_max=db_max, db_step=db_step,
        damper_modes=_value_table(contract, DAMPER_STATUS_MESSAGE, DAMPER_MODE_SIGNAL,
                                  _DAMPER_MODES),
        predictor_states=_value_table(contract, PRED_HEARTBEAT_MESSAGE, PREDICTOR_STATE_SIGNAL,
                                      _PREDICTOR_STATES),
    )


def check_contract(contract: BusContract) -> None:
    """Refuse a DBC whose bus facts differ from the bundled one's, which the code was built
    on (its enums, bands and dB range): one-line :class:`ContractError`."""
    facts = read_facts(contract)
    for what, mine, theirs in (("bands", FACTS.bands, facts.bands),
                               ("dB range and step", (DB_MIN, DB_MAX, DB_STEP),
                                (facts.db_min, facts.db_max, facts.db_step))):
        if mine != theirs:
            raise ContractError(f"{contract.path.name}: its {what} {theirs} differ from the "
                                f"bundled DBC's {mine}")


def band_signal(message: str, band: int) -> str:
    """The energy signal of a prediction message's band: ``("PredHeave", 1)`` ->
    ``"Heave_3_8Hz_dB"``."""
    return FACTS.band_signals[message][band]


def _bands(contract: BusContract) -> tuple[tuple[str, ...], dict[str, tuple[str, ...]]]:
    """Band names and each message's energy signals: ``<Mode>_<lo>_<hi>Hz_dB``, one mode per
    message in MODES order, the same bands in every message, contiguous from 0 Hz."""
    where = contract.path.name
    bands: tuple[str, ...] | None = None
    signals: dict[str, tuple[str, ...]] = {}
    for message, mode in zip(PREDICTION_MESSAGES, MODES, strict=True):
        names = contract.message(message).payload_signals
        mine = []
        for name in names:
            m = _ENERGY_SIGNAL.fullmatch(name)
            if m is None or m["mode"] != mode.capitalize():
                raise ContractError(f"{where}: {message}.{name} is not an energy signal "
                                    f"{mode.capitalize()}_<lo>_<hi>Hz_dB")
            mine.append(f"{m['lo']}_{m['hi']}Hz")
        if bands is None:
            bands = tuple(mine)
        elif tuple(mine) != bands:
            raise ContractError(f"{where}: {message}'s bands {mine} differ from "
                                f"{PREDICTION_MESSAGES[0]}'s {list(bands)}")
        signals[message] = tuple(names)
    if not bands:
        raise ContractError(f"{where}: {PREDICTION_MESSAGES[0]} has no energy signals")
    edges = [_edges(b) for b in bands]
    if edges[0][0] != 0 or any(lo >= hi for lo, hi in edges) or any(
            a[1] != b[0] for a, b in itertools.pairwise(edges)):
        raise ContractError(f"{where}: the energy bands {list(bands)} are not contiguous "
                            "from 0 Hz, lowest first")
    return bands, signals


def _edges(band: str) -> tuple[float, float]:
    lo, hi = band.removesuffix("Hz").split("_")
    return float(lo), float(hi)


def _db_scale(contract: BusContract, band_signals: dict[str, tuple[str, ...]]
              ) -> tuple[float, float, float]:
    """(minimum, maximum, step) in dB, the same for every energy signal."""
    where = contract.path.name
    scales = {}
    for message, names in band_signals.items():
        cantools = contract.cantools_message(message)
        for name in names:
            s = cantools.get_signal_by_name(name)
            scales[f"{message}.{name}"] = (s.minimum, s.maximum, s.scale, s.unit)
    first = next(iter(scales))
    low, high, step, unit = scales[first]
    if unit != "dB" or low is None or high is None:
        raise ContractError(f"{where}: {first} must be in dB with a range")
    for name, scale in scales.items():
        if scale != scales[first]:
            raise ContractError(f"{where}: {name} is scaled {scale}, {first} "
                                f"{scales[first]}: every energy signal has the same dB scale")
    return float(low), float(high), float(step)


def _value_table(contract: BusContract, message: str, signal: str, members: tuple[str, ...]
                 ) -> tuple[str, ...]:
    """The signal's value-table labels by value, which must be ``members`` (0, 1, ...)."""
    choices = contract.cantools_message(message).get_signal_by_name(signal).choices or {}
    labels = {int(v): str(getattr(label, "name", label)) for v, label in choices.items()}
    if {v: _word(lab) for v, lab in labels.items()} != {v: _word(m) for v, m in
                                                         enumerate(members)}:
        got = ", ".join(f"{v} {lab}" for v, lab in sorted(labels.items())) or "none"
        want = ", ".join(f"{v} {m}" for v, m in enumerate(members))
        raise ContractError(f"{contract.path.name}: {message}.{signal}'s value table is {got}; "
                            f"hil.canbus.bus_facts expects {want}")
    return tuple(labels[v] for v in range(len(members)))


def _word(label: str) -> str:
    return label.replace("_", "").upper()


#: The bundled DBC's facts, read once at import.
FACTS = read_facts(load_contract())

BANDS = FACTS.bands
BAND_EDGES_HZ = FACTS.band_edges_hz
#: The energy frames' range and resolution (dB); raw 4095 is SNA, so the top is 104.7.
DB_MIN, DB_MAX, DB_STEP = FACTS.db_min, FACTS.db_max, FACTS.db_step

Reason = StrEnum("Reason", list(_REASON_BITS.items()), module=__name__)
Reason.__doc__ = "PredStatus reason bits; the value is the DBC signal."
FaultBit = StrEnum("FaultBit", list(_FAULT_BITS.items()), module=__name__)
FaultBit.__doc__ = "DamperStatus fault bits; the value is the DBC signal."
# The values are the value tables' (read_facts checked them against the member lists).
DamperMode = IntEnum("DamperMode", [(m, v) for v, m in enumerate(_DAMPER_MODES)],
                     module=__name__)
DamperMode.__doc__ = "DamperStatus.DamperMode, as the DBC's value table has it."
PredictorState = IntEnum("PredictorState", [(m, v) for v, m in enumerate(_PREDICTOR_STATES)],
                         module=__name__)
PredictorState.__doc__ = "PredHeartbeat.PredictorState, as the DBC's value table has it."
