"""``hil ecu --iface vcan0``: the damper ECU on a real SocketCAN, against can-utils (canplayer
replays recorded sensor and predictor traffic into it, candump records what it sends, cantools
decodes it straight from the DBC); and the three-process closed loop (``hil run``, ``hil ecu``
and ``hil loop --realtime --nodes plant``) on one vcan0.

Where the machine keeps up (a host with CAN) everything runs in real time and the ECU's
timing is asserted as specified: DamperCmd every 5 ms, skyhook 50 ms + a cycle after the last
prediction. Under the VM's software emulation (scripts/vcan_vm.py) Python runs some 30-40x
slower: the ECU needs about 2 ms per received frame there, against the 1,550 frames/s of its
inputs, and the closed loop's plant (1 ms cycles) runs some 50x slower than real time. So
there, measured by :func:`time_scale`:

* the ECU test replays the same frames S times slower (timestamps x S) into an ECU whose
  cycle and timeouts are S times longer (``--config``), and asserts the same timing in that
  scaled time;
* the closed loop runs at the plant's own pace with generous input timeouts for the daemon
  and the ECU, and asserts that the loop closes (valid predictions reach the ECU, which
  previews), not the rates, which are only printed. That takes 8-13 minutes in the VM, beside
  the 11 of tests/vcan/test_demo_vcan.py (the same three kinds of node, as ``hil demo`` runs
  them, asserted on candump's counts), so scripts/vcan_vm.py leaves it out
  (marker ``vcan_slow``) unless asked (``HIL_VCAN_LOOP=1 scripts/vcan_vm.py --timeout
  3600``); on a host with its own SocketCAN it always runs.
"""

from __future__ import annotations

import functools
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
import warnings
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
IMU_ACCEL, IMU_RATE, TRAVEL, PRED_STATUS = 0x0A0, 0x0A1, 0x0C0, 0x203
SKYHOOK, PREVIEW, FAILSAFE = 1, 2, 3  # DamperStatus.DamperMode
#: As in tests/test_sim_ecu_node.py: heave 0-3 Hz at 0 dB, the feed-forward's half-way point:
#: with the floor law at 2 A full level, 1.0 A on every corner.
LOUD = np.array([[0.0, -30.0, -40.0, -50.0], [-40.0] * 4, [-40.0] * 4])
PREVIEW_CONTROL = {"preview_law": '"floor"', "preview_current_a": "2.0",
                   "skyhook_ns_per_m": "5000.0", "groundhook_share": "0.0",
                   "stop_guard_m": "0.0"}  # pure skyhook, as there

START_TIMEOUT_S = 400.0  # interpreter, numpy, cantools (and onnxruntime) imports under TCG
STEP_TIMEOUT_S = 180.0
# The ECU's defaults (sim_ecu.modes.ModeConfig, EcuConfig.cycle_ms), in real time.
CYCLE_S, PREDICTION_TIMEOUT_S, PREVIEW_RECOVERY_S = 0.005, 0.050, 0.5
IMU_TIMEOUT_S, TRAVEL_TIMEOUT_S, WHEEL_TIMEOUT_S = 0.020, 0.020, 0.050
#: Slack for a decision the ECU makes on its own clock, as seen on candump's kernel
#: timestamps: its receive and send paths, its scheduling next to candump and canplayer, and
#: a late cycle (it skips a missed deadline): 6 cycles (x the time scale).
SLACK_S = 0.030

TRACE_S, PREDICTIONS_UNTIL_S = 4.0, 2.5
#: What the ECU sends, and the replay's PredStatus, ImuAccel and SuspensionTravel as the
#: references for its timing. A candump writing to a file keeps up and drops none of them.
ECU_FILTERS = "090:7FF,220:7FF,203:7FF,0A0:7FF,0C0:7FF"
#: The ECU's share of one CPU, at most, for its inputs at the scaled rate.
TARGET_LOAD = 0.3


@functools.cache
def time_scale() -> int:
    """How many times slower than recorded this machine must replay the ECU's inputs: 1
    where it runs the ECU's receive path and cycles (measured here, in-process, on 0.5 s of
    the same traffic) in under TARGET_LOAD of a CPU; under the VM's emulation some 10.
    ``HIL_VCAN_TIME_SCALE`` overrides it."""
    if os.environ.get("HIL_VCAN_TIME_SCALE"):
        return max(1, int(os.environ["HIL_VCAN_TIME_SCALE"]))
    from hil.canbus.replay import ReplayBus
    from hil.clock import ManualClock
    from sim_ecu.config import EcuConfig
    from sim_ecu.node import EcuNode
    from tests.ecu_traffic import CODEC, traffic

    seconds = 0.5
    frames = traffic(seconds, energy_db=LOUD, motion=True)
    clock = ManualClock(0.0)
    bus = ReplayBus(frames, clock)
    cfg = EcuConfig(interface="virtual", status_every_s=0.0, duration_s=seconds)
    node = EcuNode(cfg, open_bus=lambda: bus, clock=clock, contract=CODEC.contract,
                   wall=clock.now)
    t0 = time.process_time()
    node.run()
    load = (time.process_time() - t0) / seconds
    scale = max(1, math.ceil(load / TARGET_LOAD))
    print(f"\ntest_ecu_vcan: the ECU's load at full rate {load:.2f} CPU -> time scale {scale}")
    return scale


def _ecu_config(path: Path, scale: float, control: dict[str, str] | None = None,
                **modes: float) -> Path:
    """An [ecu] TOML: the cycle and the mode logic's timeouts x ``scale`` (or as given), and
    ``control`` keys (default: the preview floor of tests/test_sim_ecu_node.py)."""
    control = PREVIEW_CONTROL if control is None else control
    times = {"prediction_timeout_s": PREDICTION_TIMEOUT_S, "preview_recovery_s":
             PREVIEW_RECOVERY_S, "imu_timeout_s": IMU_TIMEOUT_S, "wheel_timeout_s":
             WHEEL_TIMEOUT_S, "travel_timeout_s": TRAVEL_TIMEOUT_S}
    times = {k: v * scale for k, v in times.items()} | modes
    path.write_text(f"[ecu]\ncycle_ms = {CYCLE_S * 1e3 * scale:g}\n\n[ecu.modes]\n"
                    + "".join(f"{k} = {v:g}\n" for k, v in times.items())
                    + "\n[ecu.control]\n"
                    + "".join(f"{k} = {v}\n" for k, v in control.items()))
    return path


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


def _write_trace(path: Path, channel: str, scale: float) -> int:
    """4 s of the ECU's inputs (tests/ecu_traffic.py) as a candump log, timestamps from the
    frames (x ``scale``): sensors, travel, and the predictor's frames with LOUD energies
    until 2.5 s."""
    from tests.ecu_traffic import traffic

    frames = traffic(TRACE_S, energy_db=LOUD, motion=True,
                     predictions_until_s=PREDICTIONS_UNTIL_S)
    with can.io.CanutilsLogWriter(path, channel=channel) as log:
        for msg in frames:
            msg.timestamp *= scale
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
    """Steps of the alive counter (bits 8..11) between consecutive frames."""
    return {((b[2][1] - a[2][1]) & 0x0F) for a, b in itertools.pairwise(frames)}


def test_ecu_on_vcan0_replayed_by_canplayer_previews_then_falls_back(vcan_channel, tmp_path):
    t_start = time.monotonic()
    scale = time_scale()
    timings: dict[str, float] = {}
    capture = _Capture(vcan_channel, tmp_path / "capture.log", ECU_FILTERS)
    json_path = tmp_path / "ecu.json"
    # Its whole run from its first cycle: start-up detection, canplayer's start, the replay.
    duration_s = TRACE_S * scale + 8.0
    ecu = _Node("hil ecu", ["ecu", "--iface", vcan_channel, "--config",
                            str(_ecu_config(tmp_path / "ecu.toml", scale)),
                            "--duration", f"{duration_s:g}s", "--json", str(json_path),
                            "--quiet"], tmp_path)
    try:
        trace = tmp_path / "ecu_inputs.log"
        t0 = time.monotonic()
        n_frames = _write_trace(trace, vcan_channel, scale)  # while the ECU imports
        timings["write_trace"] = time.monotonic() - t0
        # Up: its start line, and candump sees it cycle (fail-safe: no inputs yet).
        timings["ecu_up"] = ecu.wait_until(
            "DamperCmd (090#) from hil ecu",
            lambda: "hil ecu: socketcan " in ecu.err_path.read_text()
            and capture.count(CMD.frame_id) >= 20, START_TIMEOUT_S)
        t0 = time.monotonic()
        played = subprocess.run(["canplayer", "-I", str(trace)], capture_output=True,
                                text=True, timeout=STEP_TIMEOUT_S + TRACE_S * scale)
        timings["canplayer"] = time.monotonic() - t0
        assert played.returncode == 0, played.stderr
        t0 = time.monotonic()
        rc = ecu.wait(duration_s + STEP_TIMEOUT_S)
        timings["ecu_rest"] = time.monotonic() - t0
        assert rc == 0, ecu.tail()
        time.sleep(1.0)  # candump writes the last frames
    finally:
        ecu.close()
        capture.stop()
        print("\ntest_ecu_vcan: timings (s): "
              + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()))

    _check_ecu_run(capture.frames(), json.loads(json_path.read_text()),
                   ecu.out_path.read_text(), scale, f"{n_frames} frames replayed, "
                   f"{time.monotonic() - t_start:.1f} s", duration_s)


def _check_ecu_run(frames: list[tuple[float, int, bytes]], report: dict, summary: str,
                   scale: int, note: str, run_s: float) -> None:
    """What candump recorded of the ECU's run, against the replay and the ECU's summary."""
    cycle_s, slack_s = CYCLE_S * scale, SLACK_S * scale
    events = _decoded(frames)
    cmds = [(ts, d) for ts, fid, d in events if fid == CMD.frame_id]
    status = [(i, ts, d) for i, (ts, fid, d) in enumerate(events) if fid == STATUS.frame_id]
    preds = [ts for ts, fid, _ in frames if fid == PRED_STATUS]
    imu = [ts for ts, fid, _ in frames if fid == IMU_ACCEL]
    travel = [ts for ts, fid, _ in frames if fid == TRAVEL]
    cmd_frames = [f for f in frames if f[1] == CMD.frame_id]
    assert preds and imu and travel and status, (len(preds), len(imu), len(travel),
                                                 len(status))
    t_first_pred, t_last_pred = preds[0], preds[-1]

    # What the bus shows, measured first (and printed before any assertion on it).
    window = [ts for ts, _ in cmds if t_first_pred <= ts <= t_last_pred]
    cmd_rate = len(window) / (t_last_pred - t_first_pred)
    gaps = np.diff(window)
    i_preview, t_preview, _ = next((s for s in status if s[2]["DamperMode"] == PREVIEW),
                                   (0, math.nan, {}))
    i_exit, t_exit, exit_status = next(
        (s for s in status if i_preview and s[0] > i_preview and s[2]["DamperMode"] != PREVIEW),
        (0, math.nan, {}))
    t_failsafe = next((ts for i, ts, d in status if i_exit and i > i_exit
                       and d["DamperMode"] == FAILSAFE), math.nan)
    # At the end the travel sensors go silent first (their last frame 2.5 ms before the
    # IMU's, the same 20 ms timeout): fail-safe on FaultActuator.
    entry_s, stale_s, end_s = t_preview - t_first_pred, t_exit - t_last_pred, \
        t_failsafe - travel[-1]
    in_preview = [d for _, fid, d in events[max(0, i_preview - 1):max(0, i_exit - 1)]
                  if fid == CMD.frame_id]
    min_preview_a = min((_currents(d).min() for d in in_preview), default=math.nan)
    tr = report["transitions"]
    modes = report["mode_cycles"]
    print(f"test_ecu_vcan: time scale {scale}, {note}; DamperCmd {cmd_rate:.1f}/s (median gap "
          f"{np.median(gaps) * 1e3:.1f} ms, max {gaps.max() * 1e3:.1f} ms); preview "
          f"{entry_s * 1e3:.1f} ms after the first prediction, skyhook {stale_s * 1e3:.1f} ms "
          f"after the last, fail-safe {end_s * 1e3:.1f} ms after the last travel frame; min "
          f"preview current {min_preview_a:.3f} A over {len(in_preview)} commands; candump "
          f"DamperCmd {len(cmd_frames)}, DamperStatus {len(status)}, PredStatus {len(preds)}, "
          f"ImuAccel {len(imu)}, SuspensionTravel {len(travel)}; ECU cycles "
          f"{report['cycles']}, missed {report['missed_deadlines']}, sent "
          f"{report['frames_sent']}, modes {modes}, input faults {report['input_faults']}, "
          f"transitions "
          f"{[(t['time_s'], t['from'], t['to'], t['faults']) for t in tr]}")

    # Every cycle's DamperCmd reached candump (alive counter +1 each), as the ECU counts them.
    assert _counter_steps(cmd_frames) == {1}
    assert len(cmd_frames) == report["frames_sent"]["DamperCmd"] == report["cycles"] + 1
    assert len(status) == report["frames_sent"]["DamperStatus"]
    assert report["input_faults"] == {}, report["input_faults"]
    assert "input faults: none" in summary

    # The replay as the bus saw it: PredStatus every 10 ms for 2.5 s, the IMU and the travel
    # sensors for 4 s.
    assert len(preds) == round(PREDICTIONS_UNTIL_S / 0.010), len(preds)
    assert len(imu) == round(TRACE_S / 0.002) and len(travel) == round(TRACE_S / 0.005)
    assert 2.45 * scale < t_last_pred - t_first_pred < 2.6 * scale

    # DamperCmd every cycle it runs: 200/s in real time, never more than one per cycle. The
    # ECU skips a missed deadline and counts it, so every slot of its run is a cycle or a
    # counted miss. Under the VM's emulation it misses many, even at the scaled rate (53 %
    # sent at 11x in one run, 19 % at 6x in a CI run on a slower host): how many is the
    # emulator's speed, not the ECU's behaviour, and only a native run is held to a rate.
    assert cmd_rate <= 1.02 / cycle_s, cmd_rate
    slots = report["cycles"] + report["missed_deadlines"]
    assert 0.95 * run_s <= slots * cycle_s <= run_s + 2 * cycle_s, (slots, run_s)
    if scale == 1:
        assert cmd_rate >= 0.9 / cycle_s, cmd_rate
        assert np.median(gaps) == pytest.approx(cycle_s, rel=0.2), np.median(gaps)
    # A decision shows on the first cycle the ECU runs after it is due: one of its longest
    # gaps later at worst.
    slack_s += gaps.max()

    # Preview (DamperMode 2) some 0.5 s after the predictions start: in the cycle that has
    # seen 0.5 s of healthy predictions (the one before the first may have been faulty).
    assert i_preview, "no DamperStatus with DamperMode 2 (preview)"
    lo, hi = PREVIEW_RECOVERY_S * scale - 2 * cycle_s, PREVIEW_RECOVERY_S * scale + cycle_s
    assert lo <= entry_s <= hi + slack_s, entry_s
    # Back to skyhook (1), FaultPredStale, within the timeout + a cycle of the last one.
    assert i_exit, "preview never ended"
    assert exit_status["DamperMode"] == SKYHOOK and exit_status["FaultPredStale"] == 1, \
        exit_status
    timeout_s = PREDICTION_TIMEOUT_S * scale
    assert timeout_s <= stale_s <= timeout_s + cycle_s + slack_s, stale_s
    # Every command of the preview cycles -- from the one sent with the first preview status
    # to the last before the fallback's -- has the 1.0 A feed-forward on every corner.
    assert events[i_preview - 1][1] == CMD.frame_id and events[i_exit - 1][1] == CMD.frame_id
    assert len(in_preview) >= 0.8 * cmd_rate * (t_exit - t_preview), len(in_preview)
    assert min_preview_a >= 0.998, min_preview_a
    assert all(d["DamperMode"] == PREVIEW and d["FaultPredStale"] == 0
               for i, _, d in status if i_preview <= i < i_exit)
    # Skyhook from the fallback's own cycle on: 0 A where a damper cannot push.
    skyhook = [d for ts, fid, d in events[i_exit - 1:]
               if fid == CMD.frame_id and ts < t_exit + 0.3 * scale]
    assert min(_currents(d).min() for d in skyhook) < 0.01

    # The replay ends: fail-safe after the travel timeout; the final frames command the
    # fail-safe current with DamperMode 3.
    travel_timeout_s = TRAVEL_TIMEOUT_S * scale
    assert travel_timeout_s <= end_s <= travel_timeout_s + cycle_s + slack_s, end_s
    assert status[-1][2]["DamperMode"] == FAILSAFE and events[-1][1] == STATUS.frame_id
    np.testing.assert_allclose(_currents(cmds[-1][1]), 1.0, atol=0.002)

    # The ECU's own account: the same transitions, at the same spacing as on the bus.
    path = [(t["from"], t["to"]) for t in tr]
    assert path == [("skyhook", "failsafe"), ("failsafe", "skyhook"), ("skyhook", "preview"),
                    ("preview", "skyhook"), ("skyhook", "failsafe")], path
    assert "FaultImuLost" in tr[0]["faults"] and tr[1]["faults"] == []
    assert tr[3]["faults"] == ["FaultPredStale"]
    # The IMU and the travel streams end within one frame of each other and time out alike
    # (20 ms): under the emulation either may be the first the ECU sees expire (one loaded
    # run's fail-safe named FaultImuLost alone, at the right time).
    assert {"FaultActuator", "FaultImuLost"} & set(tr[4]["faults"]), tr[4]
    assert tr[3]["time_s"] - tr[2]["time_s"] == pytest.approx(t_exit - t_preview, abs=slack_s)
    assert tr[4]["time_s"] - tr[3]["time_s"] == pytest.approx(t_failsafe - t_exit, abs=slack_s)
    assert modes["PREVIEW"] >= len(in_preview) - 1 and modes["SKYHOOK"] > 0, modes
    assert report["predictions_valid"] >= 0.9 * len(preds), report["predictions_valid"]


# ---------------------------------------------------------------- the closed loop
LOOP_TRACK_S, LEAD_S, BUS_LEAD_S = 6.0, 3.0, 2.0  # PlantNode: frames from 2 s before 0
PLANT_CYCLES = round((LOOP_TRACK_S + LEAD_S) / 0.001)
#: Generous: the daemon and the ECU are stopped with SIGINT once the loop is done;
#: --duration only keeps a stray one from running on.
NODE_DURATION_S = 1800.0
LOOP_TIMEOUT_S = 1200.0
#: Where the plant cannot keep real time: input silences the daemon and the ECU accept
#: (the plant sends some 10 IMU frames/s under the VM, the daemon needs seconds for an
#: inference there), so that the loop closes at the plant's pace.
SLOW_DAEMON = ["--imu-gap-limit-ms", "3000", "--wheel-timeout-ms", "5000"]
SLOW_ECU_MODES = {"imu_timeout_s": 3.0, "travel_timeout_s": 3.0, "wheel_timeout_s": 5.0,
                  "prediction_timeout_s": 10.0, "preview_recovery_s": 0.5}


@pytest.mark.vcan_slow
def test_three_processes_close_the_loop_on_vcan0(vcan_channel, tmp_path):
    t_start = time.monotonic()
    slow = time_scale() > 1
    timings: dict[str, float] = {}
    capture = _Capture(vcan_channel, tmp_path / "loop.log")
    common = ["--iface", vcan_channel, "--quiet", "--duration", f"{NODE_DURATION_S:g}s"]
    ecu_extra = ["--config", str(_ecu_config(tmp_path / "ecu.toml", 1.0, {}, **SLOW_ECU_MODES))
                 ] if slow else []
    daemon = _Node("hil run", ["run", *common, *(SLOW_DAEMON if slow else []), "--json",
                               str(tmp_path / "daemon.json")], tmp_path)
    ecu = _Node("hil ecu", ["ecu", *common, *ecu_extra, "--json", str(tmp_path / "ecu.json")],
                tmp_path)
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
    d_report = json.loads((tmp_path / "daemon.json").read_text())
    e_report = json.loads((tmp_path / "ecu.json").read_text())
    frames = capture.frames()
    by_id: dict[int, list[float]] = {}
    for ts, fid, _ in frames:
        by_id.setdefault(fid, []).append(ts)
    imu, rate, travel = by_id.get(IMU_ACCEL, []), by_id.get(IMU_RATE, []), by_id.get(TRAVEL, [])
    assert len(imu) > 1000 and len(travel) > 1, (len(imu), len(travel))
    bus_s = LOOP_TRACK_S + BUS_LEAD_S  # the plant's time on the bus: 2 s of lead-in, the track
    plant_wall_s = imu[-1] - imu[0]
    imu_hz = (len(imu) - 1) / plant_wall_s
    rate_hz = (len(rate) - 1) / (rate[-1] - rate[0])
    travel_hz = (len(travel) - 1) / (travel[-1] - travel[0])
    # The predictor's status while the plant drove the track (from the 1000th IMU frame).
    t_track0 = imu[round(BUS_LEAD_S / 0.002)]
    pred = [DB.decode_message(PRED_STATUS, data) for ts, fid, data in frames
            if fid == PRED_STATUS and t_track0 <= ts <= imu[-1]]
    valid_share = float(np.mean([p["PredValid"] == 1 for p in pred])) if pred else 0.0
    cmd_hz = sum(imu[0] <= ts <= imu[-1] for ts in by_id.get(CMD.frame_id, [])) / plant_wall_s
    real_time = plant_wall_s <= 1.1 * bus_s
    print(f"test_ecu_vcan loop: {'slow' if slow else 'real-time'} settings, "
          f"{time.monotonic() - t_start:.1f} s; the plant's {bus_s:g} s on the bus took "
          f"{plant_wall_s:.1f} s (late cycles {result['plant_late_cycles']}); ImuAccel "
          f"{imu_hz:.1f} Hz, ImuRate {rate_hz:.1f} Hz, SuspensionTravel {travel_hz:.1f} Hz, "
          f"DamperCmd {cmd_hz:.1f} Hz; PredStatus on the track {len(pred)}, "
          f"{valid_share:.0%} valid; daemon cycles {d_report['cycles']}, valid "
          f"{d_report['valid_cycles']}, missed {d_report['missed_deadlines']}, reasons "
          f"{d_report['cycles_with_reason']}; ECU cycles {e_report['cycles']}, missed "
          f"{e_report['missed_deadlines']}, modes {e_report['mode_cycles']}, transitions "
          f"{len(e_report['transitions'])}, input faults {e_report['input_faults']}")

    # The plant's run: 6 s of track after its 3 s lead-in, at 1 ms.
    assert result["plant_cycles"] == PLANT_CYCLES, result["plant_cycles"]
    assert result["ecu"] is None and result["daemon"] is None  # they ran elsewhere
    # Every frame it sent in its 8 s on the bus crossed the kernel (alive counters +1).
    assert len(imu) == len(rate) == round(bus_s / 0.002), (len(imu), len(rate))
    assert len(travel) == round(bus_s / 0.005), len(travel)
    for fid in (IMU_ACCEL, IMU_RATE, TRAVEL):
        assert _counter_steps([f for f in frames if f[1] == fid]) == {1}, hex(fid)
    # The plant never skips simulated time (it catches up), so its rates never exceed.
    assert max(imu_hz, rate_hz) <= 500 * 1.02 and travel_hz <= 200 * 1.02
    if real_time:  # ~500 Hz and ~200 Hz, DamperCmd from the ECU every 5 ms
        assert min(imu_hz, rate_hz) >= 500 / 1.1 and travel_hz >= 200 / 1.1
        assert cmd_hz >= 150, cmd_hz
    else:
        warnings.warn(f"the plant took {plant_wall_s:.0f} s for its {bus_s:g} s on the bus: "
                      "the loop's rates were not checked", stacklevel=1)

    # The loop closes: the predictor's PredValid = 1 for most of the track, and the ECU
    # previews on those predictions.
    assert by_id.get(CMD.frame_id), "no DamperCmd from hil ecu"
    assert pred, "no PredStatus from hil run while the plant drove"
    assert valid_share >= 0.5, valid_share
    assert d_report["valid_cycles"] > 0, d_report["valid_cycles"]
    assert e_report["mode_cycles"].get("PREVIEW", 0) > 0, e_report["mode_cycles"]
    assert e_report["predictions_valid"] > 0
