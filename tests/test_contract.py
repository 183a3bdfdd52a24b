"""The bus contract: the bundled DBC and the rules load_contract enforces on any DBC."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from dbc import DEFAULT_DBC_PATH
from hil.canbus import load_contract
from hil.canbus.contract import BusContract
from hil.errors import ContractError

G = 9.80665
MS = 1e-3

# name: (frame id, cycle time in ms, sender)
EXPECTED_MESSAGES = {
    "ImuAccel": (0x0A0, 2, "IMU"),
    "ImuRate": (0x0A1, 2, "IMU"),
    "WheelSpeeds": (0x0B0, 10, "WheelSpeed"),
    "SuspensionTravel": (0x0C0, 5, "Dampers"),
    "PredHeave": (0x200, 10, "Predictor"),
    "PredPitch": (0x201, 10, "Predictor"),
    "PredRoll": (0x202, 10, "Predictor"),
    "PredStatus": (0x203, 10, "Predictor"),
    "DamperCmd": (0x090, 5, "DamperECU"),
    "DamperStatus": (0x220, 20, "DamperECU"),
    "PredHeartbeat": (0x3F0, 100, "Predictor"),
}

MODES = ("Heave", "Pitch", "Roll")
BANDS = ("0_3Hz", "3_8Hz", "8_15Hz", "15_20Hz")
ENERGY_SIGNALS = {
    f"Pred{mode}": [f"{mode}_{band}_dB" for band in BANDS] for mode in MODES
}


def _raw_limits(signal) -> tuple[int, int]:
    if signal.is_signed:
        return -(2 ** (signal.length - 1)), 2 ** (signal.length - 1) - 1
    return 0, 2**signal.length - 1


def _physical_limits(signal) -> tuple[float, float]:
    lo, hi = _raw_limits(signal)
    a, b = lo * signal.scale + signal.offset, hi * signal.scale + signal.offset
    return min(a, b), max(a, b)


# ------------------------------------------------------------------------ bundled DBC
def test_bundled_dbc_loads(contract: BusContract) -> None:
    assert contract.path == DEFAULT_DBC_PATH
    assert contract.path.is_file()
    assert contract.bitrate_bps == 500_000
    assert load_contract() is contract  # cached by path


def test_nodes(contract: BusContract) -> None:
    nodes = {n.name for n in contract.db.nodes}
    assert {"IMU", "WheelSpeed", "Predictor", "DamperECU", "Dampers"} <= nodes


def test_exactly_the_expected_messages(contract: BusContract) -> None:
    assert set(contract.messages) == set(EXPECTED_MESSAGES)
    assert {m.name for m in contract.db.messages} == set(EXPECTED_MESSAGES)


@pytest.mark.parametrize("name", sorted(EXPECTED_MESSAGES))
def test_message_id_cycle_time_and_sender(contract: BusContract, name: str) -> None:
    frame_id, cycle_ms, sender = EXPECTED_MESSAGES[name]
    spec = contract.message(name)
    assert spec.name == name
    assert spec.frame_id == frame_id
    assert spec.cycle_time_s == pytest.approx(cycle_ms * MS)
    assert spec.rate_hz == pytest.approx(1000 / cycle_ms)
    assert spec.senders == (sender,)
    assert contract.cantools_message(name).cycle_time == cycle_ms
    assert contract.cantools_message(name).frame_id == frame_id
    assert 1 <= spec.length_bytes <= 8
    assert spec.length_bytes == contract.cantools_message(name).length
    assert sender not in spec.receivers
    assert spec.receivers  # somebody listens


@pytest.mark.parametrize("name", sorted(EXPECTED_MESSAGES))
def test_every_message_is_e2e_profile_2(contract: BusContract, name: str) -> None:
    spec = contract.message(name)
    assert spec.e2e_profile == "P02"
    assert spec.protected
    assert len(spec.data_ids) == 16
    assert all(0 <= d <= 0xFF for d in spec.data_ids)
    assert spec.max_delta_counter == 2
    assert spec.crc_signal == f"{name}_CRC"
    assert spec.counter_signal == f"{name}_Counter"
    assert spec.crc_signal not in spec.payload_signals
    assert spec.counter_signal not in spec.payload_signals
    message = contract.cantools_message(name)
    crc = message.get_signal_by_name(spec.crc_signal)
    counter = message.get_signal_by_name(spec.counter_signal)
    assert (crc.start, crc.length, crc.byte_order) == (0, 8, "little_endian")
    assert (counter.start, counter.length, counter.byte_order) == (8, 4, "little_endian")
    assert set(spec.payload_signals) == {s.name for s in message.signals} - {
        spec.crc_signal, spec.counter_signal}


def test_data_ids_unique_across_messages(contract: BusContract) -> None:
    all_ids = [d for spec in contract.messages.values() for d in spec.data_ids]
    assert len(all_ids) == 16 * len(EXPECTED_MESSAGES)
    assert len(set(all_ids)) == len(all_ids)


def test_classic_can_11_bit(contract: BusContract) -> None:
    for message in contract.db.messages:
        assert not message.is_extended_frame, message.name
        assert not message.is_fd, message.name
        assert message.frame_id <= 0x7FF, message.name


# --------------------------------------------------------------- ranges and resolution
@pytest.mark.parametrize("signal_name", ["AccelX_mps2", "AccelY_mps2", "AccelZ_mps2"])
def test_imu_acceleration_range_and_resolution(contract: BusContract, signal_name: str) -> None:
    sig = contract.cantools_message("ImuAccel").get_signal_by_name(signal_name)
    full_scale = 16 * G
    assert sig.unit == "m/s^2"
    assert sig.minimum <= -full_scale + 1e-9
    assert sig.maximum >= full_scale - 1e-9
    lo, hi = _physical_limits(sig)
    assert lo <= -full_scale and hi >= full_scale  # the raw field can carry +-16 g
    assert sig.scale <= full_scale / 32768  # no coarser than an MPU-9250 at +-16 g
    assert sig.scale > 0


@pytest.mark.parametrize("signal_name", ["RateX_dps", "RateY_dps", "RateZ_dps"])
def test_imu_rate_range_and_resolution(contract: BusContract, signal_name: str) -> None:
    sig = contract.cantools_message("ImuRate").get_signal_by_name(signal_name)
    assert sig.unit == "deg/s"
    assert sig.minimum <= -2000
    assert sig.maximum >= 2000
    lo, hi = _physical_limits(sig)
    assert lo <= -2000 and hi >= 2000
    assert 0 < sig.scale <= 2000 / 32768  # no coarser than an MPU-9250 at +-2000 deg/s


def test_there_are_twelve_energy_signals(contract: BusContract) -> None:
    found = sorted(
        s.name
        for name in ENERGY_SIGNALS
        for s in contract.cantools_message(name).signals
        if s.name.endswith("_dB")
    )
    expected = sorted(s for names in ENERGY_SIGNALS.values() for s in names)
    assert len(expected) == 12
    assert found == expected
    assert "Heave_0_3Hz_dB" in found and "Roll_15_20Hz_dB" in found
    for message_name, names in ENERGY_SIGNALS.items():
        assert set(contract.message(message_name).payload_signals) == set(names)


@pytest.mark.parametrize(
    ("message_name", "signal_name"),
    [(m, s) for m, names in ENERGY_SIGNALS.items() for s in names],
)
def test_energy_signal_range_resolution_and_sna(
    contract: BusContract, message_name: str, signal_name: str
) -> None:
    sig = contract.cantools_message(message_name).get_signal_by_name(signal_name)
    assert sig.unit == "dB"
    assert sig.minimum <= -100
    assert sig.maximum >= 100
    assert 0 < sig.scale <= 0.1
    sna = [raw for raw, label in (sig.choices or {}).items() if str(label) == "SNA"]
    assert len(sna) == 1, "energy signals need an SNA raw value"
    sna_raw = int(sna[0])
    raw_lo, raw_hi = _raw_limits(sig)
    assert raw_lo <= sna_raw <= raw_hi
    # the SNA raw value must not be a valid in-range value
    sna_phys = sna_raw * sig.scale + sig.offset
    assert not sig.minimum <= sna_phys <= sig.maximum
    # the whole [minimum, maximum] range is representable by raw values other than SNA
    lo_raw = (sig.minimum - sig.offset) / sig.scale
    hi_raw = (sig.maximum - sig.offset) / sig.scale
    assert raw_lo <= round(lo_raw) and round(hi_raw) <= raw_hi
    assert sna_raw not in range(round(lo_raw), round(hi_raw) + 1)


TRAVEL_SIGNALS = [f"Travel{corner}_mm" for corner in ("FL", "FR", "RL", "RR")]


@pytest.mark.parametrize("signal_name", TRAVEL_SIGNALS)
def test_suspension_travel_range_resolution_and_sna(
    contract: BusContract, signal_name: str
) -> None:
    assert set(contract.message("SuspensionTravel").payload_signals) == set(TRAVEL_SIGNALS)
    assert contract.message("SuspensionTravel").receivers == ("DamperECU",)
    sig = contract.cantools_message("SuspensionTravel").get_signal_by_name(signal_name)
    assert sig.unit == "mm"
    assert (sig.start, sig.length, sig.byte_order, sig.is_signed) == (
        12 + 13 * TRAVEL_SIGNALS.index(signal_name), 13, "little_endian", False)
    assert (sig.scale, sig.offset) == (0.05, -204.8)
    # rebound positive; beyond the van's 120 mm bump-stop clearance
    assert sig.minimum == -204.8 and sig.maximum == pytest.approx(204.7)
    sna = [int(raw) for raw, label in (sig.choices or {}).items() if str(label) == "SNA"]
    assert sna == [8191]
    # raw 8190 is the largest value; the SNA raw value is not a valid in-range value
    assert not sig.minimum <= 8191 * sig.scale + sig.offset <= sig.maximum
    assert round((sig.maximum - sig.offset) / sig.scale) == 8190


def test_pred_status_signals(contract: BusContract) -> None:
    message = contract.cantools_message("PredStatus")
    names = {s.name for s in message.signals}
    required = {"ModelVersion", "GateLevel", "PredValid", "ReasonStaleInput", "ReasonDegraded",
                "ReasonModelSwapping", "ReasonSaturated", "Horizon_ms"}
    assert required <= names
    for flag in ("PredValid", "ReasonStaleInput", "ReasonDegraded", "ReasonModelSwapping",
                 "ReasonSaturated"):
        sig = message.get_signal_by_name(flag)
        assert sig.length == 1, flag
        assert (sig.scale, sig.offset) == (1, 0), flag
    gate = message.get_signal_by_name("GateLevel")
    assert gate.minimum <= 0 and gate.maximum >= 1
    assert message.get_signal_by_name("Horizon_ms").unit == "ms"


def test_damper_mode_choices(contract: BusContract) -> None:
    sig = contract.cantools_message("DamperStatus").get_signal_by_name("DamperMode")
    labels = {str(label) for label in (sig.choices or {}).values()}
    assert {"Passive", "Skyhook", "Preview", "FailSafe"} <= labels
    raw_lo, raw_hi = _raw_limits(sig)
    assert all(raw_lo <= int(raw) <= raw_hi for raw in sig.choices)
    assert all(sig.minimum <= int(raw) <= sig.maximum for raw in sig.choices)


# ------------------------------------------------------------------------ cantools dump
def test_cantools_dump_works(contract: BusContract) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(contract.path)],
        capture_output=True, text=True, timeout=60, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    for name in EXPECTED_MESSAGES:
        assert re.search(rf"Name:\s+{name}\b", proc.stdout), name


# ------------------------------------------------------------------------- lookups
def test_message_lookup_unknown_lists_known_names(contract: BusContract) -> None:
    with pytest.raises(ContractError) as info:
        contract.message("Nope")
    text = str(info.value)
    assert "Nope" in text
    assert contract.path.name in text
    for name in EXPECTED_MESSAGES:
        assert name in text


def test_by_id(contract: BusContract) -> None:
    spec = contract.by_id(0x0A0)
    assert spec is not None and spec.name == "ImuAccel"
    for name, (frame_id, _, _) in EXPECTED_MESSAGES.items():
        found = contract.by_id(frame_id)
        assert found is not None and found.name == name
    assert contract.by_id(0x123) is None
    assert contract.by_id(0x0A0 | 0x8000_0000) is None


def test_sent_by(contract: BusContract) -> None:
    assert sorted(m.name for m in contract.sent_by("Predictor")) == sorted(
        ["PredHeave", "PredPitch", "PredRoll", "PredStatus", "PredHeartbeat"])
    assert sorted(m.name for m in contract.sent_by("IMU")) == ["ImuAccel", "ImuRate"]
    assert sorted(m.name for m in contract.sent_by("DamperECU")) == ["DamperCmd", "DamperStatus"]
    assert [m.name for m in contract.sent_by("WheelSpeed")] == ["WheelSpeeds"]
    assert [m.name for m in contract.sent_by("Dampers")] == ["SuspensionTravel"]
    assert contract.sent_by("Nobody") == []


# ------------------------------------------------------------------------- broken DBCs
BUNDLED = DEFAULT_DBC_PATH.read_text()


def _edit(old: str, new: str) -> str:
    assert BUNDLED.count(old) == 1, f"edit target not unique: {old!r}"
    return BUNDLED.replace(old, new)


BROKEN = {
    "garbage": ("hello world, this {{ is not a DBC\n", None),
    "data_ids_15": (_edit(' 0x2E 0x2F";', ' 0x2E";'), "ImuAccel"),
    "data_id_duplicate": (_edit('"0x30 0x31 ', '"0x2A 0x31 '), "ImuRate"),
    "data_id_repeated_in_one_message": (_edit('"0x20 0x21 ', '"0x21 0x21 '), "ImuAccel"),
    "data_id_not_a_byte": (_edit('"0x20 0x21 ', '"0x120 0x21 '), "ImuAccel"),
    "data_id_not_an_int": (_edit('"0x20 0x21 ', '"zz 0x21 '), "ImuAccel"),
    "crc_moved": (
        _edit("SG_ ImuAccel_CRC : 0|8@1+", "SG_ ImuAccel_CRC : 4|8@1+").replace(
            "SG_ ImuAccel_Counter : 8|4@1+", "SG_ ImuAccel_Counter : 0|4@1+"),
        "ImuAccel",
    ),
    "crc_missing": (_edit("SG_ ImuAccel_CRC :", "SG_ ImuAccel_Chk :"), "ImuAccel"),
    "no_cycle_time": (_edit('BA_ "GenMsgCycleTime" BO_ 176 10;\n', ""), "WheelSpeeds"),
    "unknown_profile": (_edit('BA_ "E2E_Profile" BO_ 161 "P02";',
                              'BA_ "E2E_Profile" BO_ 161 "P05";'), "ImuRate"),
    "too_long_for_classic_can": (_edit("BO_ 160 ImuAccel: 8 IMU", "BO_ 160 ImuAccel: 12 IMU"),
                                 "ImuAccel"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_dbc_raises_contract_error(tmp_path: Path, case: str) -> None:
    text, message_name = BROKEN[case]
    path = tmp_path / f"broken_{case}.dbc"
    path.write_text(text)
    with pytest.raises(ContractError) as info:
        load_contract(path)
    detail = str(info.value)
    assert "\n" not in detail
    assert path.name in detail
    if message_name is not None:
        assert message_name in detail


def test_broken_dbc_details(tmp_path: Path) -> None:
    """Each rule gives its own reason, so a user can fix the DBC from the message alone."""
    expected = {
        "data_ids_15": "16 data IDs, got 15",
        "data_id_duplicate": "data ID 0x2A used by both ImuAccel and ImuRate",
        "crc_moved": "CRC in byte 0",
        "crc_missing": "missing signal ImuAccel_CRC",
        "no_cycle_time": "GenMsgCycleTime",
        "unknown_profile": "'P05'",
        "garbage": "not a valid DBC",
    }
    for case, needle in expected.items():
        path = tmp_path / f"detail_{case}.dbc"
        path.write_text(BROKEN[case][0])
        with pytest.raises(ContractError, match=re.escape(needle)):
            load_contract(path)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "does_not_exist.dbc"
    with pytest.raises(ContractError, match=re.escape("does_not_exist.dbc")):
        load_contract(path)
    with pytest.raises(ContractError, match="not found"):
        load_contract(str(path))


def test_unmodified_copy_loads(tmp_path: Path) -> None:
    """The broken cases fail because of their edit, not because they live in tmp_path."""
    path = tmp_path / "copy.dbc"
    path.write_text(BUNDLED)
    copy = load_contract(path)
    assert copy.path == path.resolve()
    assert set(copy.messages) == set(EXPECTED_MESSAGES)
    assert copy.message("ImuAccel") == load_contract().message("ImuAccel")
