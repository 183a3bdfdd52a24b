"""The README's replay workflow end to end, in real time on python-can's virtual bus: a
PVS-layout folder becomes a trace (``hil convert pvs``), the trace is replayed into the
running daemon, everything on the bus is recorded, and ``hil eval --trace`` scores the
recording: the daemon's predictions are there, valid, and equal its offline model's."""

from __future__ import annotations

import json
import threading

import pytest

from hil.canbus.codec import Codec
from hil.canbus.contract import load_contract
from hil.canbus.factory import make_bus
from hil.clock import MonotonicClock
from hil.pvs.layout import write_pvs_folder
from hil.trace.evaluate import DAEMON_LABEL
from hil.trace.formats import load_trace, open_writer, read_trace
from hil.trace.player import Player
from hil.trace.recorder import Recorder
from service.config import DaemonConfig
from service.daemon import Daemon, open_runner
from tests.cli_run import run_cli
from tests.onnx_models import bundled_window_s
from tests.waiting import wait_until

#: Against the wall clock (threads, processes, real sleeps): scripts/beside_busy_loop.sh
#: runs these beside a busy loop.
pytestmark = pytest.mark.realtime

DRIVE_S = 9.0  # the target needs 2.45 s at both ends, the model its window of history
#: The drive's span with a valid target: the 0.5 s ahead and the CWT's reach at both ends.
TARGET_SPAN_S = 3.6
TOLERANT_LIMITS = {"imu_gap_limit_ms": 250.0, "wheel_timeout_ms": 250.0}


@pytest.mark.slow
def test_pvs_folder_to_trace_to_daemon_to_recording_to_eval(capsys, tmp_path):
    folder = write_pvs_folder(tmp_path / "PVS 9", duration_s=DRIVE_S, seed=9)
    trace = tmp_path / "pvs9.blf"
    rc, _, err = run_cli(capsys, "convert", "pvs", str(folder), "--out", str(trace))
    assert rc == 0, err

    channel = "trace-workflow"
    codec = Codec(load_contract())
    # Silence limits well above the in-process player's stalls on a loaded machine (a CI
    # run saw several past 20 ms, each a StaleInput restart): this workflow is not about
    # staleness (tests/test_service_faults.py is).
    daemon = Daemon(DaemonConfig(interface="virtual", channel=channel, status_every_s=0,
                                 **TOLERANT_LIMITS), open_runner(DaemonConfig()))
    stop_daemon, stop_recorder = threading.Event(), threading.Event()
    recording = tmp_path / "bench.blf"
    record_bus = make_bus("virtual", channel)
    with open_writer(recording) as writer:
        recorder = Recorder(record_bus, writer, codec, MonotonicClock())
        threads = [threading.Thread(target=daemon.run, args=(stop_daemon,)),
                   threading.Thread(target=recorder.run, args=(stop_recorder,))]
        for t in threads:
            t.start()
        try:
            assert daemon.started.wait(60)
            sensors = make_bus("virtual", channel)
            report = Player(sensors, lambda: read_trace(trace), MonotonicClock()).run()
            sensors.shutdown()
            # The last frames are in flight: let the daemon store them, and a cycle send
            # its prediction, before it stops (a loaded CI run stopped it 2 frames early).
            wait_until(lambda: daemon.store.stored["ImuAccel"] >= round(DRIVE_S * 500),
                       timeout_s=5.0)
            cycles = daemon.predictor.counters.cycles
            wait_until(lambda: daemon.predictor.counters.cycles > cycles, timeout_s=5.0)
        finally:
            stop_daemon.set()
            threads[0].join(30)
            stop_recorder.set()
            threads[1].join(30)
            record_bus.shutdown()
    sent = len(load_trace(trace))
    assert report.total_sent == sent and not report.skipped
    assert daemon.store.stored["ImuAccel"] == round(DRIVE_S * 500)

    frames = load_trace(recording)
    assert sum(m.arbitration_id in (0x0A0, 0x0A1, 0x0B0) for m in frames) == sent
    assert sum(m.arbitration_id == 0x203 for m in frames) == daemon.predictor.counters.cycles + 1

    out = tmp_path / "eval.json"
    rc, stdout, err = run_cli(capsys, "eval", "--trace", str(recording), "--json", str(out),
                                 "--results-dir", str(tmp_path / "cases"))
    assert rc == 0, err
    rep = json.loads(out.read_text())["bench.blf"]
    info = rep["recording"]
    # Valid from about one window in, to the end; the scored rows need 0.5 s of future. In
    # real time on a loaded CPU the player can fall silent past the 20 ms limit: the daemon
    # then flags StaleInput and restarts its window (twice in one run beside two busy
    # loops). That costs a window per restart, and nothing else may invalidate a cycle.
    c = daemon.predictor.counters
    assert info["valid_cycles"] == c.valid_cycles
    assert not c.faults and set(c.reasons) <= {"ReasonWarmingUp", "ReasonStaleInput",
                                               "ReasonSaturated"}, c
    window_s = bundled_window_s()
    assert info["valid_cycles"] >= (DRIVE_S - window_s * (1 + c.window_restarts) - 0.3) / 0.010 \
        - daemon.keeper.missed_total - c.reasons["ReasonStaleInput"], c
    # Every sample rebuilt, except where the recorder stalled 28 ms or more before one: the
    # eval reads that as 16 lost samples, a gap of 16 (docs/traces.md, known limits; seen in
    # a CI run).
    extra = info["imu_samples"] - round(DRIVE_S * 500)
    assert extra >= 0 and extra % 16 == 0, info["imu_samples"]
    assert [g[1] for g in info["gaps"]] == [16] * (extra // 16), info["gaps"]
    # Every valid cycle scored or counted out; the scored span is the one with a valid
    # target (359 rows in an undisturbed run), less a window per restart.
    assert info["scored_rows"] + sum(info["dropped"].values()) == info["valid_cycles"], info
    assert info["dropped"]["near_a_gap"] == 0 or info["gaps"], info
    assert info["scored_rows"] >= max(20, (TARGET_SPAN_S - window_s * c.window_restarts - 0.1)
                                      / 0.010 - daemon.keeper.missed_total
                                      - c.reasons["ReasonStaleInput"]), (info["dropped"], c)
    agreement = next(iter(info["agreement"].values()))
    # Each cycle is scored at the sample its PredStatus.InputCounter names (in real time a
    # frame stamped before the status may have arrived while the cycle computed): the
    # recording equals the offline model to the bus resolution (0.05 dB steps).
    assert agreement["max_abs_db"] < 0.05, agreement
    assert agreement["min_pearson_r"] > 0.999 and agreement["model_version_matches"]
    assert DAEMON_LABEL in stdout
