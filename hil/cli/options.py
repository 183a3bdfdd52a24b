"""Argument helpers shared by subcommands (bus selection, value parsers)."""

from __future__ import annotations

import argparse
import math

from hil.canbus.factory import DEFAULT_CHANNEL


def positive_seconds(text: str) -> float:
    """Parse '10', '10s', '2.5s' or '500ms' into seconds."""
    raw = text.strip().lower()
    scale = 1.0
    if raw.endswith("ms"):
        raw, scale = raw[:-2], 1e-3
    elif raw.endswith("s"):
        raw = raw[:-1]
    try:
        value = float(raw) * scale
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not a duration: {text!r} (try 10, 10s or 500ms)"
        ) from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"duration must be positive, got {text!r}")
    return value


def positive_int(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must not be negative, got {text!r}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def add_bus_arguments(parser: argparse.ArgumentParser, *, default_interface: str) -> None:
    group = parser.add_argument_group("CAN bus")
    group.add_argument("--interface", default=default_interface, metavar="NAME",
                       help="python-can interface: socketcan for a real or virtual SocketCAN "
                       "device, virtual for an in-process bus (default: %(default)s)")
    group.add_argument("--iface", "--channel", dest="channel", default=None, metavar="CHANNEL",
                       help=f"channel, e.g. vcan0 or can0 (default: {DEFAULT_CHANNEL} for "
                       "socketcan, an in-process channel for virtual); naming a SocketCAN "
                       "device implies --interface socketcan")
    group.add_argument("--dbc", default=None, metavar="FILE",
                       help="CAN database (default: the bundled dbc/pigcnn_bus.dbc)")


def resolve_bus(args: argparse.Namespace, virtual_channel: str) -> tuple[str, str]:
    """Interface and channel from the shared arguments."""
    interface, channel = args.interface, args.channel
    if channel is not None and interface == "virtual" and _looks_like_socketcan(channel):
        interface = "socketcan"
    if channel is None:
        channel = virtual_channel if interface == "virtual" else DEFAULT_CHANNEL
    return interface, channel


def _looks_like_socketcan(channel: str) -> bool:
    return channel.rstrip("0123456789") in ("can", "vcan", "vxcan", "slcan")
