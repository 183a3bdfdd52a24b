"""``hil run --iface vcan0``: the predictor daemon on a real SocketCAN, against can-utils
(canplayer replays a candump log into it, candump records what it sends) and the cantools
CLI, and through an interface down/up without a restart.

Under the VM's software emulation the daemon needs a minute or more to start (numpy,
ONNX Runtime and the model) and misses most 10 ms deadlines; its predictions may stay
invalid (warming up) the whole time. Counted, not a failure: what is tested here is what
SocketCAN adds.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import queue
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from hil.canbus import Codec, Decoded, Packer
from hil.canbus.bus_facts import ACCEL_SIGNALS, RATE_SIGNALS, WHEEL_SIGNALS
from tests.vcan.peers import Candump, parse_candump_l, python_tool

pytestmark = pytest.mark.vcan

START_TIMEOUT_S = 400.0  # interpreter, numpy and onnxruntime imports under TCG
STEP_TIMEOUT_S = 180.0  # one phase: a few of the daemon's (slow) cycles
# Shorter than the model's window (2.24 s): the daemon stays warming up and runs no
# inference, which takes seconds per call under the VM.
TRACE_S = 1.0
# What the daemon sends: PredHeave..PredStatus (0x200-0x203) and PredHeartbeat (0x3F0). A
# candump that prints only these keeps up with the replay and drops none of them.
DAEMON_FILTERS = "200:7FC,3F0:7FF"
STATUS_ID, HEARTBEAT_ID = 0x203, 0x3F0
STOPPING = 3  # PredHeartbeat.PredictorState


def _softnet_dropped() -> int:
    """Frames the kernel dropped at its per-CPU input backlog (net.core.netdev_max_backlog),
    all CPUs: /proc/net/softnet_stat's second column. vcan hands every frame it sends to
    that backlog, where a flood faster than it drains loses frames before any socket."""
    with open("/proc/net/softnet_stat", encoding="ascii") as fh:
        return sum(int(line.split()[1], 16) for line in fh if line.strip())


def _write_trace(path: Path, codec: Codec, seconds: float) -> int:
    """A drive's sensor traffic as a candump log (python-can's writer): IMU at 500 Hz, wheel
    speeds at 100 Hz, simple sines (no simulation: numpy is very slow under the VM)."""
    packer = Packer(codec)
    t0 = time.time()
    n = 0
    with can.io.CanutilsLogWriter(path, channel="vcan0") as log:
        for i in range(round(seconds * 500)):
            t = i / 500
            w = 2 * math.pi * t
            accel = (0.8 * math.sin(1.3 * w), 0.5 * math.sin(2.1 * w),
                     9.81 + 1.5 * math.sin(4.0 * w))
            rate = (3.0 * math.sin(0.9 * w), 2.0 * math.sin(1.7 * w), 1.0 * math.sin(0.4 * w))
            msgs = [packer.pack("ImuAccel", dict(zip(ACCEL_SIGNALS, accel, strict=True)),
                                timestamp=t0 + t).message,
                    packer.pack("ImuRate", dict(zip(RATE_SIGNALS, rate, strict=True)),
                                timestamp=t0 + t).message]
            if i % 5 == 0:
                speed = 16.7 + 0.2 * math.sin(0.5 * w)
                msgs.append(packer.pack("WheelSpeeds", dict.fromkeys(WHEEL_SIGNALS, speed),
                                        timestamp=t0 + t).message)
            for msg in msgs:
                log.on_message_received(msg)
            n += len(msgs)
    return n


class _Daemon:
    """``hil run`` (or another node, ``hil ecu``) as a subprocess; stderr goes to a file the
    test polls."""

    def __init__(self, channel: str, tmp: Path, command: str = "run") -> None:
        self.name = command
        self.json_path = tmp / f"{command}.json"
        self.err_path = tmp / f"{command}.stderr"
        self.out_path = tmp / f"{command}.stdout"
        self._err = self.err_path.open("w")
        self._out = self.out_path.open("w")
        # The daemon without its HTTP API: nothing here asks it, and FastAPI's import is
        # some 20 s of the emulated VM's start (the host tests cover the API).
        no_api = ["--no-api"] if command == "run" else []
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hil", command, "--iface", channel, "--duration", "900s",
             "--json", str(self.json_path), "--status-every", "2s", *no_api],
            stdout=self._out, stderr=self._err, env=dict(os.environ, PYTHONUNBUFFERED="1"))

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def tail(self) -> str:
        return "\n".join(self.stderr().splitlines()[-40:])

    def wait_until(self, what: str, cond: Callable[[], bool], timeout_s: float) -> float:
        t0 = time.monotonic()
        while not cond():
            if self.proc.poll() is not None:
                raise AssertionError(f"hil {self.name} exited ({self.proc.returncode}) while "
                                     f"waiting for {what}; stderr:\n{self.tail()}")
            if time.monotonic() - t0 > timeout_s:
                raise AssertionError(f"no {what} within {timeout_s:.0f} s; stderr:\n"
                                     f"{self.tail()}")
            time.sleep(0.2)
        return time.monotonic() - t0

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=60)
        self._err.close()
        self._out.close()


def _drain(dump: Candump, into: list[str]) -> list[str]:
    while True:
        try:
            into.append(dump.lines.get_nowait())
        except queue.Empty:
            return into


def _frames(lines: list[str], frame_id: int | None = None) -> list[tuple[float, int, bytes]]:
    frames = [(ts, fid, data) for ts, _, fid, data in map(parse_candump_l, lines)]
    return [f for f in frames if frame_id is None or f[1] == frame_id]


def _counter(data: bytes) -> int:
    return data[1] & 0x0F  # every E2E message: Counter at bits 8..11


def _check_cycles(lines: list[str], codec: Codec) -> list[int]:
    """Each PredStatus carries a valid CRC and the alive counter of the PredHeave, PredPitch
    and PredRoll right before it; consecutive PredStatus counters step by 1 (mod 16)."""
    frames = _frames(lines)
    counters = []
    for i, (_, fid, data) in enumerate(frames):
        if fid != STATUS_ID:
            continue
        decoded = codec.decode(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        assert isinstance(decoded, Decoded), decoded
        before = frames[max(0, i - 3):i]
        if len(before) == 3:  # a candump started mid-cycle lacks the first one's
            assert [f[1] for f in before] == [0x200, 0x201, 0x202], lines[i - 3:i + 1]
            assert {_counter(f[2]) for f in before} == {decoded.counter}, lines[i - 3:i + 1]
        counters.append(decoded.counter)
    steps = [(b - a) % 16 for a, b in itertools.pairwise(counters)]
    assert steps and set(steps) == {1}, counters
    stamps = [ts for ts, _, _ in frames]
    assert stamps == sorted(stamps)
    return counters


def _cantools_decode(lines: list[str], dbc: Path) -> list[dict[str, str]]:
    out = subprocess.run(
        python_tool("cantools", "decode", "--single-line", "--no-decode-choices",
                    str(dbc)),
        # A Python process's start under TCG, like the daemon's: its imports take minutes
        # on a loaded host.
        input="\n".join(lines) + "\n", capture_output=True, text=True,
        timeout=START_TIMEOUT_S, check=True,
    ).stdout.splitlines()
    assert len(out) == len(lines), out[-3:]
    decoded = []
    for line in out:
        assert ":: PredStatus(" in line, line
        body = line.split(":: PredStatus(", 1)[1].rstrip(")")
        decoded.append(dict(part.split(": ", 1) for part in body.split(", ")))
    return decoded


def _ip_link(channel: str, state: str) -> None:
    subprocess.run(["ip", "link", "set", channel, state], check=True, timeout=60)


def _counts(trace: Path) -> dict[str, int]:
    """Frames per message name in a candump log."""
    ids = {0x0A0: "ImuAccel", 0x0A1: "ImuRate", 0x0B0: "WheelSpeeds"}
    out: dict[str, int] = {}
    for line in trace.read_text().splitlines():
        name = ids[int(line.split()[2].split("#")[0], 16)]
        out[name] = out.get(name, 0) + 1
    return out


def test_run_daemon_replayed_by_canplayer_and_through_link_down_up(
        vcan_channel, contract, codec, tmp_path):
    """The daemon on vcan0: a drive replayed by canplayer while cangen floods the bus with
    unrelated frames (the kernel filters keep the flood out); then the interface down and
    up, with the damper ECU beside it: both warn, keep cycling and send again, without a
    restart."""
    t_start = time.monotonic()
    timings: dict[str, float] = {}
    dump = Candump(vcan_channel, DAEMON_FILTERS)
    daemon = _Daemon(vcan_channel, tmp_path)
    ecu = _Daemon(vcan_channel, tmp_path, "ecu")
    after: Candump | None = None
    flood: subprocess.Popen[bytes] | None = None
    try:
        # The trace is written while the daemon starts (it imports for a minute or more).
        trace = tmp_path / "drive.log"
        t0 = time.monotonic()
        n_frames = _write_trace(trace, codec, TRACE_S)
        timings["write_trace"] = time.monotonic() - t0
        assert trace.read_text().startswith("(")

        # 1. The daemon is up: candump sees its status frames, at least ten cycles of them.
        before: list[str] = []
        timings["daemon_up"] = daemon.wait_until(
            "PredStatus (203#) from hil run",
            lambda: len(_frames(_drain(dump, before), STATUS_ID)) >= 10, START_TIMEOUT_S)

        ecu.wait_until("the ECU's first status line", lambda: "hil ecu: t=" in ecu.stderr(),
                       START_TIMEOUT_S)

        # 2. canplayer replays the recorded drive into the interface (in real time) while
        # cangen floods it with frames of an unrelated id, back to back (-g 0).
        dropped_before = _softnet_dropped()
        flood = subprocess.Popen(["cangen", vcan_channel, "-g", "0", "-I", "7E0", "-L", "8",
                                  "-D", "r"], stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL)
        t0 = time.monotonic()
        played = subprocess.run(["canplayer", "-I", str(trace)], capture_output=True,
                                text=True, timeout=STEP_TIMEOUT_S)
        timings["canplayer"] = time.monotonic() - t0
        flood.send_signal(signal.SIGINT)
        flood.wait(timeout=60)
        backlog_dropped = _softnet_dropped() - dropped_before
        assert played.returncode == 0, played.stderr
        n_status = len(_frames(_drain(dump, before), STATUS_ID))
        daemon.wait_until("PredStatus after the replay",
                          lambda: len(_frames(_drain(dump, before), STATUS_ID)) >= n_status + 3,
                          STEP_TIMEOUT_S)

        # 3. Interface down: the daemon warns, keeps cycling, and reopens its bus (which
        # binds on a down interface): at least one more failed cycle after the warning.
        _ip_link(vcan_channel, "down")
        t0 = time.monotonic()
        daemon.wait_until("bus failure warning", lambda: "failed (" in daemon.stderr(),
                          STEP_TIMEOUT_S)

        def reopened_after_warning() -> bool:
            text = daemon.stderr()
            return f"bus {vcan_channel} reopened" in text[text.index("failed ("):]

        daemon.wait_until("a reopen while down", reopened_after_warning, STEP_TIMEOUT_S)
        ecu.wait_until("the ECU's bus failure warning", lambda: "failed (" in ecu.stderr(),
                       STEP_TIMEOUT_S)
        timings["down"] = time.monotonic() - t0
        dump.stop()  # candump itself exits when its interface goes down
        _drain(dump, before)

        # 4. Up again: the same daemon process sends again, with no restart.
        _ip_link(vcan_channel, "up")
        after = Candump(vcan_channel, DAEMON_FILTERS)
        t0 = time.monotonic()
        daemon.wait_until("'sending again'", lambda: "sending again after" in daemon.stderr(),
                          STEP_TIMEOUT_S)
        ecu.wait_until("the ECU's 'sending again'", lambda: "sending again after" in
                       ecu.stderr(), STEP_TIMEOUT_S)
        later: list[str] = []
        daemon.wait_until("PredStatus after the link came back",
                          lambda: len(_frames(_drain(after, later), STATUS_ID)) >= 3,
                          STEP_TIMEOUT_S)
        timings["recover"] = time.monotonic() - t0

        # 5. SIGINT: a clean stop, the final status and heartbeat (STOPPING), the JSON.
        t0 = time.monotonic()
        ecu.proc.send_signal(signal.SIGINT)
        daemon.proc.send_signal(signal.SIGINT)
        assert ecu.proc.wait(timeout=STEP_TIMEOUT_S) == 0, ecu.tail()
        rc = daemon.proc.wait(timeout=STEP_TIMEOUT_S)
        timings["stop"] = time.monotonic() - t0
        stderr = daemon.stderr()
        assert rc == 0, stderr[-3000:]

        def stopping_heartbeat() -> bool:
            for _, fid, data in _frames(_drain(after, later), HEARTBEAT_ID):
                hb = codec.decode(can.Message(arbitration_id=fid, data=data,
                                              is_extended_id=False))
                if isinstance(hb, Decoded) and hb.values["PredictorState"] == STOPPING:
                    return True
            return False

        deadline = time.monotonic() + 60
        while not stopping_heartbeat() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert stopping_heartbeat(), later[-5:]
    finally:
        if flood is not None and flood.poll() is None:
            flood.kill()
        daemon.close()
        ecu.close()
        # On the console under scripts/vcan_vm.py -- -s, and in a failure's captured output.
        print("\ntest_run_vcan: timings (s): "
              + ", ".join(f"{k} {v:.1f}" for k, v in timings.items())
              + f"; hil run stderr:\n{daemon.tail()}")
        for d in (dump, after):
            if d is not None:
                d.stop()
        _ip_link(vcan_channel, "up")  # for the tests after this one

    # What candump recorded from the daemon before the link went down.
    ids = {fid for _, fid, _ in _frames(before)}
    assert {0x200, 0x201, 0x202, STATUS_ID, HEARTBEAT_ID} <= ids, ids
    counters_before = _check_cycles(before, codec)
    counters_after = _check_cycles(later, codec)

    # The cantools CLI (a third party) reads candump's lines as PredStatus with its signals.
    sample_before = [line for line in before if " 203#" in line][:10]
    sample_after = [line for line in later if " 203#" in line][:3]
    decoded = _cantools_decode(sample_before + sample_after, contract.path)
    signals = {s.name for s in contract.cantools_message("PredStatus").signals}
    reasons = {s for s in signals if s.startswith("Reason")}
    assert "PredValid" in signals and len(reasons) >= 5
    for fields in decoded:
        assert signals <= fields.keys(), fields
        assert fields["PredValid"] in ("0", "1") and {fields[r] for r in reasons} <= {"0", "1"}
    assert [int(f["PredStatus_Counter"]) for f in decoded] == \
        counters_before[:len(sample_before)] + counters_after[:len(sample_after)]
    # Once the link is back the inputs are stale (the replay ended long ago); it says so.
    for fields in decoded[len(sample_before):]:
        assert fields["PredValid"] == "0" and fields["ReasonStaleInput"] == "1", fields

    # The daemon's report: none of the flood reached it (the kernel filters: no unknown id),
    # it stored the replayed frames, and counted the outage. Not asserted: that it stored
    # every one: one run stored 447 of each 500 IMU frames, two since stored all with 0
    # backlog drops (docs/faults.md), so the count is printed with the kernel's input-backlog
    # drops during the flood beside it (vcan has no bit rate: cangen -g 0 outruns any bus).
    report = json.loads(daemon.json_path.read_text())
    stored = report["frames_stored"]
    replayed = _counts(trace)
    print(f"test_run_vcan: stored {stored} of the replayed {replayed} during the flood; "
          f"the kernel's input backlog dropped {backlog_dropped} frames meanwhile; canplayer: "
          f"{played.stderr.strip()[-300:] or 'no complaint'}")
    assert set(stored) == set(replayed), stored
    assert all(0 < stored[k] <= replayed[k] for k in replayed), (stored, replayed)
    assert "unknown_id" not in report["receiver_rejects"], report["receiver_rejects"]
    # The ECU's: the outage counted, it sent again after it (a second period of commands).
    ecu_report = json.loads(ecu.json_path.read_text())
    assert ecu_report["bus"]["outages"] >= 1 and ecu_report["bus"]["reopens"] >= 1, ecu_report
    assert ecu_report["frames_sent"].get("DamperCmd", 0) > 0
    bus = report["bus"]
    assert bus["up"] is True and bus["outages"] >= 1 and bus["reopens"] >= 1, bus
    assert bus["errors"].get("send", 0) >= 1, bus
    sent = report["frames_sent"]
    assert sent["PredStatus"] >= len(counters_before) + len(counters_after), sent
    assert report["cycles"] > 0
    assert f"bus {vcan_channel}: " in stderr and "still cycling, reopening every 1 s" in stderr
    assert "sending again after" in stderr
    summary = daemon.out_path.read_text()
    assert "frames stored:" in summary and "outages" in summary

    print(f"test_run_vcan: {n_frames} frames replayed in {time.monotonic() - t_start:.1f} s"
          f"; cycles {report['cycles']}, missed {report['missed_deadlines']}, stored "
          f"{stored}, bus {bus}, PredStatus seen before/after {len(counters_before)}/"
          f"{len(counters_after)}")
