"""``hil demo --iface vcan0``: the plant, the daemon and the ECU as SocketCAN nodes, with
can-utils' candump as the independent witness of what crossed the kernel's bus."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections import Counter

import pytest

from tests.vcan.peers import Candump, parse_candump_l, sync_marker

pytestmark = pytest.mark.vcan

TRACK_S = 2.0  # the ride metrics skip the first second: one is left
LEAD_IN_S = 3.0  # the simulator's settling lead-in before the track (plant cycles count it)
WITNESSED = {0x0A0: "ImuAccel", 0x200: "PredHeave", 0x203: "PredStatus", 0x090: "DamperCmd"}


def test_demo_on_vcan0_runs_plant_daemon_and_ecu_as_socketcan_nodes(vcan_channel, bus,
                                                                     tmp_path):
    # Filtered in the kernel: candump prints only the witnessed ids and the sync marker.
    dump = Candump(vcan_channel, ",".join(f"{i:03X}:7FF" for i in [*WITNESSED, 0x7FF]))
    try:
        dump.wait_for("7FF#05", bus, sync_marker(5))
        # The emulated VM starts an interpreter with torch and ONNX Runtime in minutes, and
        # misses many of the plant's 1 ms cycles: late cycles are caught up (simulated time is
        # exact), and counted; what must hold is the traffic and its accounting. The phase
        # lead (an offline run of the model over the drive, minutes under the emulation)
        # is the host tests' business.
        out = subprocess.run(
            [sys.executable, "-m", "hil", "demo", "--iface", vcan_channel, "--duration",
             f"{TRACK_S:g}", "--no-compare", "--no-lead", "--start-timeout", "600",
             "--out", str(tmp_path)],
            capture_output=True, text=True, timeout=1500,
        )
    finally:
        lines = dump.stop_and_collect()
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert f"daemon and ECU running as processes on socketcan {vcan_channel}" in out.stderr
    assert re.search(r"dashboard: http://127\.0\.0\.1:\d+/", out.stderr)

    report = json.loads((tmp_path / "demo.json").read_text())
    assert report["config"]["interface"] == "socketcan" and not report["interrupted"]
    assert report["plant_cycles"] == round((TRACK_S + LEAD_IN_S) * 1000)
    daemon, ecu = report["daemon"], report["ecu"]
    seen = Counter(WITNESSED[fid] for _, _, fid, _ in map(parse_candump_l, lines)
                   if fid in WITNESSED)
    print(f"daemon: {daemon['cycles']} cycles, {daemon['valid_cycles']} valid, missed "
          f"{daemon['missed_deadlines']}, reasons {daemon['cycles_with_reason']}, sent "
          f"{daemon['frames_sent']}, stored {daemon['frames_stored']}; ECU: modes "
          f"{ecu['mode_cycles']}, sent {ecu['frames_sent']}; plant late "
          f"{report['plant_late_cycles']} of {report['plant_cycles']}; candump {dict(seen)}")
    # Under the VM's emulation the nodes fall behind, so the daemon rightly judges its
    # streams stale or slow and never fills a window (one run: 3,650 cycles, all WarmingUp,
    # 3,497 StaleInput, 177 InputTiming): valid predictions are not required.
    assert daemon["cycles"] > 0 and daemon["bus"]["errors"] == {}
    assert sum(ecu["mode_cycles"].values()) == ecu["cycles"] > 0
    assert ecu["bus"]["errors"] == {}
    assert (tmp_path / "demo.html").stat().st_size > 10_000

    # candump saw exactly what each node says it sent.
    assert seen["PredHeave"] == daemon["frames_sent"]["PredHeave"] > 0
    assert seen["PredStatus"] == daemon["frames_sent"]["PredStatus"]
    assert seen["DamperCmd"] == ecu["frames_sent"]["DamperCmd"] > 0
    # Each node stored at most the IMU frames the plant put on the bus, and a shortfall did
    # not pass unnoticed. With the compiled plant kernel the plant runs near real time even
    # under the emulation, where a daemon's cycle is some 50x slower: it falls behind, its
    # socket's queue fills and the kernel drops frames (one run: 1,420 of 2,000 stored); the
    # alive counter's gaps then restart its window.
    for node, restarts in ((daemon, "window_restarts"), (ecu, "imu_restarts")):
        stored = node["frames_stored"]["ImuAccel"]
        assert 0 < stored <= seen["ImuAccel"], (stored, seen["ImuAccel"])
        if stored < seen["ImuAccel"]:
            assert node[restarts] > 0 or node["input_faults"], node
