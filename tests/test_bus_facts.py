"""hil.canbus.bus_facts against the DBC, read here on its own with cantools; edited DBCs it
refuses; and no copy of a bus fact anywhere else in the packages."""

from __future__ import annotations

import ast
from pathlib import Path

import cantools
import pytest

from dbc import DEFAULT_DBC_PATH
from hil.canbus import bus_facts
from hil.canbus.bus_facts import (
    BAND_EDGES_HZ,
    BANDS,
    DB_MAX,
    DB_MIN,
    DB_STEP,
    MESSAGES,
    PREDICTION_MESSAGES,
    DamperMode,
    FaultBit,
    PredictorState,
    Reason,
    band_signal,
    check_contract,
    read_facts,
)
from hil.canbus.contract import load_contract
from hil.errors import ContractError

ROOT = Path(__file__).resolve().parent.parent
DB = cantools.database.load_file(str(DEFAULT_DBC_PATH))
ENERGY = [s for m in PREDICTION_MESSAGES for s in DB.get_message_by_name(m).signals
          if s.unit == "dB"]


def _signals(message: str, prefix: str = "") -> set[str]:
    return {s.name for s in DB.get_message_by_name(message).signals
            if s.name.startswith(prefix)}


# ------------------------------------------------------------------- the facts, the DBC
def test_db_range_and_step_are_the_energy_signals_scaling():
    assert len(ENERGY) == 12
    assert {(s.minimum, s.maximum, s.scale) for s in ENERGY} == {(DB_MIN, DB_MAX, DB_STEP)}
    assert (DB_MIN, DB_MAX, DB_STEP) == (-100.0, 104.7, 0.05)
    # The top is the last raw value below SNA (4095).
    assert abs(DB_MIN + 4094 * DB_STEP - DB_MAX) < 1e-9


def test_bands_and_band_signals_are_the_dbc_ones():
    assert BANDS == ("0_3Hz", "3_8Hz", "8_15Hz", "15_20Hz")
    assert BAND_EDGES_HZ == ((0.0, 3.0), (3.0, 8.0), (8.0, 15.0), (15.0, 20.0))
    names = [band_signal(m, b) for m in PREDICTION_MESSAGES for b in range(len(BANDS))]
    assert names[0] == "Heave_0_3Hz_dB" and names[5] == "Pitch_3_8Hz_dB"
    assert names[-1] == "Roll_15_20Hz_dB"
    assert names == [s.name for s in ENERGY]  # every energy signal, in DBC order


def test_the_spectral_bands_are_the_dbc_bands():
    from hil.spectral.bands import BANDS_HZ, ENERGY_FLOOR, saturates_dbc

    assert BANDS_HZ == BAND_EDGES_HZ
    assert ENERGY_FLOOR == 1e-10
    assert saturates_dbc(DB_MAX) and saturates_dbc(DB_MIN)
    assert not saturates_dbc(DB_MAX - DB_STEP)


def test_reason_bits_are_the_pred_status_reason_signals():
    assert {r.value for r in Reason} == _signals("PredStatus", "Reason")
    assert [r.name for r in Reason] == [
        "STALE_INPUT", "INPUT_E2E", "DEGRADED", "MODEL_SWAPPING", "SATURATED", "WARMING_UP",
        "INPUT_OUT_OF_RANGE", "INPUT_STUCK", "INPUT_SATURATED", "INPUT_TIMING", "STOPPING"]
    assert Reason.STALE_INPUT == "ReasonStaleInput" and Reason.STOPPING == "ReasonStopping"
    stopping = DB.get_message_by_name("PredStatus").get_signal_by_name("ReasonStopping")
    assert (stopping.start, stopping.length) == (51, 1)


def test_fault_bits_are_the_damper_status_fault_signals():
    assert {f.value for f in FaultBit} == _signals("DamperStatus", "Fault")
    assert len(FaultBit) == 8 and FaultBit.IMU_LOST == "FaultImuLost"


@pytest.mark.parametrize(("enum", "message", "signal", "table"), [
    (DamperMode, "DamperStatus", "DamperMode",
     {0: "Passive", 1: "Skyhook", 2: "Preview", 3: "FailSafe", 4: "HardFault"}),
    (PredictorState, "PredHeartbeat", "PredictorState",
     {0: "Starting", 1: "Running", 2: "Degraded", 3: "Stopping"}),
])
def test_enums_are_the_value_tables(enum, message, signal, table):
    choices = DB.get_message_by_name(message).get_signal_by_name(signal).choices
    assert {int(v): str(label) for v, label in choices.items()} == table
    assert {m.value: m.name.replace("_", "") for m in enum} == {
        v: label.upper() for v, label in table.items()}
    assert DamperMode.HARD_FAULT == 4 and PredictorState.STOPPING == 3


def test_every_declared_message_is_in_the_dbc():
    assert set(MESSAGES) == {m.name for m in DB.messages}


def test_value_tables_do_not_change_decoding():
    from hil.canbus.codec import Codec, Decoded, Packer

    codec = Codec(load_contract())
    msg = Packer(codec).pack("DamperStatus", {"DamperMode": 3.0, "ModeTransitions": 1.0,
                                              **dict.fromkeys(_signals("DamperStatus",
                                                                       "Fault"), 0.0)}).message
    decoded = codec.decode(msg)
    assert isinstance(decoded, Decoded)
    assert decoded.values["DamperMode"] == 3.0 and type(decoded.values["DamperMode"]) is float


# ------------------------------------------------------------------ edited DBCs refused
def _edited(tmp_path: Path, *edits: tuple[str, str]) -> Path:
    text = DEFAULT_DBC_PATH.read_text()
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "edited.dbc"
    path.write_text(text)
    return path


_MODES = 'VAL_ 544 DamperMode 0 "Passive" 1 "Skyhook" 2 "Preview" 3 "FailSafe" 4 "HardFault" ;'
_STATES = 'VAL_ 1008 PredictorState 0 "Starting" 1 "Running" 2 "Degraded" 3 "Stopping" ;'
_STOPPING = ' SG_ ReasonStopping : 51|1@1+ (1,0) [0|1] "" DamperECU\n'
_ROLL_TOP = ' SG_ Roll_15_20Hz_dB : 48|12@1+ (0.05,-100) [-100|104.7] "dB" DamperECU'

EDITS = {
    "renamed mode": ([(_MODES, _MODES.replace('"HardFault"', '"Fault"'))],
                     "DamperStatus.DamperMode's value table"),
    "renumbered modes": ([(_MODES, _MODES.replace('1 "Skyhook" 2 "Preview"',
                                                  '1 "Preview" 2 "Skyhook"'))],
                         "DamperStatus.DamperMode's value table is 0 Passive, 1 Preview"),
    "no state table": ([(_STATES + "\n", "")], "PredictorState's value table is none"),
    "reason bit gone": ([(_STOPPING, "")], "has no signal ReasonStopping"),
    "undeclared reason bit": ([(_STOPPING, _STOPPING + _STOPPING.replace(
        "ReasonStopping : 51", "ReasonBrownout : 52"))], "has signal ReasonBrownout"),
    "undeclared fault bit": ([(' SG_ ModeTransitions :',
                               ' SG_ FaultBrownout : 23|1@1+ (1,0) [0|1] "" Predictor\n'
                               ' SG_ ModeTransitions :')], "has signal FaultBrownout"),
    "one band scaled apart": ([(_ROLL_TOP, _ROLL_TOP.replace("(0.05,-100) [-100|104.7]",
                                                             "(0.1,-100) [-100|309.4]"))],
                              "every energy signal has the same dB scale"),
    "a band renamed": ([("Pitch_3_8Hz_dB", "Pitch_3_9Hz_dB")], "PredPitch's bands"),
    "message renamed": ([("PredHeartbeat", "PredBeat")], "no message 'PredHeartbeat'"),
}


@pytest.mark.parametrize("case", sorted(EDITS))
def test_an_edited_dbc_fails_with_one_line(tmp_path, case):
    edits, expected = EDITS[case]
    contract = load_contract(_edited(tmp_path, *edits))
    with pytest.raises(ContractError) as err:
        read_facts(contract)
    assert expected in str(err.value) and "edited.dbc" in str(err.value)
    assert "\n" not in str(err.value)


def test_another_dbc_range_is_refused_but_the_bundled_one_passes(tmp_path):
    check_contract(load_contract())
    path = _edited(tmp_path, *[(f"{s.name} : {s.start}|12@1+ (0.05,-100) [-100|104.7]",
                                f"{s.name} : {s.start}|12@1+ (0.05,-100) [-100|100]")
                               for s in ENERGY])
    contract = load_contract(path)
    assert read_facts(contract).db_max == 100.0  # a consistent DBC on its own
    with pytest.raises(ContractError, match=r"dB range and step \(-100.0, 100.0, 0.05\) differ"):
        check_contract(contract)


def test_the_nodes_refuse_a_dbc_that_breaks_a_fact(tmp_path):
    from service.config import DaemonConfig
    from service.daemon import Daemon
    from sim_ecu.config import EcuConfig
    from sim_ecu.node import EcuNode

    path = str(_edited(tmp_path, (_MODES, _MODES.replace('"Preview"', '"Look"'))))
    with pytest.raises(ContractError, match="DamperMode's value table"):
        EcuNode(EcuConfig(interface="virtual", dbc=path))
    with pytest.raises(ContractError, match="DamperMode's value table"):
        Daemon(DaemonConfig(interface="virtual", dbc=path), None)  # refused before the model


# --------------------------------------------------------------- no second copy, anywhere
#: Modules that may spell bus facts: the facts themselves, the DBC reader, and the E2E
#: vectors (a fixed table of example values, spelled out so a renamed signal changes them).
EXEMPT = {"hil/canbus/bus_facts.py", "hil/canbus/contract.py", "hil/canbus/vectors.py"}
#: Copies in modules other engineers own for now: exactly these literals, no more.
LEFT_FOR_OWNERS: dict[str, set[str]] = {}
NAMES = frozenset({m.name for m in DB.messages} | {s.name for m in DB.messages
                                                    for s in m.signals})


def literal_copies(source: str, names: frozenset[str] = NAMES) -> list[tuple[int, str]]:
    """(line, literal) of each bus fact written as a value: a string equal to a message or
    signal name, a keyword argument named like a signal (``dict(PredValid=1)``), or the dB
    range's ends. Prose (docstrings, comments, help texts) never equals a name, so it passes."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            if node.value in names or node.value in (repr(DB_MAX), repr(DB_MIN)):
                found.append((node.lineno, node.value))
        elif isinstance(node, ast.keyword) and node.arg in names:
            found.append((node.lineno, f"{node.arg}="))
        elif (isinstance(node, ast.Constant) and type(node.value) is float
              and node.value == DB_MAX):
            found.append((node.lineno, repr(node.value)))
        elif (isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub)
              and isinstance(node.operand, ast.Constant) and type(node.operand.value) is float
              and -node.operand.value == DB_MIN):
            found.append((node.lineno, repr(DB_MIN)))
    return sorted(found)


def test_the_finder_finds_each_kind_of_copy_and_passes_prose():
    source = '''"""PredStatus and ReasonStaleInput in a docstring pass."""
# "PredStatus" in a comment passes
A = "PredStatus"
B = {"ReasonStaleInput": 1}
C = dict(FaultImuLost=0)
D = (-100.0, 104.7)
E = f"{A} carries PredValid"
F = "Heave_3_8Hz_dB"
G = "104.7"
'''
    assert literal_copies(source) == [(3, "PredStatus"), (4, "ReasonStaleInput"),
                                      (5, "FaultImuLost="), (6, "-100.0"), (6, "104.7"),
                                      (8, "Heave_3_8Hz_dB"), (9, "104.7")]


def test_no_module_writes_a_bus_fact_twice():
    copies = []
    for package in ("hil", "service", "sim_ecu"):
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel in EXEMPT:
                continue
            allowed = LEFT_FOR_OWNERS.get(rel, set())
            copies += [f"{rel}:{line}: {value!r}"
                       for line, value in literal_copies(path.read_text())
                       if value not in allowed]
    assert not copies, ("bus facts written outside hil/canbus/bus_facts.py (import them "
                        "from there):\n" + "\n".join(copies))


def test_the_bundled_facts_are_the_bundled_dbc_read():
    assert read_facts(load_contract()) == bus_facts.FACTS
