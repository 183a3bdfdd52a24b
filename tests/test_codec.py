"""Frame codec: encode/decode round trips, saturation and SNA, rejects, and a fuzz property."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.canbus import Codec, Decoded, Encoded, Packer, Rejected, RejectKind, e2e, load_contract
from hil.canbus.contract import BusContract
from hil.errors import EncodeError
from tests.dbc_edits import unprotected_heartbeat_dbc
from tests.fuzz_frames import odd_scaling_dbc

MESSAGE_NAMES = sorted(m.name for m in load_contract().db.messages)
ENERGY = "Heave_0_3Hz_dB"


def _signals(contract: BusContract, name: str):
    message = contract.cantools_message(name)
    return [message.get_signal_by_name(s) for s in contract.message(name).payload_signals]


def _values_at(contract: BusContract, name: str, fraction: float) -> dict[str, float]:
    """Physical values at ``fraction`` of each signal's [minimum, maximum]; 1-bit signals
    get 0 or 1."""
    values: dict[str, float] = {}
    for sig in _signals(contract, name):
        if sig.length == 1:
            values[sig.name] = 1.0 if fraction >= 0.5 else 0.0
        else:
            values[sig.name] = sig.minimum + fraction * (sig.maximum - sig.minimum)
    return values


def _imu_accel(x: float = 0.1, y: float = -0.2, z: float = 9.81) -> dict[str, float]:
    return {"AccelX_mps2": x, "AccelY_mps2": y, "AccelZ_mps2": z}


def _pred_heave(**overrides: float) -> dict[str, float]:
    values = {"Heave_0_3Hz_dB": 1.0, "Heave_3_8Hz_dB": -20.0, "Heave_8_15Hz_dB": 40.5,
              "Heave_15_20Hz_dB": 0.0}
    values.update(overrides)
    return values


def _msg(frame_id: int, data: bytes, **kwargs) -> can.Message:
    kwargs.setdefault("is_extended_id", False)
    return can.Message(arbitration_id=frame_id, data=data, **kwargs)


def _raw_frame(contract: BusContract, name: str, raw: dict[str, int], counter: int) -> bytes:
    """A frame with arbitrary raw signal values and a valid counter and CRC."""
    spec = contract.message(name)
    message = contract.cantools_message(name)
    raw = {spec.crc_signal: 0, spec.counter_signal: counter, **raw}
    data = message.encode(raw, scaling=False, strict=False, padding=False)
    return bytes(e2e.protect(data, counter, spec.data_ids))


def _assert_one_line_naming(rejected: Rejected, *needles: str) -> None:
    assert rejected.detail
    assert "\n" not in rejected.detail
    for needle in needles:
        assert needle in rejected.detail, (needle, rejected.detail)


# ------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("fraction", [0.0, 0.25, 0.5, 0.8, 1.0])
@pytest.mark.parametrize("name", MESSAGE_NAMES)
def test_round_trip(contract: BusContract, codec: Codec, name: str, fraction: float) -> None:
    spec = contract.message(name)
    values = _values_at(contract, name, fraction)
    for counter in (0, 7, 15, 19):
        encoded = codec.encode(name, values, counter, timestamp=12.5)
        assert isinstance(encoded, Encoded)
        assert encoded.saturated == frozenset()
        assert encoded.not_available == frozenset()
        msg = encoded.message
        assert msg.arbitration_id == spec.frame_id
        assert msg.is_extended_id is False
        assert not msg.is_fd and not msg.is_remote_frame and not msg.is_error_frame
        assert msg.dlc == spec.length_bytes
        assert len(msg.data) == spec.length_bytes
        assert msg.timestamp == 12.5
        assert e2e.crc_ok(msg.data, spec.data_ids)
        assert e2e.counter_of(msg.data) == counter % 16

        decoded = codec.decode(msg)
        assert isinstance(decoded, Decoded), decoded
        assert decoded.name == name
        assert decoded.frame_id == spec.frame_id
        assert decoded.timestamp == 12.5
        assert decoded.counter == counter % 16
        assert decoded.not_available == frozenset()
        assert decoded.e2e_status is None
        assert set(decoded.values) == set(spec.payload_signals)
        for sig in _signals(contract, name):
            half_step = abs(sig.scale) / 2
            assert abs(decoded.values[sig.name] - values[sig.name]) <= half_step + 1e-9, (
                name, sig.name, values[sig.name], decoded.values[sig.name])


def test_round_trip_of_known_values(contract: BusContract, codec: Codec) -> None:
    decoded = codec.decode(codec.encode("ImuAccel", _imu_accel(-156.9064, 0.0, 9.80665), 3)
                           .message)
    assert isinstance(decoded, Decoded)
    assert decoded.values["AccelX_mps2"] == pytest.approx(-156.9064, abs=0.00125)
    assert decoded.values["AccelY_mps2"] == 0.0
    assert decoded.values["AccelZ_mps2"] == pytest.approx(9.80665, abs=0.00125)
    status = codec.encode("DamperStatus", {
        "DamperMode": 3, "FaultPredStale": 1, "FaultPredE2E": 0, "FaultPredInvalid": 1,
        "FaultImuLost": 0, "FaultImuE2E": 0, "FaultWheelSpeedLost": 1, "FaultActuator": 0,
        "FaultInternal": 1, "ModeTransitions": 200}, 9)
    decoded = codec.decode(status.message)
    assert isinstance(decoded, Decoded)
    assert decoded.values["DamperMode"] == 3
    assert decoded.values["ModeTransitions"] == 200
    assert [decoded.values[f] for f in ("FaultPredStale", "FaultPredE2E", "FaultPredInvalid",
                                        "FaultWheelSpeedLost", "FaultInternal")] == [1, 0, 1, 1, 1]


# --------------------------------------------------------------------------- Packer
def test_packer_counts_0_to_15_and_wraps(contract: BusContract, codec: Codec) -> None:
    packer = Packer(codec)
    spec = contract.message("ImuAccel")
    counters = []
    for _ in range(40):
        msg = packer.pack("ImuAccel", _imu_accel()).message
        assert e2e.crc_ok(msg.data, spec.data_ids)
        decoded = codec.decode(msg)
        assert isinstance(decoded, Decoded)
        counters.append(decoded.counter)
    assert counters == [i % 16 for i in range(40)]


def test_packer_keeps_one_counter_per_message(codec: Codec) -> None:
    packer = Packer(codec)
    rate = {"RateX_dps": 1.0, "RateY_dps": 2.0, "RateZ_dps": -3.0}
    accel = [e2e.counter_of(packer.pack("ImuAccel", _imu_accel()).message.data)
             for _ in range(5)]
    rates = [e2e.counter_of(packer.pack("ImuRate", rate).message.data) for _ in range(3)]
    accel.append(e2e.counter_of(packer.pack("ImuAccel", _imu_accel()).message.data))
    assert accel == [0, 1, 2, 3, 4, 5]
    assert rates == [0, 1, 2]
    # a second packer starts from 0 again
    assert e2e.counter_of(Packer(codec).pack("ImuAccel", _imu_accel()).message.data) == 0


def test_packer_passes_timestamp_and_saturate(codec: Codec) -> None:
    packer = Packer(codec)
    encoded = packer.pack("PredHeave", _pred_heave(Heave_0_3Hz_dB=300.0), timestamp=4.25,
                          saturate=True)
    assert encoded.message.timestamp == 4.25
    assert encoded.saturated == frozenset({"Heave_0_3Hz_dB"})
    with pytest.raises(EncodeError):
        packer.pack("PredHeave", _pred_heave(Heave_0_3Hz_dB=300.0))


# ---------------------------------------------------------------------- encode errors
def test_encode_unknown_message(codec: Codec) -> None:
    with pytest.raises(EncodeError, match="Nope"):
        codec.encode("Nope", {}, 0)


def test_encode_missing_signal(codec: Codec) -> None:
    values = _imu_accel()
    del values["AccelY_mps2"]
    with pytest.raises(EncodeError, match="AccelY_mps2"):
        codec.encode("ImuAccel", values, 0)


@pytest.mark.parametrize("extra", ["Bogus", "ImuAccel_CRC", "ImuAccel_Counter", "RateX_dps"])
def test_encode_extra_signal(codec: Codec, extra: str) -> None:
    with pytest.raises(EncodeError, match=extra):
        codec.encode("ImuAccel", {**_imu_accel(), extra: 1.0}, 0)


@pytest.mark.parametrize(("signal", "value"), [
    ("AccelX_mps2", 200.0), ("AccelX_mps2", -156.92), ("AccelZ_mps2", 16 * 9.80665 + 0.01),
    ("AccelY_mps2", math.inf),
])
def test_encode_out_of_range_without_saturate(codec: Codec, signal: str, value: float) -> None:
    with pytest.raises(EncodeError, match=signal):
        codec.encode("ImuAccel", {**_imu_accel(), signal: value}, 0)


def test_encode_out_of_range_energy_without_saturate(codec: Codec) -> None:
    for value in (104.75, 300.0, -100.01):
        with pytest.raises(EncodeError, match=ENERGY):
            codec.encode("PredHeave", _pred_heave(**{ENERGY: value}), 0)


def test_encode_nan_without_saturate(codec: Codec) -> None:
    with pytest.raises(EncodeError, match="NaN"):
        codec.encode("PredHeave", _pred_heave(**{ENERGY: math.nan}), 0)
    with pytest.raises(EncodeError, match="NaN"):
        codec.encode("ImuAccel", _imu_accel(x=math.nan), 0)


def test_encode_nan_with_saturate_on_signal_without_sna(codec: Codec) -> None:
    with pytest.raises(EncodeError, match="AccelX_mps2"):
        codec.encode("ImuAccel", _imu_accel(x=math.nan), 0, saturate=True)


# ------------------------------------------------------------------------- saturation
def test_saturate_clamps_high_and_reports(contract: BusContract, codec: Codec) -> None:
    encoded = codec.encode("PredHeave", _pred_heave(**{ENERGY: 300.0}), 2, saturate=True)
    assert encoded.saturated == frozenset({ENERGY})
    assert encoded.not_available == frozenset()
    assert e2e.crc_ok(encoded.message.data, contract.message("PredHeave").data_ids)
    decoded = codec.decode(encoded.message)
    assert isinstance(decoded, Decoded)
    assert decoded.values[ENERGY] == pytest.approx(104.7, abs=1e-6)
    assert ENERGY not in decoded.not_available  # clamped to max, not turned into SNA
    assert decoded.values["Heave_8_15Hz_dB"] == pytest.approx(40.5, abs=0.025)


def test_saturate_clamps_low(codec: Codec) -> None:
    encoded = codec.encode("PredHeave", _pred_heave(**{ENERGY: -500.0, "Heave_3_8Hz_dB": 500}),
                           2, saturate=True)
    assert encoded.saturated == frozenset({ENERGY, "Heave_3_8Hz_dB"})
    decoded = codec.decode(encoded.message)
    assert isinstance(decoded, Decoded)
    assert decoded.values[ENERGY] == pytest.approx(-100.0, abs=1e-6)
    assert decoded.values["Heave_3_8Hz_dB"] == pytest.approx(104.7, abs=1e-6)


def test_saturate_leaves_in_range_values_alone(codec: Codec) -> None:
    encoded = codec.encode("ImuAccel", _imu_accel(), 0, saturate=True)
    assert encoded.saturated == frozenset()
    assert encoded.message.data == codec.encode("ImuAccel", _imu_accel(), 0).message.data


def test_saturate_infinities(codec: Codec) -> None:
    encoded = codec.encode("ImuAccel", _imu_accel(x=math.inf, y=-math.inf), 0, saturate=True)
    assert encoded.saturated == frozenset({"AccelX_mps2", "AccelY_mps2"})
    decoded = codec.decode(encoded.message)
    assert isinstance(decoded, Decoded)
    assert decoded.values["AccelX_mps2"] == pytest.approx(16 * 9.80665, abs=0.00125)
    assert decoded.values["AccelY_mps2"] == pytest.approx(-16 * 9.80665, abs=0.00125)


def test_nan_with_saturate_becomes_sna(contract: BusContract, codec: Codec) -> None:
    encoded = codec.encode("PredHeave", _pred_heave(**{ENERGY: math.nan}), 5, saturate=True)
    assert encoded.not_available == frozenset({ENERGY})
    assert encoded.saturated == frozenset()
    raw = contract.cantools_message("PredHeave").decode(
        encoded.message.data, decode_choices=False, scaling=False)
    assert raw[ENERGY] == 4095  # the SNA raw value from the DBC
    decoded = codec.decode(encoded.message)
    assert isinstance(decoded, Decoded)
    assert decoded.not_available == frozenset({ENERGY})
    assert ENERGY not in decoded.values
    assert set(decoded.values) == {"Heave_3_8Hz_dB", "Heave_8_15Hz_dB", "Heave_15_20Hz_dB"}
    assert decoded.counter == 5


def test_all_energy_bands_sna(codec: Codec) -> None:
    names = ("Pitch_0_3Hz_dB", "Pitch_3_8Hz_dB", "Pitch_8_15Hz_dB", "Pitch_15_20Hz_dB")
    encoded = codec.encode("PredPitch", dict.fromkeys(names, math.nan), 0, saturate=True)
    decoded = codec.decode(encoded.message)
    assert isinstance(decoded, Decoded)
    assert decoded.not_available == frozenset(names)
    assert dict(decoded.values) == {}


def test_gate_level_sna_decodes_as_not_available(contract: BusContract, codec: Codec) -> None:
    raw = {"PredValid": 0, "ReasonStaleInput": 0, "ReasonInputE2EError": 0, "ReasonDegraded": 0,
           "ReasonModelSwapping": 0, "ReasonSaturated": 0, "ReasonWarmingUp": 0,
           "ReasonInputOutOfRange": 0, "ReasonInputStuck": 0, "ReasonInputSaturated": 0,
           "ReasonInputTiming": 0, "ReasonStopping": 0, "ModelVersion": 7, "GateLevel": 255,
           "Horizon_ms": 20, "InputCounter": 3}
    decoded = codec.decode(_msg(0x203, _raw_frame(contract, "PredStatus", raw, 1)))
    assert isinstance(decoded, Decoded), decoded
    assert decoded.not_available == frozenset({"GateLevel"})
    assert decoded.values["ModelVersion"] == 7
    assert decoded.values["Horizon_ms"] == 200
    # a raw value above the 0..1 range that is not SNA is rejected
    bad = codec.decode(_msg(0x203, _raw_frame(contract, "PredStatus", {**raw, "GateLevel": 251},
                                              1)))
    assert isinstance(bad, Rejected) and bad.kind is RejectKind.OUT_OF_RANGE
    _assert_one_line_naming(bad, "PredStatus", "GateLevel")


# ---------------------------------------------------------------------- decode rejects
def _good(codec: Codec, counter: int = 3) -> can.Message:
    return codec.encode("ImuAccel", _imu_accel(), counter, timestamp=7.5).message


def test_reject_unknown_id(codec: Codec) -> None:
    result = codec.decode(_msg(0x123, bytes(8), timestamp=1.5))
    assert isinstance(result, Rejected)
    assert result.kind is RejectKind.UNKNOWN_ID
    assert (result.frame_id, result.timestamp) == (0x123, 1.5)
    _assert_one_line_naming(result, "0x123")


@pytest.mark.parametrize("length", [0, 1, 7])
def test_reject_short_frame(codec: Codec, length: int) -> None:
    data = bytes(_good(codec).data)[:length]
    result = codec.decode(_msg(0x0A0, data, timestamp=2.0))
    assert isinstance(result, Rejected)
    assert result.kind is RejectKind.WRONG_DLC
    assert (result.frame_id, result.timestamp) == (0x0A0, 2.0)
    _assert_one_line_naming(result, "ImuAccel", "0x0A0", f"{length} data bytes", "expected 8")


def test_reject_long_frame(contract: BusContract, codec: Codec) -> None:
    # DamperStatus is 4 bytes; an 8-byte frame with a correct CRC over 8 bytes is still wrong
    spec = contract.message("DamperStatus")
    data = bytes(e2e.protect(bytes(8), 0, spec.data_ids))
    result = codec.decode(_msg(0x220, data))
    assert isinstance(result, Rejected)
    assert result.kind is RejectKind.WRONG_DLC
    _assert_one_line_naming(result, "DamperStatus", "0x220", "8 data bytes", "expected 4")
    # and 9 bytes for an 8-byte message (only possible as a malformed object)
    result = codec.decode(_msg(0x0A0, bytes(_good(codec).data) + b"\x00"))
    assert isinstance(result, Rejected) and result.kind is RejectKind.WRONG_DLC


def test_reject_dlc_that_disagrees_with_data(codec: Codec) -> None:
    result = codec.decode(_msg(0x0A0, bytes(_good(codec).data), dlc=7))
    assert isinstance(result, Rejected)
    assert result.kind is RejectKind.WRONG_DLC


def test_reject_dlc_detail_does_not_contradict_itself(codec: Codec) -> None:
    result = codec.decode(_msg(0x0A0, bytes(_good(codec).data), dlc=7))
    assert isinstance(result, Rejected)
    assert "DLC 7 with 8 data bytes, expected 8" in result.detail
    assert "7" in result.detail


@pytest.mark.parametrize("bit", [0, 7, 8, 11, 12, 33, 63])
def test_reject_bad_crc(codec: Codec, bit: int) -> None:
    data = bytearray(_good(codec).data)
    data[bit // 8] ^= 1 << (bit % 8)
    result = codec.decode(_msg(0x0A0, bytes(data), timestamp=3.0))
    assert isinstance(result, Rejected)
    assert result.kind is RejectKind.BAD_CRC
    assert (result.frame_id, result.timestamp) == (0x0A0, 3.0)
    _assert_one_line_naming(result, "ImuAccel", "0x0A0", "CRC")


def test_reject_frame_protected_as_another_message(contract: BusContract, codec: Codec) -> None:
    """An ImuRate payload sent with the ImuAccel id fails the CRC (distinct data IDs)."""
    rate = codec.encode("ImuRate", {"RateX_dps": 0.0, "RateY_dps": 0.0, "RateZ_dps": 0.0}, 4)
    result = codec.decode(_msg(0x0A0, bytes(rate.message.data)))
    assert isinstance(result, Rejected) and result.kind is RejectKind.BAD_CRC


@pytest.mark.parametrize(("flags", "kind", "needle"), [
    ({"is_remote_frame": True}, RejectKind.REMOTE_FRAME, "0x0A0"),
    ({"is_error_frame": True}, RejectKind.ERROR_FRAME, "error frame"),
    ({"is_extended_id": True}, RejectKind.EXTENDED_ID, "0x000000A0"),
    ({"is_fd": True}, RejectKind.FD_FRAME, "0x0A0"),
])
def test_reject_frame_types(codec: Codec, flags: dict[str, bool], kind: RejectKind,
                            needle: str) -> None:
    # the payload is a genuine ImuAccel frame: only the frame type is wrong
    data = bytes(_good(codec).data)
    kwargs = {"is_extended_id": False, **flags}
    if flags.get("is_remote_frame"):
        msg = can.Message(arbitration_id=0x0A0, dlc=8, timestamp=9.0, **kwargs)
    else:
        msg = can.Message(arbitration_id=0x0A0, data=data, timestamp=9.0, **kwargs)
    result = codec.decode(msg)
    assert isinstance(result, Rejected), result
    assert result.kind is kind
    assert (result.frame_id, result.timestamp) == (0x0A0, 9.0)
    _assert_one_line_naming(result, needle)


def test_reject_extended_id_outside_11_bits(codec: Codec) -> None:
    result = codec.decode(_msg(0x18FF50E5, bytes(8), is_extended_id=True))
    assert isinstance(result, Rejected) and result.kind is RejectKind.EXTENDED_ID
    _assert_one_line_naming(result, "0x18FF50E5")


@pytest.mark.parametrize("sign", [1, -1])
def test_reject_accel_beyond_16g(contract: BusContract, codec: Codec, sign: int) -> None:
    sig = contract.cantools_message("ImuAccel").get_signal_by_name("AccelZ_mps2")
    edge = round(sig.maximum / sig.scale)  # what encode() writes for +16 g
    assert edge == 62763
    base = {"AccelX_mps2": 0, "AccelY_mps2": 0}
    # the raw value encode() produces at full scale is accepted ...
    ok = codec.decode(_msg(0x0A0, _raw_frame(contract, "ImuAccel",
                                             {**base, "AccelZ_mps2": sign * edge}, 6)))
    assert isinstance(ok, Decoded), ok
    assert ok.values["AccelZ_mps2"] == pytest.approx(sign * 16 * 9.80665, abs=sig.scale / 2)
    # ... one raw step beyond, and the far end of the raw field, are not
    for raw in (edge + 1, 63000, 65535):
        data = _raw_frame(contract, "ImuAccel", {**base, "AccelZ_mps2": sign * raw}, 6)
        assert e2e.crc_ok(data, contract.message("ImuAccel").data_ids)
        result = codec.decode(_msg(0x0A0, data, timestamp=4.0))
        assert isinstance(result, Rejected), raw
        assert result.kind is RejectKind.OUT_OF_RANGE
        assert (result.frame_id, result.timestamp) == (0x0A0, 4.0)
        _assert_one_line_naming(result, "ImuAccel", "AccelZ_mps2")


def test_reject_wheel_speed_out_of_range_but_sna_is_fine(contract: BusContract,
                                                         codec: Codec) -> None:
    raw = {"WheelSpeedFL_mps": 100, "WheelSpeedFR_mps": 8191, "WheelSpeedRL_mps": 8190,
           "WheelSpeedRR_mps": 0}
    decoded = codec.decode(_msg(0x0B0, _raw_frame(contract, "WheelSpeeds", raw, 0)))
    assert isinstance(decoded, Decoded), decoded
    assert decoded.not_available == frozenset({"WheelSpeedFR_mps"})
    assert decoded.values["WheelSpeedRL_mps"] == pytest.approx(81.9)
    assert decoded.values["WheelSpeedFL_mps"] == pytest.approx(1.0)


# Found by tests/test_fuzz_ingest.py: on a DBC with a float signal that declares no range,
# raw inf bits decoded as a value of inf; with a factor that takes a raw value beyond the
# float range (cantools scales integer factors in integers), the frame was "undecodable"
# (MALFORMED, an OverflowError) instead of out of range, and its stream saw no error.
@pytest.mark.parametrize(("float_value", "big_raw", "needle"), [
    (math.inf, 0, "TravelFL_mm = inf"),
    (-math.inf, 0, "TravelFL_mm = -inf"),
    (math.nan, 0, "TravelFL_mm = nan"),
    (1.0, 8191, "TravelFR_mm = inf"),
    (1.0, 1798, "TravelFR_mm = inf"),  # 1.798e308: just beyond the largest float
])
def test_reject_non_finite_or_overflowing_value_as_out_of_range(
        tmp_path: Path, float_value: float, big_raw: int, needle: str) -> None:
    codec = Codec(load_contract(odd_scaling_dbc(tmp_path)))
    spec = codec.contract.message("SuspensionTravel")
    bits = int.from_bytes(struct.pack("<f", float_value), "little")
    data = ((bits << 16) | (big_raw << 48)).to_bytes(8, "little")
    data = bytes(e2e.protect(data, 5, spec.data_ids))
    result = codec.decode(_msg(spec.frame_id, data))
    assert isinstance(result, Rejected), result
    assert result.kind is RejectKind.OUT_OF_RANGE, result.detail
    _assert_one_line_naming(result, "SuspensionTravel", needle)
    # The finite, in-range values of the same frame layout still decode.
    ok = bytes(e2e.protect(((int.from_bytes(struct.pack("<f", 2.5), "little") << 16)
                            ).to_bytes(8, "little"), 6, spec.data_ids))
    decoded = codec.decode(_msg(spec.frame_id, ok))
    assert isinstance(decoded, Decoded), decoded
    assert decoded.values == {"TravelFL_mm": 2.5, "TravelFR_mm": 0.0}


# -------------------------------------------------------------------- unprotected message
def _unprotected_codec(tmp_path: Path) -> Codec:
    contract = load_contract(unprotected_heartbeat_dbc(tmp_path, "unprotected_heartbeat.dbc"))
    assert not contract.message("PredHeartbeat").protected
    return Codec(contract)


def test_unprotected_message_decodes_without_crc(tmp_path: Path) -> None:
    codec = _unprotected_codec(tmp_path)
    decoded = codec.decode(_msg(0x3F0, bytes([0x5A, 0x1F, 0x00, 0x01])))
    assert isinstance(decoded, Decoded), decoded
    assert decoded.counter == 0
    assert decoded.values["Uptime_s"] == 256


def test_unprotected_message_encodes(tmp_path: Path) -> None:
    codec = _unprotected_codec(tmp_path)
    spec = codec.contract.message("PredHeartbeat")
    values = {s: 1.0 for s in spec.payload_signals}
    encoded = codec.encode("PredHeartbeat", values, 0)
    decoded = codec.decode(encoded.message)
    assert isinstance(decoded, Decoded)
    assert decoded.values == pytest.approx(values)


# ----------------------------------------------------------------------- property tests
KNOWN_IDS = sorted(m.frame_id for m in load_contract().messages.values())
FUZZ = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def arbitrary_frames(draw) -> can.Message:
    extended = draw(st.booleans())
    frame_id = draw(st.one_of(
        st.integers(0, 0x1FFFFFFF),
        st.integers(0, 0x7FF),
        st.sampled_from(KNOWN_IDS),
    ))
    return can.Message(
        timestamp=draw(st.floats(0, 1e6)),
        arbitration_id=frame_id,
        is_extended_id=extended,
        data=draw(st.binary(min_size=0, max_size=64)),
        is_fd=draw(st.booleans()),
        is_remote_frame=draw(st.booleans()),
        is_error_frame=draw(st.booleans()),
        check=False,
    )


def _check_consistent(codec: Codec, msg: can.Message, result: Decoded | Rejected) -> None:
    assert isinstance(result, Decoded | Rejected)
    if isinstance(result, Rejected):
        assert result.kind is not RejectKind.MALFORMED, result.detail
        assert isinstance(result.kind, RejectKind)
        assert result.frame_id == msg.arbitration_id
        assert result.detail and "\n" not in result.detail
        return
    assert not (msg.is_fd or msg.is_remote_frame or msg.is_error_frame or msg.is_extended_id)
    spec = codec.contract.by_id(msg.arbitration_id)
    assert spec is not None and spec.name == result.name
    assert len(msg.data) == spec.length_bytes
    assert e2e.crc_ok(bytes(msg.data), spec.data_ids)
    assert result.counter == msg.data[1] & 0x0F
    assert set(result.values) | set(result.not_available) == set(spec.payload_signals)
    for name, value in result.values.items():
        assert math.isfinite(value), name


@settings(FUZZ, max_examples=1000)
@given(arbitrary_frames())
def test_decode_never_raises_on_arbitrary_frames(codec: Codec, msg: can.Message) -> None:
    _check_consistent(codec, msg, codec.decode(msg))


@settings(FUZZ, max_examples=600)
@given(st.sampled_from(KNOWN_IDS), st.binary(min_size=8, max_size=8))
def test_decode_random_8_bytes_on_known_id(codec: Codec, frame_id: int, data: bytes) -> None:
    spec = codec.contract.by_id(frame_id)
    assert spec is not None
    result = codec.decode(_msg(frame_id, data))
    _check_consistent(codec, _msg(frame_id, data), result)
    if isinstance(result, Decoded):
        assert data[0] == e2e.profile2_crc(data, spec.data_ids)
    elif spec.length_bytes != 8:
        assert result.kind is RejectKind.WRONG_DLC
    elif data[0] != e2e.profile2_crc(data, spec.data_ids):
        assert result.kind is RejectKind.BAD_CRC


@settings(FUZZ, max_examples=400)
@given(st.sampled_from(MESSAGE_NAMES), st.binary(min_size=8, max_size=8),
       st.integers(0, 15))
def test_decode_random_payload_with_valid_crc(codec: Codec, name: str, payload: bytes,
                                              counter: int) -> None:
    """With counter and CRC right, the only possible reject is a value out of range."""
    spec = codec.contract.message(name)
    data = bytes(e2e.protect(payload[: spec.length_bytes], counter, spec.data_ids))
    msg = _msg(spec.frame_id, data)
    result = codec.decode(msg)
    _check_consistent(codec, msg, result)
    if isinstance(result, Rejected):
        assert result.kind is RejectKind.OUT_OF_RANGE, result
        return
    assert result.counter == counter
    message = codec.contract.cantools_message(name)
    for sig_name, value in result.values.items():
        sig = message.get_signal_by_name(sig_name)
        assert sig.minimum - sig.scale / 2 - 1e-9 <= value <= sig.maximum + sig.scale / 2 + 1e-9


# ---------------------------------------------------------- the bit-layout path vs cantools
def _frames(contract: BusContract, seed: int, per_message: int) -> list[can.Message]:
    """Random payloads for every message: three in four with a valid CRC (so they reach the
    signal decoding: in range, out of range, SNA), the rest as they come."""
    import random

    rng = random.Random(seed)
    frames = []
    for spec in contract.messages.values():
        for k in range(per_message):
            data = bytearray(rng.getrandbits(8) for _ in range(spec.length_bytes))
            if spec.protected and k % 4:
                data = e2e.protect(data, data[1] & 0x0F, spec.data_ids)
            frames.append(can.Message(arbitration_id=spec.frame_id, data=bytes(data),
                                      is_extended_id=False, timestamp=float(k)))
    return frames


@pytest.mark.parametrize("dbc", ["bundled", "odd_scaling"])
def test_bit_layout_decodes_and_encodes_as_cantools_does(tmp_path: Path, dbc: str) -> None:
    """The shift-and-mask codec against cantools' general path (the oracle): the same
    Decoded or Rejected for every frame, the same bytes for every re-encoding. The odd DBC
    has a float signal (cantools' path for that message) and a factor that overflows."""
    contract = load_contract(odd_scaling_dbc(tmp_path)) if dbc == "odd_scaling" \
        else load_contract()
    fast, oracle = Codec(contract), Codec(contract, bit_layout=False)
    decoded = rejected = reencoded = 0
    for msg in _frames(contract, seed=7, per_message=2000):
        got, want = fast.decode(msg), oracle.decode(msg)
        assert got == want, msg
        if isinstance(got, Rejected):
            rejected += 1
            continue
        decoded += 1
        values = {**got.values, **dict.fromkeys(got.not_available, math.nan)}
        try:
            want_enc = oracle.encode(got.name, values, got.counter, saturate=True)
        except EncodeError:
            with pytest.raises(EncodeError):
                fast.encode(got.name, values, got.counter, saturate=True)
            continue
        got_enc = fast.encode(got.name, values, got.counter, saturate=True)
        assert bytes(got_enc.message.data) == bytes(want_enc.message.data), got.name
        assert got_enc.saturated == want_enc.saturated
        reencoded += 1
    assert decoded > 10_000 and rejected > 5_000 and reencoded > 10_000
    # Every message of the bundled DBC takes the fast path; the float one does not.
    takes_bits = {n: c.fields is not None for n, c in fast._by_name.items()}
    assert all(takes_bits.values()) if dbc == "bundled" else not takes_bits["SuspensionTravel"]
