"""The bus factory: every component's bus comes from make_bus."""

from __future__ import annotations

import socket
import time

import can
import pytest

from hil.canbus import kernel_filters, make_bus
from hil.errors import BusOpenError
from tests.cli_run import drain as cli_drain


def _host_has_socketcan() -> bool:
    try:
        socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return False
    return True


def test_virtual_buses_on_one_channel_see_each_other():
    a = make_bus("virtual", "factory-test")
    b = make_bus("virtual", "factory-test")
    try:
        a.send(can.Message(arbitration_id=0x0A0, data=b"\x01\x02", is_extended_id=False))
        msg = b.recv(timeout=1.0)
        assert msg is not None and msg.arbitration_id == 0x0A0 and bytes(msg.data) == b"\x01\x02"
        assert a.recv(timeout=0.05) is None  # own messages are not echoed by default
    finally:
        a.shutdown()
        b.shutdown()


def test_software_filters_on_the_virtual_bus(contract):
    rx = make_bus("virtual", "factory-filter",
                  can_filters=kernel_filters(contract, ["ImuAccel", "WheelSpeeds"]))
    tx = make_bus("virtual", "factory-filter")
    try:
        for fid in (0x0A0, 0x0A1, 0x0B0, 0x200, 0x1A0):
            tx.send(can.Message(arbitration_id=fid, data=bytes(8), is_extended_id=False))
        got = []
        while (msg := rx.recv(timeout=0.1)) is not None:
            got.append(msg.arbitration_id)
        assert got == [0x0A0, 0x0B0]
    finally:
        rx.shutdown()
        tx.shutdown()


def test_kernel_filters_are_exact_11_bit_matches(contract):
    assert kernel_filters(contract, ["ImuRate"]) == [
        {"can_id": 0x0A1, "can_mask": 0x7FF, "extended": False}]


def test_unknown_interface_is_one_clear_error():
    with pytest.raises(BusOpenError, match=r"unknown python-can interface 'bogus' \(known: "):
        make_bus("bogus", "x")


@pytest.mark.skipif(_host_has_socketcan(), reason="this kernel has SocketCAN")
def test_socketcan_on_a_kernel_without_can_says_what_to_do():
    with pytest.raises(BusOpenError) as info:
        make_bus("socketcan", "vcan0")
    text = str(info.value)
    assert "cannot open socketcan channel 'vcan0'" in text
    assert "this kernel has no SocketCAN" in text and "\n" not in text


def test_a_send_only_virtual_bus_keeps_no_copy_of_the_others_frames():
    """A virtual bus keeps what the others send until it is read: one that only sends
    would grow without bound."""
    tx = make_bus("virtual", "factory-send-only", send_only=True)
    peer = make_bus("virtual", "factory-send-only")
    try:
        for k in range(500):
            peer.send(can.Message(arbitration_id=0x100 + k % 7, data=b"\x01", is_extended_id=False))
        assert tx.recv(timeout=0.01) is None
        tx.send(can.Message(arbitration_id=0x0A1, data=b"\x02", is_extended_id=False))
        got = peer.recv(timeout=1.0)  # it still sends
        assert got is not None and got.arbitration_id == 0x0A1
    finally:
        tx.shutdown()
        peer.shutdown()
    fresh = make_bus("virtual", "factory-send-only")  # the channel's list is left clean
    try:
        assert fresh.recv(timeout=0.01) is None
    finally:
        fresh.shutdown()


def test_udp_multicast_stays_on_this_host_and_takes_a_burst():
    """hil demo's bus between processes: time to live 0 (never leaves the host) and the
    enlarged receive buffer (the default one kept 256 of a 1,000-frame burst)."""
    group = "239.74.250.17"
    tx, rx = make_bus("udp_multicast", group), make_bus("udp_multicast", group)
    try:
        sock = rx._multicast._socket
        assert tx._multicast._socket.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0
        assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) >= 1 << 20
        for k in range(1000):
            tx.send(can.Message(arbitration_id=0x100, data=k.to_bytes(2, "big"),
                                is_extended_id=False))
        got = []
        while (msg := rx.recv(timeout=0.5)) is not None:
            got.append(int.from_bytes(msg.data, "big"))
        assert got == list(range(1000))
    finally:
        tx.shutdown()
        rx.shutdown()


def test_udp_multicast_groups_do_not_hear_each_other():
    """python-can binds every group's socket to the same port on any address, where Linux by
    default delivers the datagrams of every group any socket of the host joined: two demos
    (or a test beside a running daemon) on different groups crossed their traffic."""
    a_tx, a_rx = make_bus("udp_multicast", "239.74.250.21"), make_bus("udp_multicast",
                                                                       "239.74.250.21")
    b_rx = make_bus("udp_multicast", "239.74.250.22")
    try:
        for k in range(10):
            a_tx.send(can.Message(arbitration_id=0x100 + k, is_extended_id=False))
        assert [m.arbitration_id for m in cli_drain(a_rx)] == [0x100 + k for k in range(10)]
        assert cli_drain(b_rx, quiet_s=0.3) == []
    finally:
        for bus in (a_tx, a_rx, b_rx):
            bus.shutdown()


def test_a_bus_opened_beside_another_groups_traffic_hears_none_of_it():
    """python-can joins the group before the factory can turn IP_MULTICAST_ALL off: a frame
    of another group sent in that moment used to stay queued (a DamperCmd of an ECU running
    beside the test). Opened fifty times beside another process flooding a group this host
    has joined, the bus hears none of it."""
    import subprocess
    import sys

    flood = subprocess.Popen([sys.executable, "-c", (
        "from hil.canbus.factory import make_bus\n"
        "import can\n"
        "tx = make_bus('udp_multicast', '239.74.250.31')\n"
        "rx = make_bus('udp_multicast', '239.74.250.31')\n"
        "m = can.Message(arbitration_id=0x90, is_extended_id=False)\n"
        "while True:\n"
        "    tx.send(m)\n")])
    heard = []
    try:
        time.sleep(2.0)  # its imports, then the flood
        assert flood.poll() is None
        for _ in range(50):
            quiet = make_bus("udp_multicast", "239.74.250.32")
            try:
                heard += cli_drain(quiet, quiet_s=0.01)
            finally:
                quiet.shutdown()
    finally:
        flood.kill()
        flood.wait()
    assert heard == []
