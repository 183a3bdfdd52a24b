"""``hil ecu --iface vcan0``: the damper ECU on a real SocketCAN, against can-utils (canplayer
replays recorded sensor and predictor traffic into it, candump records what it sends, cantools
decodes it straight from the DBC); and the three-process closed loop (``hil run``, ``hil ecu``
and ``hil loop --realtime --nodes plant``) on one vcan0.

Under the VM's software emulation every process needs a minute or two to start and the
Python nodes miss many of their deadlines (counted, not failures). What is asserted is what
SocketCAN and separate processes add, with timing tolerances that hold there; the exact
timing of the mode logic is tested on the host (tests/test_sim_ecu_node.py).
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from dbc import DEFAULT_DBC_PATH
from tests.vcan.peers import parse_candump_l

pytestmark = pytest.mark.vcan

DB = cantools.database.load_file(str(DEFAULT_DBC_PATH))
CMD, STATUS = DB.get_message_by_name("DamperCmd"), DB.get_message_by_name("DamperStatus")
CURRENTS = ("DamperCurrentFL_A", "DamperCurrentFR_A", "DamperCurrentRL_A", "DamperCurrentRR_A")
IMU_ACCEL, IMU_RATE, TRAVEL = 0x0A0, 0x0A1, 0x0C0
PRED_STATUS = 0x203
PASSIVE, SKYHOOK, PREVIEW, FAILSAFE = 0, 1, 2, 3  # DamperStatus.DamperMode
#: As in tests/test_sim_ecu_node.py: heave 0-3 Hz at 0 dB, the feed-forward's half-way point,
#: 1.0 A on every corner.
LOUD = np.array([[0.0, -30.0, -40.0, -50.0], [-40.0] * 4, [-40.0] * 4])

START_TIMEOUT_S = 400.0  # interpreter, numpy, cantools (and onnxruntime) imports under TCG
STEP_TIMEOUT_S = 180.0
CYCLE_S = 0.005  # the ECU's control cycle
PREDICTION_TIMEOUT_S = 0.050  # ModeConfig.prediction_timeout_s
PREVIEW_RECOVERY_S = 0.5  # ModeConfig.preview_recovery_s
IMU_TIMEOUT_S = 0.020  # ModeConfig.imu_timeout_s
#: Real-time slack for a decision the ECU makes on its own clock, seen on candump's kernel
#: timestamps: the ECU's receive and send paths, its scheduling among candump and canplayer
#: on the VM's two emulated CPUs, and a late cycle (it skips missed deadlines).
SLACK_S = 0.030

TRACE_S, PREDICTIONS_UNTIL_S = 4.0, 2.5
ECU_DURATION_S = 12.0  # from its first cycle: start-up detection and canplayer's own, + 4 s
#: What the ECU sends, and the predictor's PredStatus (from canplayer) as the reference for
#: its timing. A filtered candump keeps up and drops none of them.
ECU_FILTERS = "090:7FF,220:7FF,203:7FF"


class _Capture:
    """``candump -L`` writing straight to a file: no reader in this process to fall behind,
    so a busy bus is recorded whole."""

    def __init__(self, channel: str, path: Path, filters: str = "") -> None:
        self.path = path
        self._fh = path.open("w")
        spec = f"{channel},{filters}" if filters else channel
        self.proc = subprocess.Popen(["candump", "-L", spec], stdout=self._fh)

    def frames(self, frame_id: int | None = None) -> list[tuple[float, int, bytes]]:
        """What it wrote so far (whole lines only) as (timestamp, id, data)."""
        lines = self.path.read_text(errors="replace").split("\n")[:-1]
        out = [(ts, fid, data) for ts, _, fid, data in map(parse_candump_l, lines)]
        return [f for f in out if frame_id is None or f[1] == frame_id]

    def count(self, frame_id: int) -> int:
        return self.path.read_text(errors="replace").count(f" {frame_id:03X}#")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()  # candump flushes its output on SIGTERM
            self.proc.wait(timeout=30)
        self._fh.close()


class _Node:
    """``python -m hil ...`` as a subprocess; stdout and stderr go to files."""

    def __init__(self, name: str, args: list[str], tmp: Path) -> None:
        self.name = name
        self.err_path, self.out_path = tmp / f"{name}.stderr", tmp / f"{name}.stdout"
        self._err, self._out = self.err_path.open("w"), self.out_path.open("w")
        self.proc = subprocess.Popen([sys.executable, "-m", "hil", *args], stdout=self._out,
                                     stderr=self._err,
                                     env=dict(os.environ, PYTHONUNBUFFERED="1"))

    def tail(self) -> str:
        text = self.err_path.read_text(errors="replace") + self.out_path.read_text(
            errors="replace")
        return f"--- {self.name}:\n" + "\n".join(text.splitlines()[-30:])

    def wait_until(self, what: str, cond: Callable[[], bool], timeout_s: float) -> float:
        t0 = time.monotonic()
        while not cond():
            if self.proc.poll() is not None:
                raise AssertionError(f"{self.name} exited ({self.proc.returncode}) while "
                                     f"waiting for {what}\n{self.tail()}")
            if time.monotonic() - t0 > timeout_s:
                raise AssertionError(f"no {what} within {timeout_s:.0f} s\n{self.tail()}")
            time.sleep(0.2)
        return time.monotonic() - t0

    def wait(self, timeout_s: float) -> int:
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{self.name} still running after {timeout_s:.0f} s\n"
                                 f"{self.tail()}") from None

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=60)
        self._err.close()
        self._out.close()


def _write_trace(path: Path, channel: str) -> int:
    """4 s of the ECU's inputs (tests/ecu_traffic.py) as a candump log, timestamps from the
    frames: sensors, travel and the predictor's frames with LOUD energies until 2.5 s."""
    from tests.ecu_traffic import traffic

    frames = traffic(TRACE_S, energy_db=LOUD, motion=True,
                     predictions_until_s=PREDICTIONS_UNTIL_S)
    with can.io.CanutilsLogWriter(path, channel=channel) as log:
        for msg in frames:
            log.on_message_received(msg)
    return len(frames)


def _decoded(frames: list[tuple[float, int, bytes]]) -> list[tuple[float, int, dict]]:
    """DamperCmd and DamperStatus decoded by cantools (raw mode numbers), in bus order."""
    out = []
    for ts, fid, data in frames:
        if fid == CMD.frame_id:
            out.append((ts, fid, CMD.decode(data)))
        elif fid == STATUS.frame_id:
            out.append((ts, fid, STATUS.decode(data, decode_choices=False)))
    return out


def _currents(signals: dict) -> np.ndarray:
    return np.array([signals[s] for s in CURRENTS])


def _counter_steps(frames: list[tuple[float, int, bytes]]) -> set[int]:
    return {((b[2][1] - a[2][1]) & 0x0F) for a, b in itertools.pairwise(frames)}


def test_ecu_on_vcan0_replayed_by_canplayer_previews_then_falls_back(vcan_channel, tmp_path):
    t_start = time.monotonic()
    timings: dict[str, float] = {}
    capture = _Capture(vcan_channel, tmp_path / "capture.log", ECU_FILTERS)
    json_path = tmp_path / "ecu.json"
    ecu = _Node("hil ecu", ["ecu", "--iface", vcan_channel, "--duration",
                            f"{ECU_DURATION_S:g}s", "--json", str(json_path), "--quiet"],
                tmp_path)
    try:
        trace = tmp_path / "ecu_inputs.log"
        t0 = time.monotonic()
        n_frames = _write_trace(trace, vcan_channel)  # while the ECU imports
        timings["write_trace"] = time.monotonic() - t0
        # Up: its start line, and candump sees it cycle (DamperCmd, fail-safe: no inputs yet).
        timings["ecu_up"] = ecu.wait_until(
            "DamperCmd (090#) from hil ecu",
            lambda: "hil ecu: socketcan " in ecu.err_path.read_text()
            and capture.count(CMD.frame_id) >= 20, START_TIMEOUT_S)
        t0 = time.monotonic()
        played = subprocess.run(["canplayer", "-I", str(trace)], capture_output=True,
                                text=True, timeout=STEP_TIMEOUT_S)
        timings["canplayer"] = time.monotonic() - t0
        assert played.returncode == 0, played.stderr
        rc = ecu.wait(ECU_DURATION_S + STEP_TIMEOUT_S)
        timings["ecu_rest"] = time.monotonic() - t0 - timings["canplayer"]
        assert rc == 0, ecu.tail()
        time.sleep(1.0)  # candump writes the last frames
    finally:
        ecu.close()
        capture.stop()
        print("\ntest_ecu_vcan: timings (s): "
              + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()))

    frames = capture.frames()
    events = _decoded(frames)
    cmds = [(ts, d) for ts, fid, d in events if fid == CMD.frame_id]
    status = [(i, ts, d) for i, (ts, fid, d) in enumerate(events) if fid == STATUS.frame_id]
    preds = [ts for ts, fid, _ in frames if fid == PRED_STATUS]
    cmd_frames = [f for f in frames if f[1] == CMD.frame_id]
    report = json.loads(json_path.read_text())
    summary = ecu.out_path.read_text()
    assert preds and status, (len(preds), len(status))
    t_first_pred, t_last_pred = preds[0], preds[-1]

    # What the bus shows, measured first (printed before any assertion on it).
    window = [ts for ts, _ in cmds if t_first_pred <= ts <= t_last_pred]
    cmd_rate = len(window) / (t_last_pred - t_first_pred)
    gaps = np.diff(window)
    i_preview, t_preview, _ = next((s for s in status if s[2]["DamperMode"] == PREVIEW),
                                   (0, np.nan, {}))
    i_exit, t_exit, exit_status = next(
        (s for s in status if i_preview and s[0] > i_preview and s[2]["DamperMode"] != PREVIEW),
        (0, np.nan, {}))
    t_failsafe = next((ts for i, ts, d in status if i_exit and i > i_exit
                       and d["DamperMode"] == FAILSAFE), np.nan)
    entry_s, stale_s = t_preview - t_first_pred, t_exit - t_last_pred
    # The IMU stops 1.5 s after the last prediction; fail-safe 20 ms (+ a cycle) after that.
    end_s = t_failsafe - t_last_pred - (TRACE_S - PREDICTIONS_UNTIL_S)
    in_preview = [d for _, fid, d in events[max(0, i_preview - 1):max(0, i_exit - 1)]
                  if fid == CMD.frame_id]
    min_preview_a = min((_currents(d).min() for d in in_preview), default=np.nan)
    tr = report["transitions"]
    modes = report["mode_cycles"]
    print(f"test_ecu_vcan: {n_frames} frames replayed; {time.monotonic() - t_start:.1f} s; "
          f"DamperCmd {cmd_rate:.1f}/s (median gap {np.median(gaps) * 1e3:.2f} ms, max "
          f"{gaps.max() * 1e3:.1f} ms); preview {entry_s * 1e3:.1f} ms after the first "
          f"prediction, skyhook {stale_s * 1e3:.1f} ms after the last, fail-safe "
          f"{end_s * 1e3:.1f} ms after the IMU's end; min preview current "
          f"{min_preview_a:.3f} A over {len(in_preview)} commands; candump DamperCmd "
          f"{len(cmd_frames)}, DamperStatus {len(status)}, PredStatus {len(preds)}; ECU "
          f"cycles {report['cycles']}, missed {report['missed_deadlines']}, sent "
          f"{report['frames_sent']}, modes {modes}, input faults {report['input_faults']}, "
          f"transitions {[(t['time_s'], t['from'], t['to'], t['faults']) for t in tr]}")

    # Every cycle's DamperCmd reached candump (alive counter +1 each), as the ECU counts them.
    assert _counter_steps(cmd_frames) == {1}
    assert len(cmd_frames) == report["frames_sent"]["DamperCmd"] == report["cycles"] + 1
    assert len(status) == report["frames_sent"]["DamperStatus"]
    assert report["input_faults"] == {}, report["input_faults"]
    assert "input faults: none" in summary

    # The replay as the bus saw it: PredStatus every 10 ms for 2.5 s.
    assert len(preds) == round(PREDICTIONS_UNTIL_S / 0.010), len(preds)
    assert 2.45 < t_last_pred - t_first_pred < 2.6

    # DamperCmd at 200/s while the predictions come (the ECU skips a missed deadline, so
    # fewer where the VM is slow, never more).
    assert 0.5 / CYCLE_S <= cmd_rate <= 1.02 / CYCLE_S, cmd_rate
    assert np.median(gaps) == pytest.approx(CYCLE_S, abs=0.001), np.median(gaps)

    # Preview (DamperMode 2) some 0.5 s after the predictions start, in the cycle that has
    # seen 0.5 s of healthy predictions.
    assert i_preview, "no DamperStatus with DamperMode 2 (preview)"
    assert PREVIEW_RECOVERY_S - 2 * CYCLE_S <= entry_s <= (
        PREVIEW_RECOVERY_S + CYCLE_S + SLACK_S), entry_s
    # Back to skyhook (1), FaultPredStale, within the 50 ms timeout + a cycle of the last one.
    assert i_exit, "preview never ended"
    assert exit_status["DamperMode"] == SKYHOOK and exit_status["FaultPredStale"] == 1, \
        exit_status
    assert PREDICTION_TIMEOUT_S <= stale_s <= PREDICTION_TIMEOUT_S + CYCLE_S + SLACK_S, stale_s
    # Every command of the preview cycles -- from the one sent with the first preview status
    # to the last before the fallback's -- has the 1.0 A feed-forward on every corner.
    assert events[i_preview - 1][1] == CMD.frame_id and events[i_exit - 1][1] == CMD.frame_id
    assert len(in_preview) >= 0.5 * (t_exit - t_preview) / CYCLE_S
    assert min_preview_a >= 0.998, min_preview_a
    assert all(d["DamperMode"] == PREVIEW and d["FaultPredStale"] == 0
               for i, _, d in status if i_preview <= i < i_exit)
    # Skyhook from the fallback's own cycle on: 0 A where a damper cannot push.
    skyhook = [d for ts, fid, d in events[i_exit - 1:]
               if fid == CMD.frame_id and ts < t_exit + 0.3]
    assert min(_currents(d).min() for d in skyhook) < 0.01

    # The replay ends (IMU at 4.0 s): fail-safe after the IMU timeout; the final frames
    # command the fail-safe current with DamperMode 3.
    assert IMU_TIMEOUT_S - CYCLE_S <= end_s <= IMU_TIMEOUT_S + CYCLE_S + SLACK_S, end_s
    assert status[-1][2]["DamperMode"] == FAILSAFE and events[-1][1] == STATUS.frame_id
    np.testing.assert_allclose(_currents(cmds[-1][1]), 1.0, atol=0.002)

    # The ECU's own account: the same transitions, at the same spacing as on the bus.
    path = [(t["from"], t["to"]) for t in tr]
    assert path == [("skyhook", "failsafe"), ("failsafe", "skyhook"), ("skyhook", "preview"),
                    ("preview", "skyhook"), ("skyhook", "failsafe")], path
    assert "FaultImuLost" in tr[0]["faults"] and tr[1]["faults"] == []
    assert tr[3]["faults"] == ["FaultPredStale"] and "FaultImuLost" in tr[4]["faults"]
    assert tr[3]["time_s"] - tr[2]["time_s"] == pytest.approx(t_exit - t_preview, abs=SLACK_S)
    assert tr[4]["time_s"] - tr[3]["time_s"] == pytest.approx(t_failsafe - t_exit, abs=SLACK_S)
    assert modes["PREVIEW"] >= len(in_preview) - 1 and modes["SKYHOOK"] > 0, modes
    assert report["predictions_valid"] >= 0.9 * len(preds), report["predictions_valid"]


# ---------------------------------------------------------------- the closed loop
LOOP_TRACK_S, LEAD_S, BUS_LEAD_S = 6.0, 3.0, 2.0  # PlantNode: frames from 2 s before 0
PLANT_CYCLES = round((LOOP_TRACK_S + LEAD_S) / 0.001)
#: Generous: the daemon and ECU are stopped with SIGINT once the loop is done; --duration
#: only keeps a stray one from running on.
NODE_DURATION_S = 1800.0
LOOP_TIMEOUT_S = 900.0


def test_three_processes_close_the_loop_on_vcan0(vcan_channel, tmp_path):
    t_start = time.monotonic()
    timings: dict[str, float] = {}
    capture = _Capture(vcan_channel, tmp_path / "loop.log")
    common = ["--iface", vcan_channel, "--quiet", "--duration", f"{NODE_DURATION_S:g}s"]
    daemon = _Node("hil run", ["run", *common, "--json", str(tmp_path / "daemon.json")],
                   tmp_path)
    ecu = _Node("hil ecu", ["ecu", *common, "--json", str(tmp_path / "ecu.json")], tmp_path)
    out_dir = tmp_path / "loop"
    loop: subprocess.CompletedProcess[str] | None = None
    try:
        timings["ecu_up"] = ecu.wait_until(
            "DamperCmd from hil ecu", lambda: capture.count(CMD.frame_id) >= 20,
            START_TIMEOUT_S)
        timings["daemon_up"] = daemon.wait_until(
            "PredStatus from hil run", lambda: capture.count(PRED_STATUS) >= 10,
            START_TIMEOUT_S) + timings["ecu_up"]
        t0 = time.monotonic()
        loop = subprocess.run(
            [sys.executable, "-m", "hil", "loop", "track_b", "--realtime", "--iface",
             vcan_channel, "--nodes", "plant", "--controllers", "preview", "--speeds", "60",
             "--loads", "5500", "--lags", "25", "--duration", f"{LOOP_TRACK_S:g}s", "--out",
             str(out_dir)],
            capture_output=True, text=True, timeout=LOOP_TIMEOUT_S,
            env=dict(os.environ, PYTHONUNBUFFERED="1"))
        timings["loop"] = time.monotonic() - t0
        assert loop.returncode == 0, loop.stdout + loop.stderr
        assert daemon.proc.poll() is None and ecu.proc.poll() is None, \
            daemon.tail() + ecu.tail()
        t0 = time.monotonic()
        for node in (daemon, ecu):
            node.proc.send_signal(signal.SIGINT)
        for node in (daemon, ecu):
            assert node.wait(STEP_TIMEOUT_S) == 0, node.tail()
        timings["stop"] = time.monotonic() - t0
        time.sleep(1.0)
    finally:
        daemon.close()
        ecu.close()
        capture.stop()
        print("\ntest_ecu_vcan loop: timings (s): "
              + ", ".join(f"{k} {v:.1f}" for k, v in timings.items())
              + (f"\nhil loop:\n{loop.stdout}{loop.stderr[-2000:]}" if loop else ""))

    result = json.loads((out_dir / "realtime.json").read_text())
    assert result["plant_cycles"] == PLANT_CYCLES, result["plant_cycles"]
    assert result["ecu"] is None and result["daemon"] is None  # they ran elsewhere
    d_report = json.loads((tmp_path / "daemon.json").read_text())
    e_report = json.loads((tmp_path / "ecu.json").read_text())

    frames = capture.frames()
    by_id: dict[int, list[float]] = {}
    for ts, fid, _ in frames:
        by_id.setdefault(fid, []).append(ts)
    # The plant's frames: every one of its 8 s on the bus (2 s of lead-in, the 6 s track).
    bus_s = LOOP_TRACK_S + BUS_LEAD_S
    imu, rate, travel = by_id.get(IMU_ACCEL, []), by_id.get(IMU_RATE, []), by_id.get(TRAVEL, [])
    assert len(imu) == len(rate) == round(bus_s / 0.002), (len(imu), len(rate))
    assert len(travel) == round(bus_s / 0.005), len(travel)
    for fid in (IMU_ACCEL, IMU_RATE, TRAVEL):
        assert _counter_steps([f for f in frames if f[1] == fid]) == {1}, hex(fid)
    plant_wall_s = imu[-1] - imu[0]
    imu_hz, travel_hz = (len(imu) - 1) / plant_wall_s, (len(travel) - 1) / (
        travel[-1] - travel[0])
    # ~500 Hz and ~200 Hz where the plant keeps real time; where it falls behind it catches
    # up (it never skips simulated time), so the rate on the bus only drops.
    assert imu_hz <= 500 * 1.02 and travel_hz <= 200 * 1.02, (imu_hz, travel_hz)

    # The predictor's status while the plant drove, after the lead-in (the 1000th IMU frame).
    t_track0 = imu[round(BUS_LEAD_S / 0.002)]
    pred = [(ts, DB.decode_message(PRED_STATUS, data)) for ts, fid, data in frames
            if fid == PRED_STATUS and t_track0 <= ts <= imu[-1]]
    valid_share = np.mean([p["PredValid"] == 1 for _, p in pred]) if pred else 0.0
    # The ECU's commands while the plant drove.
    cmds = [ts for ts in by_id.get(CMD.frame_id, []) if imu[0] <= ts <= imu[-1]]
    cmd_hz = len(cmds) / plant_wall_s

    print(f"test_ecu_vcan loop: in {time.monotonic() - t_start:.1f} s; plant wall "
          f"{plant_wall_s:.2f} s for {bus_s:g} s on the bus (late cycles "
          f"{result['plant_late_cycles']}), ImuAccel {imu_hz:.1f} Hz, SuspensionTravel "
          f"{travel_hz:.1f} Hz, DamperCmd {cmd_hz:.1f} Hz, PredStatus after the lead-in "
          f"{len(pred)} ({valid_share:.0%} valid); daemon cycles {d_report['cycles']}, valid "
          f"{d_report['valid_cycles']}, missed {d_report.get('missed_deadlines')}; ECU cycles "
          f"{e_report['cycles']}, missed {e_report['missed_deadlines']}, modes "
          f"{e_report['mode_cycles']}, transitions {len(e_report['transitions'])}")

    assert pred, "no PredStatus from hil run while the plant drove"
    assert valid_share >= 0.5, valid_share
    assert len(cmds) > 0 and cmd_hz >= 0.5 / CYCLE_S * min(1.0, (bus_s / plant_wall_s)), cmd_hz
    assert e_report["mode_cycles"].get("PREVIEW", 0) > 0, e_report["mode_cycles"]
    assert d_report["valid_cycles"] > 0, d_report
