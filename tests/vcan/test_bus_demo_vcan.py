"""``hil demo --iface vcan0``: the same nodes as separate SocketCAN sockets."""

from __future__ import annotations

import subprocess
import sys

import pytest

pytestmark = pytest.mark.vcan


def test_demo_runs_on_vcan0_and_detects_every_injected_fault(vcan_channel, candump):
    # Under the VM's software emulation the sensor node misses many 2 ms deadlines; that is
    # counted, not a failure. What must hold: frames cross the kernel, every fault is caught.
    out = subprocess.run(
        [sys.executable, "-m", "hil", "demo", "--bus-only", "--iface", vcan_channel,
         "--duration", "8"],
        capture_output=True, text=True, timeout=600,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "hil demo: socketcan bus 'vcan0'" in out.stderr
    assert "result: OK, every injected fault was detected and counted" in out.stdout
    # can-utils saw the same traffic on the interface.
    lines = candump.wait_for("0B0#")
    assert any(" 0A0#" in line for line in lines + candump.seen)
