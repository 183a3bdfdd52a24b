"""``hil demo --bus-only`` end to end on the in-process virtual bus, in real time."""

from __future__ import annotations

import itertools

import can
import pytest

from hil.canbus import Decoded
from hil.canbus.codec import RejectKind
from hil.cli import main
from hil.harness.bus_demo import IMU_PERIOD_S, BusDemoConfig, run_bus_demo

#: Against the wall clock (threads, processes, real sleeps): scripts/beside_busy_loop.sh
#: runs these beside a busy loop.
pytestmark = pytest.mark.realtime

_channels = itertools.count()


def _config(**kw) -> BusDemoConfig:
    return BusDemoConfig(channel=f"demo-test-{next(_channels)}", **kw)


def test_every_injected_fault_is_detected_and_counted_once():
    # The replay's count (it and the genuine frame after it fail the counter check) holds
    # only while the sender keeps its rate: a stall of a counter wrap (32 ms) right after
    # it restarts the check, as E2E profile 2 does, and the next frame passes. A stall
    # anywhere else changes no count (a restarted check's first frame is good). So only a
    # run whose counts differ and that had such a stall tests the machine, not the
    # detection: it runs again (at most twice). On a loaded machine most runs stall.
    for _ in range(3):
        report = run_bus_demo(_config(duration_s=2.5))
        if dict(report.rejects) == dict(report.injected) or not report.resyncs["ImuAccel"]:
            break
    else:
        pytest.fail(f"three runs each lost a counted fault to a sender stall of a counter "
                    f"wrap: rejects {dict(report.rejects)}, resyncs {report.resyncs}")
    assert report.errors == []
    assert dict(report.rejects) == dict(report.injected)
    assert set(report.injected) == {RejectKind.BAD_CRC, RejectKind.WRONG_DLC,
                                    RejectKind.UNKNOWN_ID, RejectKind.COUNTER_JUMP,
                                    RejectKind.OUT_OF_RANGE, RejectKind.ERROR_FRAME}
    assert report.injected[RejectKind.COUNTER_JUMP] == 2
    # The replay costs one genuine ImuAccel frame (the one after it fails the counter check).
    assert report.received["ImuAccel"] == report.sent["ImuAccel"] - 1
    assert report.received["ImuRate"] == report.sent["ImuRate"]
    assert report.received["WheelSpeeds"] == report.sent["WheelSpeeds"]
    # Each of the four ImuAccel faults drops the stream to INVALID and back: 2 + 4 * 2.
    assert report.stream_transitions["ImuAccel"] == 10
    assert report.stream_states == {"ImuAccel": "valid", "ImuRate": "valid",
                                    "WheelSpeeds": "valid"}
    assert report.ok


def test_sensor_node_keeps_the_dbc_rate_without_drift():
    report = run_bus_demo(_config(duration_s=2.0, inject_faults=False))
    assert sum(report.rejects.values()) == 0
    # Each 2 ms deadline of the node's run either sent one frame pair or was counted as
    # missed: no drift (to the one deadline it woke at and found the stop).
    deadlines = report.sent["ImuAccel"] + report.missed_deadlines
    assert 0 <= round(report.sensor_span_s / IMU_PERIOD_S) - deadlines <= 1
    assert report.sensor_span_s == pytest.approx(report.duration_s, abs=0.5)
    assert report.sent["ImuRate"] == report.sent["ImuAccel"]
    # A wheel-speed slot (every 5th deadline) is only lost if all 5 of its deadlines are, so
    # at most missed / 5 slots go; on an idle machine missed is close to 0.
    lost_at_most = report.missed_deadlines / 5
    assert deadlines / 5 - lost_at_most - 1 <= report.sent["WheelSpeeds"] <= deadlines / 5 + 1
    assert 0 < report.measured_load_pct < report.nominal_sensor_load_pct


def test_recording_is_a_candump_log_that_python_can_reads_back(tmp_path, codec):
    path = tmp_path / "demo.log"
    report = run_bus_demo(_config(duration_s=1.5, record_path=str(path)))
    frames = list(can.LogReader(str(path)))
    decoded = [codec.decode(m) for m in frames]
    accepted = [d for d in decoded if isinstance(d, Decoded)]
    on_bus = sum(report.sent.values()) + sum(1 for k in report.injected
                                              for _ in range(report.injected[k]))
    # Every genuine frame is in the log, plus the injected ones (the replay is one frame).
    assert len(frames) == on_bus - 1
    assert len(accepted) == sum(report.sent.values()) + 1  # the replayed frame decodes fine
    assert {d.name for d in accepted} == {"ImuAccel", "ImuRate", "WheelSpeeds"}


def test_cli_demo_prints_the_summary(capsys):
    rc = main(["demo", "--bus-only", "--duration", "1.5", "--iface", f"demo-cli-{next(_channels)}",
               "--interface", "virtual"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "result: OK, every injected fault was detected and counted" in out
    assert "bus load measured (exact bit stuffing)" in out


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_ctrl_c_or_sigterm_ends_the_demo_with_the_summary_so_far(sig):
    import signal
    import subprocess
    import sys
    import time

    # A test suite started in the background (``cmd &`` without job control) runs with
    # SIGINT ignored, and a child inherits that: give the demo the terminal's default, as
    # Ctrl-C in a terminal would find it.
    proc = subprocess.Popen([sys.executable, "-m", "hil", "demo", "--bus-only", "--duration", "60"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert proc.stderr is not None
    assert proc.stderr.readline().startswith("hil demo: virtual bus")  # started
    time.sleep(2.0)
    proc.send_signal(getattr(signal, sig))
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, out + err
    assert "(interrupted)" in out.splitlines()[0]
    assert "result: OK" in out
    assert "Traceback" not in err
