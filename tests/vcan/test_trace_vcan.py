"""Traces on a real SocketCAN, both directions against the standard tools: a trace we write
plays with can-utils' ``canplayer`` (candump format) and python-can's ``can.player`` (BLF);
recordings made by ``candump -L`` and by ``can.logger`` play with ``hil replay``; and
``hil record`` captures what ``canplayer`` sends. candump is the independent receiver
throughout.

The traces are sparse (an IMU pair every 10 ms, wheel speeds every 50 ms: 250 frames/s) and
short: under the VM's emulation a Python sender cannot keep a real bus's 1,300 frames/s
(timing figures are the benchmark's, on the host: docs/traces.md).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from hil.canbus import Codec, Packer
from hil.canbus.bus_facts import ACCEL_SIGNALS, RATE_SIGNALS, WHEEL_SIGNALS
from hil.trace.compare import compare_traces
from hil.trace.formats import load_trace, write_trace
from tests.vcan.peers import Candump, parse_candump_l, python_tool, sync_marker

pytestmark = pytest.mark.vcan

STEP_TIMEOUT_S = 400.0  # one subprocess under TCG: interpreter start-up and imports
TRACE_S = 1.5


def _trace(codec: Codec, channel: str, seconds: float = TRACE_S) -> list[can.Message]:
    packer = Packer(codec)
    t0 = time.time()
    out = []
    for i in range(round(seconds * 100)):
        t = i / 100
        w = 2 * math.pi * t
        accel = (0.8 * math.sin(1.3 * w), 0.5 * math.sin(2.1 * w), 9.81 + 1.5 * math.sin(4 * w))
        rate = (3.0 * math.sin(0.9 * w), 2.0 * math.sin(1.7 * w), 1.0 * math.sin(0.4 * w))
        out.append(packer.pack("ImuAccel", dict(zip(ACCEL_SIGNALS, accel, strict=True)),
                               timestamp=t0 + t).message)
        out.append(packer.pack("ImuRate", dict(zip(RATE_SIGNALS, rate, strict=True)),
                               timestamp=t0 + t).message)
        if i % 5 == 0:
            out.append(packer.pack("WheelSpeeds", dict.fromkeys(WHEEL_SIGNALS, 16.7),
                                   timestamp=t0 + t).message)
    for msg in out:
        msg.channel = channel
    return out


def _between_markers(dump: Candump, bus: can.BusABC, run) -> list[can.Message]:  # type: ignore[no-untyped-def]
    """candump's frames sent while ``run()`` ran (sync markers 0x7FF before and after)."""
    dump.wait_for("7FF#01", bus, sync_marker(1))
    run()
    lines = dump.wait_for("7FF#02", bus, sync_marker(2))
    got = []
    for line in lines:
        if "#" not in line:
            continue
        ts, _, fid, data = parse_candump_l(line)
        if fid != 0x7FF:
            got.append(can.Message(timestamp=ts, arbitration_id=fid, data=data,
                                   is_extended_id=False))
    return got


def _same_frames(sent: list[can.Message], got: list[can.Message]) -> None:
    """Every frame, in order, unchanged; the timing loosely (the VM is slow)."""
    result = compare_traces(sent, got, tolerance_s=10.0)
    assert result.equal, str(result)


def _hil(*argv: str, timeout: float = STEP_TIMEOUT_S) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil", *argv], capture_output=True, text=True,
                          timeout=timeout, env=dict(os.environ, PYTHONUNBUFFERED="1"))


def test_our_traces_play_with_canplayer_and_can_player(bus, candump, codec, vcan_channel,
                                                      tmp_path: Path):
    frames = _trace(codec, vcan_channel)
    log, blf = tmp_path / "drive.log", tmp_path / "drive.blf"
    write_trace(log, frames)
    write_trace(blf, frames)
    got = _between_markers(candump, bus, lambda: subprocess.run(
        ["canplayer", "-I", str(log)], check=True, capture_output=True, timeout=STEP_TIMEOUT_S))
    _same_frames(frames, got)
    got = _between_markers(candump, bus, lambda: subprocess.run(
        python_tool("can.player", "-i", "socketcan", "-c", vcan_channel, str(blf)),
        check=True, capture_output=True, timeout=STEP_TIMEOUT_S))
    _same_frames(frames, got)


def _record_with(cmd: list[str], ready: str, bus: can.BusABC, frames: list[can.Message],
                 stdout: Path | None = None) -> None:
    """Start a recorder, wait until it prints ``ready`` on stdout (candump into a file: a
    moment), send
    ``frames`` at their spacing, then stop it with SIGINT."""
    from hil.clock import MonotonicClock
    from hil.trace.player import play

    out = open(stdout, "w") if stdout else subprocess.PIPE  # noqa: SIM115
    proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT if not stdout else None,
                            text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        deadline = time.monotonic() + STEP_TIMEOUT_S
        if ready:
            assert proc.stdout is not None
            seen = ""
            while ready not in seen:
                assert time.monotonic() < deadline, f"{cmd[0]} never printed {ready!r}: {seen}"
                line = proc.stdout.readline()
                assert line or proc.poll() is None, f"{cmd} exited: {seen}"
                seen += line
        else:
            time.sleep(2.0)
        play(bus, frames, MonotonicClock())
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=STEP_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if stdout:
            out.close()  # type: ignore[union-attr]


def test_candump_and_can_logger_recordings_play_with_hil_replay(bus, candump, codec,
                                                               vcan_channel, tmp_path: Path):
    frames = _trace(codec, vcan_channel, seconds=1.0)
    # Recorded by can-utils: candump -L into a file.
    dumped = tmp_path / "candump.log"
    _record_with(["candump", "-L", vcan_channel], "", bus, frames, stdout=dumped)
    recorded = load_trace(dumped)
    _same_frames(frames, recorded)
    report = tmp_path / "replay.json"
    got = _between_markers(candump, bus, lambda: _check(_hil(
        "replay", str(dumped), "--iface", vcan_channel, "--quiet", "--json", str(report))))
    _same_frames(recorded, got)
    data = json.loads(report.read_text())
    assert data["sent"] == len(frames) and data["passes"] == 1
    print(f"hil replay of a candump recording in the VM: send lateness "
          f"p50 {data['send_lateness_s']['p50_s'] * 1e6:.0f} µs, "
          f"p99 {data['send_lateness_s']['p99_s'] * 1e6:.0f} µs")
    # Recorded by python-can's logger, as BLF.
    logged = tmp_path / "logger.blf"
    _record_with(python_tool("can.logger", "-i", "socketcan", "-c", vcan_channel,
                  "-f", str(logged)), "Connected to", bus, frames)
    recorded = load_trace(logged)
    _same_frames(frames, recorded)
    got = _between_markers(candump, bus, lambda: _check(_hil(
        "replay", str(logged), "--iface", vcan_channel, "--quiet", "--only", "ImuAccel")))
    _same_frames([m for m in recorded if m.arbitration_id == 0x0A0], got)


def test_hil_record_captures_what_canplayer_sends(bus, codec, vcan_channel, tmp_path: Path):
    frames = _trace(codec, vcan_channel)
    log = tmp_path / "drive.log"
    write_trace(log, frames)
    out, tally = tmp_path / "bench.blf", tmp_path / "bench.json"
    proc = subprocess.Popen([sys.executable, "-m", "hil", "record", "--iface", vcan_channel,
                             "--out", str(out), "--quiet", "--json", str(tally)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()  # printed once the bus is open
        assert "hil record: socketcan" in line, line + proc.stderr.read()
        subprocess.run(["canplayer", "-I", str(log)], check=True, capture_output=True,
                       timeout=STEP_TIMEOUT_S)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        stdout, _ = proc.communicate(timeout=STEP_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    assert "(stopped by signal)" in stdout
    _same_frames(frames, load_trace(out))
    data = json.loads(tally.read_text())
    assert data["frames"] == len(frames) and data["rejects"] == {}
    assert data["by_message"] == {"ImuAccel": 150, "ImuRate": 150, "WheelSpeeds": 30}


def test_replay_timing_against_kernel_timestamps(codec, vcan_channel):
    """The player's arrival error on vcan0, as candump's kernel timestamps see it; in the VM
    the figure is the emulation's (printed for the record), what is asserted is that every
    frame arrived in order and on a schedule that does not drift."""
    from hil.trace.timing import measure_replay

    frames = _trace(codec, vcan_channel, seconds=3.0)
    result = measure_replay(frames, "socketcan", vcan_channel, spin_s=200e-6)
    a = result["arrival"]
    print(f"replay on {vcan_channel} in the VM ({len(frames)} frames, 250 frames/s): arrival "
          f"error p50 {a['p50_abs_s'] * 1e6:.0f} µs, p99 {a['p99_abs_s'] * 1e6:.0f} µs, "
          f"max {a['max_abs_s'] * 1e6:.0f} µs, drift {a['drift_s'] * 1e6:.0f} µs")
    assert result["received"] == len(frames)
    # No cumulative drift: the end of the trace is as late as its start, within the
    # emulation's own stalls (a drifting schedule would be off by seconds here).
    assert abs(a["drift_s"]) < 0.1


def _check(done: subprocess.CompletedProcess[str]) -> None:
    assert done.returncode == 0, done.stderr[-2000:]
