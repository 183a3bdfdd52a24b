"""Fixtures for tests on a real SocketCAN interface.

Where ``vcan0`` or the can-utils are missing these tests skip, unless ``HIL_REQUIRE_VCAN=1``
(set by scripts/vcan_vm.py and by scripts/test.sh), where they fail: a vcan suite that
silently skips in CI does not count.
"""

from __future__ import annotations

import os
import shutil
import socket
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from hil.canbus import make_bus
from tests.vcan.peers import Candump

CHANNEL = os.environ.get("HIL_VCAN_CHANNEL", "vcan0")
REQUIRED = os.environ.get("HIL_REQUIRE_VCAN") == "1"


def _unavailable(reason: str) -> None:
    if REQUIRED:
        pytest.fail(f"HIL_REQUIRE_VCAN=1 but {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def vcan_channel() -> str:
    try:
        socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        _unavailable(f"this kernel has no SocketCAN ({exc}); run scripts/vcan_vm.py")
    if not Path(f"/sys/class/net/{CHANNEL}").exists():
        _unavailable(f"no interface {CHANNEL} (ip link add dev {CHANNEL} type vcan)")
    for tool in ("candump", "cansend"):
        if shutil.which(tool) is None:
            _unavailable(f"can-utils' {tool} is not installed")
    return CHANNEL


@pytest.fixture
def bus(vcan_channel: str) -> Iterator[can.BusABC]:
    b = make_bus("socketcan", vcan_channel)
    yield b
    b.shutdown()


@pytest.fixture
def candump(vcan_channel: str) -> Iterator[Candump]:
    dump = Candump(vcan_channel)
    yield dump
    dump.stop()
