"""The bus contract on a real SocketCAN, against can-utils and the cantools CLI as peers."""

from __future__ import annotations

import math
import subprocess
import time

import can
import pytest

from hil.canbus import Codec, Decoded, FrameReceiver, Packer, Rejected, RejectKind, kernel_filters
from hil.canbus.contract import BusContract
from hil.canbus.vectors import e2e_vectors
from tests.vcan.peers import TIMEOUT_S, Candump, parse_candump_l, python_tool, sync_marker

pytestmark = pytest.mark.vcan


def _frames(contract: BusContract, codec: Codec) -> list[can.Message]:
    """Every message's test vector, then a run of 40 IMU frames through the counter wrap."""
    msgs = [can.Message(arbitration_id=v.frame_id, data=v.data, is_extended_id=False)
            for v in e2e_vectors(contract)]
    packer = Packer(codec)
    for i in range(40):
        msgs.append(packer.pack("ImuAccel", {"AccelX_mps2": 0.01 * i, "AccelY_mps2": -0.02 * i,
                                             "AccelZ_mps2": 9.81 + 0.1 * i}).message)
    return msgs


def test_python_can_frames_are_seen_by_candump(bus, candump: Candump, contract, codec):
    candump.wait_for("7FF#01", bus, sync_marker(1))
    sent = _frames(contract, codec)
    for msg in sent:
        bus.send(msg)
    lines = candump.wait_for("7FF#02", bus, sync_marker(2))
    frames = [parse_candump_l(line) for line in lines if "#" in line]
    got = [(fid, data) for _, _, fid, data in frames if fid != 0x7FF]
    assert got == [(m.arbitration_id, bytes(m.data)) for m in sent]
    stamps = [ts for ts, _, fid, _ in frames if fid != 0x7FF]
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < TIMEOUT_S


def _cansend(channel: str, frame: str) -> None:
    subprocess.run(["cansend", channel, frame], check=True, timeout=TIMEOUT_S)


def _recv(bus: can.BusABC) -> can.Message:
    msg = bus.recv(timeout=TIMEOUT_S)
    assert msg is not None, "nothing received from cansend"
    return msg


def test_cansend_frames_are_decoded_by_our_codec(bus, vcan_channel, contract, codec):
    # The receiver's clock is injected, one millisecond a frame: a cansend takes longer
    # than the counter's wrap in the emulated VM, after which the receiver would rightly
    # start its counter check afresh and take the repeat below as a first frame.
    receiver = FrameReceiver(codec)
    clock_s = iter(i * 1e-3 for i in range(10_000))
    for v in e2e_vectors(contract):
        _cansend(vcan_channel, f"{v.frame_id:03X}#{v.data.hex().upper()}")
        msg = _recv(bus)
        assert msg.timestamp > 1e9  # a kernel (realtime) timestamp, not zero
        result = receiver.receive(msg, now_s=next(clock_s))
        assert isinstance(result, Decoded), result
        assert result.name == v.name and result.counter == v.counter
        for name, value in v.values.items():
            scale = contract.cantools_message(v.name).get_signal_by_name(name).scale
            assert math.isclose(result.values[name], value, abs_tol=scale / 2), name

    imu = next(v for v in e2e_vectors(contract) if v.name == "ImuAccel")
    corrupt = bytearray(imu.data)
    corrupt[5] ^= 0x01
    bad = {
        f"0A0#{corrupt.hex()}": RejectKind.BAD_CRC,
        f"0A0#{imu.data[:6].hex()}": RejectKind.WRONG_DLC,
        "7A5#0011223344556677": RejectKind.UNKNOWN_ID,
        "0A0#R": RejectKind.REMOTE_FRAME,
        f"000000A0#{imu.data.hex()}": RejectKind.EXTENDED_ID,
        f"0A0#{imu.data.hex()}": RejectKind.REPEATED,  # the vector's counter again
    }
    for frame, kind in bad.items():
        _cansend(vcan_channel, frame)
        result = receiver.receive(_recv(bus), now_s=next(clock_s))
        assert isinstance(result, Rejected) and result.kind is kind, (frame, result)
    assert sum(receiver.rejects.values()) == len(bad)


def test_candump_log_decodes_with_the_cantools_cli(bus, candump: Candump, contract, codec):
    candump.wait_for("7FF#03", bus, sync_marker(3))
    vectors = e2e_vectors(contract)
    for v in vectors:
        bus.send(can.Message(arbitration_id=v.frame_id, data=v.data, is_extended_id=False))
    lines = candump.wait_for("7FF#04", bus, sync_marker(4))
    log = "\n".join(line for line in lines if "7FF#" not in line) + "\n"
    out = subprocess.run(
        python_tool("cantools", "decode", "--single-line", "--no-decode-choices",
                    str(contract.path)),
        input=log, capture_output=True, text=True, timeout=10 * TIMEOUT_S, check=True,
    ).stdout.splitlines()
    assert len(out) == len(vectors)
    for line, v in zip(out, vectors, strict=True):
        assert f":: {v.name}(" in line, line
        fields = dict(
            part.split(": ", 1) for part in line.split("(", 2)[2].rstrip(")").split(", ")
        )
        for name, value in v.values.items():
            scale = contract.cantools_message(v.name).get_signal_by_name(name).scale
            decoded = float(fields[name].split()[0])
            assert math.isclose(decoded, value, abs_tol=scale / 2), (v.name, name, decoded)


def test_kernel_filters_pass_only_the_sensor_frames(vcan_channel, contract, codec):
    from hil.canbus import make_bus

    sensors = ("ImuAccel", "ImuRate", "WheelSpeeds")
    rx = make_bus("socketcan", vcan_channel, can_filters=kernel_filters(contract, sensors))
    tx = make_bus("socketcan", vcan_channel)
    try:
        wanted = {contract.message(n).frame_id for n in sensors}
        sent_wanted = 0
        for v in e2e_vectors(contract):
            tx.send(can.Message(arbitration_id=v.frame_id, data=v.data, is_extended_id=False))
            sent_wanted += v.frame_id in wanted
        tx.send(can.Message(arbitration_id=0x0A0 | 0x100, data=bytes(8), is_extended_id=False))
        got = []
        while (msg := rx.recv(timeout=5.0)) is not None:
            got.append(msg.arbitration_id)
        assert sorted(got) == sorted(wanted) and len(got) == sent_wanted == 3
    finally:
        rx.shutdown()
        tx.shutdown()


def test_make_bus_enlarges_the_receive_buffer(bus):
    from hil.canbus.factory import DEFAULT_RCVBUF_BYTES, receive_buffer_bytes

    # The kernel reports twice the requested size (it accounts for its own overhead).
    assert receive_buffer_bytes(bus) >= DEFAULT_RCVBUF_BYTES


def test_a_burst_larger_than_the_default_buffer_is_not_lost(vcan_channel, contract, codec):
    """The VM note saw 278 of 1,000 back-to-back frames arrive with the default buffer."""
    from hil.canbus import make_bus

    rx = make_bus("socketcan", vcan_channel)
    tx = make_bus("socketcan", vcan_channel)
    try:
        packer = Packer(codec)
        n = 2000
        for i in range(n):
            tx.send(packer.pack("ImuRate", {"RateX_dps": 0.0, "RateY_dps": 0.0,
                                            "RateZ_dps": (i % 1000) * 0.5}).message)
        receiver = FrameReceiver(codec)
        statuses = []
        cycle_s = codec.contract.messages["ImuRate"].cycle_time_s
        while (msg := rx.recv(timeout=5.0)) is not None:
            # One cycle a frame on the receiver's clock: a pause of the emulated VM longer
            # than the counter's wrap would otherwise restart the counter check.
            result = receiver.receive(msg, now_s=len(statuses) * cycle_s)
            assert isinstance(result, Decoded), result
            statuses.append(result.e2e_status)
        assert len(statuses) == n
        assert all(s.value == "ok" for s in statuses[1:])
    finally:
        rx.shutdown()
        tx.shutdown()
