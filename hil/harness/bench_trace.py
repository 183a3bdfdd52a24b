"""``hil bench trace`` and ``hil bench offline``: scoring a drive offline, as fast and as lean
as it runs.

* offline: a simulated drive (Track B, 60 km/h, 5500 kg; PVS 9's 915 s by default) scored
  end to end as ``hil eval`` scores a condition (the bundled card through
  :func:`hil.model.evaluate.models_from_cards`: its ONNX graph in batches), simulation timed
  apart; ``backend="torch"`` runs the PyTorch weights instead.
* trace: a bench recording of the same length (a synthetic PVS-layout drive's sensor frames,
  the daemon run over them in lockstep on a :class:`ReplayBus`, everything it sent merged
  in), then ``hil eval --trace`` of it as a child process: its wall time and its own peak
  resident memory (``wait4``), the figures docs/traces.md quotes.
"""

from __future__ import annotations

import heapq
import os
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import can

from hil.child import hil_argv, hil_env


def make_bench_recording(path: str | Path, drive_s: float, seed: int = 9) -> dict[str, Any]:
    """Write a recording of ``drive_s`` of a PVS-layout drive with the daemon's output."""
    from hil.canbus.codec import Codec
    from hil.canbus.contract import load_contract
    from hil.canbus.drive_frames import sensor_frames
    from hil.canbus.factory import kernel_filters
    from hil.canbus.replay import ReplayBus
    from hil.clock import ManualClock
    from hil.pvs.layout import write_pvs_folder
    from hil.pvs.loader import load_pvs
    from hil.trace.formats import write_trace
    from service.config import DaemonConfig
    from service.daemon import INPUT_MESSAGES, Daemon, open_runner

    t0 = time.perf_counter()
    contract = load_contract()
    codec = Codec(contract)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "PVS 9"
        write_pvs_folder(folder, duration_s=drive_s, seed=seed)
        record = load_pvs(folder)
    start_s = float(record.meta.get("start_unix_s", 0.0))
    sensors = [_plain(m) for m in sensor_frames(record, codec, start_s=start_s)]
    del record
    clock = ManualClock(sensors[0].timestamp - 0.005)
    bus = ReplayBus(sensors, clock, can_filters=kernel_filters(contract, INPUT_MESSAGES))
    daemon = Daemon(DaemonConfig(interface="virtual", duration_s=drive_s + 0.1,
                                 status_every_s=0),
                    open_runner(DaemonConfig(interface="virtual")), open_bus=lambda: bus,
                    clock=clock, wall=clock.now, history=16)
    daemon.run()
    sent = [_plain(m) for m in bus.sent]
    frames = write_trace(path, heapq.merge(sensors, sent, key=lambda m: m.timestamp))
    return {"path": str(path), "drive_s": drive_s, "frames": frames,
            "daemon_frames": len(sent), "make_s": time.perf_counter() - t0}


def _plain(msg: can.Message) -> can.Message:
    """A copy as a recorder stores it (ReplayBus's channel text has spaces)."""
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, data=bytes(msg.data), dlc=msg.dlc,
                       is_error_frame=msg.is_error_frame)


def bench_trace(drive_s: float = 915.0, trace_file: str | Path | None = None
                ) -> dict[str, Any]:
    """``hil eval --trace`` of a ``drive_s`` bench recording (made first, or ``trace_file``
    where it exists already; made there where it does not): wall, peak RSS, × real time."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(trace_file) if trace_file else Path(tmp) / "bench.blf"
        made = make_bench_recording(path, drive_s) if not path.is_file() else None
        argv = hil_argv("eval", "--trace", str(path), "--jobs", "1", "--fresh",
                        "--results-dir", str(Path(tmp) / "cases"))
        out_path, err_path = Path(tmp) / "out.txt", Path(tmp) / "err.txt"
        with open(out_path, "w") as out_fh, open(err_path, "w") as err_fh:
            t0 = time.perf_counter()
            proc = subprocess.Popen(argv, env=hil_env(), stdout=out_fh, stderr=err_fh)
            _, status, usage = os.wait4(proc.pid, 0)  # its own rusage, not all children's
            wall_s = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        out, err = out_path.read_text(), err_path.read_text()
        if proc.returncode != 0:
            raise RuntimeError(f"hil eval --trace failed: {err.strip()[-300:]}")
        peak_bytes = usage.ru_maxrss * 1024  # kB on Linux
    scored = next((line for line in out.splitlines() if "frames read" in line), "")
    return {"drive_s": drive_s, "recording": made, "eval_s": wall_s,
            "times_real_time": drive_s / wall_s, "peak_rss_bytes": peak_bytes,
            "first_line": scored}


def bench_offline(drive_s: float = 915.0, backend: str = "onnxruntime",
                  progress: Any = None) -> dict[str, Any]:
    """A simulated drive of ``drive_s`` scored offline end to end, as ``hil eval`` does a
    condition: the truth's CWT, the causal power map, the model on every 10 ms cycle's
    window, the baselines; block by block. Simulation timed apart."""
    from hil.model.bundled import default_model_card
    from hil.model.evaluate import evaluate_drive, models_from_cards
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    t0 = time.perf_counter()
    record = simulate(load_scenario("track_b").with_overrides(
        speed_kmh=60.0, total_mass_kg=5500.0, duration_s=drive_s))
    sim_s = time.perf_counter() - t0
    if progress:
        progress(f"simulated {drive_s:g} s in {sim_s:.1f} s")
    models, _ = models_from_cards((("pigcnn", str(default_model_card())),), backend=backend)
    t0 = time.perf_counter()
    pred = evaluate_drive(record, dict(models), stride=5)
    eval_s = time.perf_counter() - t0
    windows = len(pred.rows)
    return {"drive_s": drive_s, "backend": backend, "threads": os.cpu_count(),
            "simulate_s": sim_s, "evaluate_s": eval_s, "windows": windows,
            "windows_per_s": windows / eval_s, "times_real_time": drive_s / eval_s}


def format_offline(r: dict[str, Any]) -> str:
    return (f"offline: a {r['drive_s']:g} s drive ({r['windows']} windows, {r['backend']}) "
            f"scored in {r['evaluate_s']:.1f} s: {r['times_real_time']:.1f}x real time, "
            f"{r['windows_per_s']:.0f} windows/s (simulation {r['simulate_s']:.1f} s, not "
            "counted)")


def format_trace(r: dict[str, Any]) -> str:
    peak = r["peak_rss_bytes"]
    made = r["recording"]
    return (f"trace: hil eval --trace of a {r['drive_s']:g} s bench recording"
            + (f" ({made['frames']} frames, made in {made['make_s']:.0f} s)" if made else "")
            + f": {r['eval_s']:.1f} s wall, {r['times_real_time']:.1f}x real time, peak "
            + (f"{peak / 2**20:.0f} MiB" if peak else "unknown") + " resident")
