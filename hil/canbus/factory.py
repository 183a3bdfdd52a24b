"""The one place that opens python-can buses: components take the ``can.BusABC`` it returns."""

from __future__ import annotations

import contextlib
import queue
import socket
import sys
import time
from collections.abc import Iterable, Sequence
from typing import Any

import can

from hil.canbus.contract import BusContract
from hil.errors import BusOpenError

DEFAULT_INTERFACE = "socketcan"
DEFAULT_CHANNEL = "vcan0"
# Enough for ~1 s of a fully loaded 500 kbit/s bus (about 3,700 frames of 16-byte skbs and
# their overhead); the kernel default holds only a few hundred frames.
DEFAULT_RCVBUF_BYTES = 4 * 1024 * 1024
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux value; Python does not export it
_IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)  # Linux values, likewise
_IPV6_MULTICAST_ALL = getattr(socket, "IPV6_MULTICAST_ALL", 29)


def kernel_filters(contract: BusContract, names: Iterable[str]) -> list[dict[str, Any]]:
    """python-can ``can_filters`` that pass exactly the named 11-bit frames."""
    return [
        {"can_id": contract.message(n).frame_id, "can_mask": 0x7FF, "extended": False}
        for n in names
    ]


def make_bus(
    interface: str = DEFAULT_INTERFACE,
    channel: str = DEFAULT_CHANNEL,
    *,
    can_filters: Sequence[dict[str, Any]] | None = None,
    receive_own_messages: bool = False,
    rcvbuf_bytes: int = DEFAULT_RCVBUF_BYTES,
    send_only: bool = False,
    **kwargs: Any,
) -> can.BusABC:
    """Open a bus; any failure becomes one :class:`BusOpenError` line that says what to do.

    ``send_only``: the bus is never read. A ``virtual`` bus keeps a copy of every frame the
    others send until it is read, so one that only sends would grow without bound (16,000
    frames in 40 s of ``hil bench swap``, all of them work for the garbage collector); a
    send-only one keeps none. (A SocketCAN socket's receive buffer is bounded by the kernel.)
    """
    if interface not in can.VALID_INTERFACES:
        known = ", ".join(sorted(can.VALID_INTERFACES))
        raise BusOpenError(f"unknown python-can interface {interface!r} (known: {known})")
    if interface == "udp_multicast":
        # python-can's bus over UDP multicast between processes of one host: a time to live
        # of 0 keeps every frame on this host (its default, 1, reaches the whole LAN).
        kwargs.setdefault("hop_limit", 0)
    try:
        bus = can.Bus(
            interface=interface,
            channel=channel,
            can_filters=list(can_filters) if can_filters else None,
            receive_own_messages=receive_own_messages,
            **kwargs,
        )
    except Exception as exc:  # python-can backends raise CanError, OSError, ValueError, ...
        raise BusOpenError(_open_error(interface, channel, exc)) from None
    if interface == "socketcan":
        _enlarge_rcvbuf(getattr(bus, "socket", None), rcvbuf_bytes)
    elif interface == "udp_multicast":  # its UDP socket (python-can keeps it private)
        sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
        _enlarge_rcvbuf(sock, rcvbuf_bytes)
        _only_own_group(sock)
    if send_only and interface == "virtual":
        _discard_received(bus)
    return bus


class _Discard:
    """A virtual bus's receive queue that keeps nothing."""

    def put(self, msg: can.Message, block: bool = True, timeout: float | None = None) -> None:
        pass

    def get(self, block: bool = True, timeout: float | None = None) -> can.Message:
        if block and timeout:
            time.sleep(timeout)
        raise queue.Empty


def _discard_received(bus: can.BusABC) -> None:
    """Swap python-can's VirtualBus receive queue (its ``queue`` attribute, also listed in
    ``channel``, the queues a send goes to) for one that keeps nothing."""
    from can.interfaces.virtual import channels_lock

    rx, peers = getattr(bus, "queue", None), getattr(bus, "channel", None)
    if rx is None or not isinstance(peers, list):
        return
    discard = _Discard()
    with channels_lock:
        peers[peers.index(rx)] = discard
        bus.queue = discard  # type: ignore[attr-defined]


def _open_error(interface: str, channel: str, exc: Exception) -> str:
    text = f"cannot open {interface} channel {channel!r}: {exc}"
    if interface == "socketcan":
        if (isinstance(exc, OSError) and exc.errno == 97) or "Address family" in str(exc):
            text += (" (this kernel has no SocketCAN; use --interface virtual, or run the vcan "
                     "suite with scripts/vcan_vm.py)")
        elif "No such device" in str(exc):
            text += (f" (create it: sudo modprobe vcan && sudo ip link add dev {channel} type vcan"
                     f" && sudo ip link set up {channel})")
    return text


def _enlarge_rcvbuf(sock: socket.socket | None, rcvbuf_bytes: int) -> None:
    if sock is None:
        return
    try:  # SO_RCVBUFFORCE ignores net.core.rmem_max but needs CAP_NET_ADMIN
        sock.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, rcvbuf_bytes)
    except OSError:
        with contextlib.suppress(OSError):  # capped at rmem_max; better than the default
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)


def _only_own_group(sock: socket.socket | None) -> None:
    """python-can binds each group's socket to one port on any address, where Linux delivers
    the datagrams of every group that any socket of the host joined (IP_MULTICAST_ALL, on by
    default): buses on two groups would hear each other. Off, a socket gets its own group's."""
    if sock is None or not sys.platform.startswith("linux"):
        return
    if sock.family == socket.AF_INET:
        sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
    elif sock.family == socket.AF_INET6:
        with contextlib.suppress(OSError):  # IPV6_MULTICAST_ALL: Linux 4.20 and later
            sock.setsockopt(socket.IPPROTO_IPV6, _IPV6_MULTICAST_ALL, 0)
    # Between python-can's bind and the option above, another group's datagram may already
    # have been queued (seen with a daemon and an ECU running beside a test): drop what the
    # socket holds, so the bus hears what is sent on its group from its opening on.
    _drain(sock)


def _drain(sock: socket.socket) -> int:
    dropped = 0
    with contextlib.suppress(BlockingIOError, InterruptedError):
        while True:
            sock.recv(65536, socket.MSG_DONTWAIT)
            dropped += 1
    return dropped


def receive_buffer_bytes(bus: can.BusABC) -> int | None:
    """The kernel's receive buffer size of a socket-based bus (None for other buses)."""
    sock = getattr(bus, "socket", None)
    return None if sock is None else sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
