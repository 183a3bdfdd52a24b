"""How well a replay keeps the trace's timing, seen from a receiver on the same bus.

The error of frame i is ``(t_rx,i - t_rx,0) - (t_trace,i - t_trace,0) / speed``: its arrival
(the kernel's receive time on SocketCAN, read by candump; the send time on python-can's
``virtual`` bus, which stamps each frame in ``send``) against the trace, both from the first
frame. A replay that drifts shows it as a growing error (``drift_s``: the mean error of the
last 1 % of the frames minus that of the first 1 %).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import can
import numpy as np

from hil.canbus.factory import make_bus
from hil.clock import MonotonicClock
from hil.trace.player import Player, ReplayWindow


def arrival_errors(trace: Sequence[can.Message], received: Sequence[can.Message],
                   speed: float = 1.0) -> np.ndarray:
    """Per frame, seconds; ``received`` must be ``trace`` in order (checked by id and data)."""
    if len(received) != len(trace):
        raise ValueError(f"received {len(received)} frames of {len(trace)}")
    for k, (a, b) in enumerate(zip(trace, received, strict=True)):
        if a.arbitration_id != b.arbitration_id or bytes(a.data) != bytes(b.data):
            raise ValueError(f"frame {k + 1} arrived out of order or changed")
    t_trace = np.array([m.timestamp for m in trace], dtype=np.float64)
    t_rx = np.array([m.timestamp for m in received], dtype=np.float64)
    return (t_rx - t_rx[0]) - (t_trace - t_trace[0]) / speed


def error_summary(errors_s: np.ndarray) -> dict[str, float]:
    a = np.abs(errors_s)
    edge = max(1, len(errors_s) // 100)
    return {"frames": len(errors_s),
            "p50_abs_s": float(np.median(a)), "p99_abs_s": float(np.percentile(a, 99)),
            "max_abs_s": float(a.max()), "mean_s": float(errors_s.mean()),
            "over_1ms": int((a > 1e-3).sum()),
            "drift_s": float(errors_s[-edge:].mean() - errors_s[:edge].mean())}


def measure_replay(frames: Sequence[can.Message], interface: str, channel: str, *,
                   speed: float = 1.0, spin_s: float) -> dict[str, Any]:
    """Replay ``frames`` from this process onto ``channel`` and take each frame's arrival
    time from a receiver that does not compete with the player for the interpreter: on the
    ``virtual`` bus, its queue read after the replay (it stamps frames as they are sent); on
    SocketCAN, can-utils' ``candump`` in its own process (kernel receive timestamps). The
    errors as :func:`error_summary`, and the player's own send lateness."""
    if interface == "socketcan":
        received, report, wall_s = _replay_into_candump(frames, channel, speed, spin_s)
    else:
        rx = make_bus(interface, channel)
        tx = make_bus(interface, channel, send_only=True)
        try:
            start = time.perf_counter()
            report = _play(tx, frames, speed, spin_s)
            wall_s = time.perf_counter() - start
            received = []
            while (msg := rx.recv(timeout=0.5)) is not None:
                received.append(msg)
        finally:
            tx.shutdown()
            rx.shutdown()
    late = report.lateness.summary()
    return {"interface": interface, "channel": channel, "speed": speed,
            "spin_us": spin_s * 1e6, "sent": report.total_sent, "received": len(received),
            "wall_s": wall_s,
            "arrival": error_summary(arrival_errors(frames, received, speed)),
            "send_lateness": {k: late[k] for k in ("p50_s", "p99_s", "max_s")}}


def _play(bus: can.BusABC, frames: Sequence[can.Message], speed: float, spin_s: float):  # type: ignore[no-untyped-def]
    return Player(bus, lambda: frames, MonotonicClock(), ReplayWindow(speed=speed),
                  spin_s=spin_s).run()


def _replay_into_candump(frames: Sequence[can.Message], channel: str, speed: float,
                         spin_s: float):  # type: ignore[no-untyped-def]
    import shutil
    import subprocess
    import tempfile
    from pathlib import Path

    from hil.errors import HilError

    candump = shutil.which("candump")
    if candump is None:
        raise HilError("measuring a replay on SocketCAN needs can-utils' candump "
                       "(apt-get install can-utils)")
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "rx.log"
        with open(log, "w") as fh:
            proc = subprocess.Popen([candump, "-L", "-n", str(len(frames)), channel],
                                    stdout=fh, stderr=subprocess.PIPE)
            try:
                time.sleep(0.5)  # candump is listening before the first frame
                tx = make_bus("socketcan", channel)
                try:
                    start = time.perf_counter()
                    report = _play(tx, frames, speed, spin_s)
                    wall_s = time.perf_counter() - start
                finally:
                    tx.shutdown()
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        received = list(can.LogReader(str(log)))
    return received, report, wall_s


def bench_replay(duration_s: float, interface: str, channel: str, *, speed: float = 1.0,
                 spin_us: Sequence[float] = (0.0, 200.0)) -> dict[str, Any]:
    """``hil bench replay``: a simulated drive's sensor traffic (Track B at 60 km/h, IMU,
    wheel speeds and travel: 1,300 frames/s) replayed once per spin setting."""
    from hil.canbus.codec import Codec
    from hil.canbus.contract import load_contract
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario
    from hil.trace.convert import drive_frames

    record = simulate(load_scenario("track_b").with_overrides(
        speed_kmh=60.0, total_mass_kg=5500.0, duration_s=duration_s))
    frames = list(drive_frames(record, Codec(load_contract()), start_s=1_765_785_600.0))
    runs = [measure_replay(frames, interface, channel, speed=speed, spin_s=us * 1e-6)
            for us in spin_us]
    return {"bench": "replay", "duration_s": duration_s, "frames": len(frames),
            "frames_per_s": len(frames) / duration_s, "runs": runs}


def format_replay(result: dict[str, Any]) -> str:
    lines = [f"replay of {result['frames']} frames ({result['duration_s']:g} s of sensor "
             f"traffic, {result['frames_per_s']:.0f} frames/s); error against the trace's "
             "timestamps, µs",
             f"{'bus':<22} {'spin':>6} {'recv':>7} {'p50':>7} {'p99':>7} {'max':>8} "
             f"{'drift':>7}  {'send p50':>8} {'send p99':>8}"]
    for r in result["runs"]:
        a, s = r["arrival"], r["send_lateness"]
        lines.append(
            f"{r['interface'] + ' ' + r['channel']:<22} {r['spin_us']:>6.0f} "
            f"{r['received']:>7} {a['p50_abs_s'] * 1e6:>7.1f} {a['p99_abs_s'] * 1e6:>7.1f} "
            f"{a['max_abs_s'] * 1e6:>8.1f} {a['drift_s'] * 1e6:>7.1f}  "
            f"{s['p50_s'] * 1e6:>8.1f} {s['p99_s'] * 1e6:>8.1f}")
    return "\n".join(lines)
