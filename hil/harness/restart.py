"""The daemon killed with SIGKILL mid-run and started again (``hil bench restart``).

A simulated drive's sensor traffic (Track A, 60 km/h, IMU, wheel speeds and travel) plays in
real time onto a host-local ``udp_multicast`` bus; ``hil ecu`` (preview) and ``hil run`` run
as processes on it, and a listener here times their frames. Once the predictions are valid
and the ECU is in preview, the daemon gets SIGKILL and a new ``hil run`` is started at once.

Measured: the new process's start-up (start to its first frame on the bus), from then to
its first valid prediction, the whole gap in valid predictions, and what the ECU did
meanwhile (when it left preview, to which mode, when it came back). The new process stores
IMU samples from the moment its bus opens, before its first cycle (its start-up's garbage
collector pass lies between the two), so its first frame to its first valid prediction is a
little less than one input window; its start to it is never less.
"""

from __future__ import annotations

import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from hil.canbus.bus_facts import (
    DAMPER_MODE_SIGNAL,
    DAMPER_STATUS_MESSAGE,
    PRED_STATUS_MESSAGE,
    PRED_VALID_SIGNAL,
)
from hil.canbus.codec import Codec, Decoded
from hil.canbus.contract import load_contract
from hil.canbus.factory import kernel_filters, make_bus
from hil.errors import HilError
from hil.faults.monitor import PREVIEW, mode_name
from hil.harness.processes import Node, multicast_group, write_ecu_config


@dataclass
class Watch(can.Listener):
    """PredStatus (valid or not) and DamperStatus (mode) as they arrive, monotonic time."""

    codec: Codec
    status: list[tuple[float, bool]] = field(default_factory=list)
    modes: list[tuple[float, int]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_message_received(self, msg: can.Message) -> None:
        d = self.codec.decode(msg)
        if not isinstance(d, Decoded):
            return
        now = time.monotonic()
        with self.lock:
            if d.name == PRED_STATUS_MESSAGE:
                self.status.append((now, d.values.get(PRED_VALID_SIGNAL) == 1))
            elif d.name == DAMPER_STATUS_MESSAGE:
                self.modes.append((now, int(d.values.get(DAMPER_MODE_SIGNAL, -1))))

    def first(self, what: str, after: float, want) -> float | None:  # type: ignore[no-untyped-def]
        with self.lock:
            items = list(self.status if what == "status" else self.modes)
        return next((t for t, v in items if t > after and want(v)), None)

    def wait(self, what: str, after: float, want, timeout_s: float) -> float:  # type: ignore[no-untyped-def]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            t = self.first(what, after, want)
            if t is not None:
                return t
            time.sleep(0.02)
        raise HilError(f"timed out after {timeout_s:g} s waiting for {what}")


def _steady_preview(watch: Watch, after: float, hold_s: float, timeout_s: float) -> None:
    """Until the ECU has been in preview for ``hold_s`` without a change (the state the
    kill is to interrupt)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with watch.lock:
            modes = [(t, m) for t, m in watch.modes if t > after]
        if modes and modes[-1][1] == PREVIEW:
            since = next(t for t, m in reversed(modes) if m != PREVIEW) if any(
                m != PREVIEW for _, m in modes) else modes[0][0]
            if time.monotonic() - since >= hold_s:
                return
        time.sleep(0.05)
    raise HilError(f"the ECU was not steadily in preview within {timeout_s:g} s")


def run_restart(*, drive_s: float = 40.0, out_dir: Path = Path("runs/restart"),
                start_timeout_s: float = 120.0) -> dict[str, Any]:
    from hil.clock import MonotonicClock
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario
    from hil.trace.convert import drive_frames
    from hil.trace.player import Player

    out_dir.mkdir(parents=True, exist_ok=True)
    contract = load_contract()
    codec = Codec(contract)
    scenario = load_scenario("track_a").with_overrides(speed_kmh=60.0, total_mass_kg=5500.0,
                                                       duration_s=drive_s)
    frames = list(drive_frames(simulate(scenario), codec, travel=True))
    channel = multicast_group()
    bus_args = ["--interface", "udp_multicast", "--iface", channel]
    ecu_toml = write_ecu_config(scenario, out_dir / "ecu.toml")
    watch = Watch(codec)
    rx = make_bus("udp_multicast", channel, can_filters=kernel_filters(
        contract, (PRED_STATUS_MESSAGE, DAMPER_STATUS_MESSAGE)))
    notifier = can.Notifier(rx, [watch], timeout=0.1)
    tx = make_bus("udp_multicast", channel, send_only=True)
    stop = threading.Event()
    run_args = ["run", *bus_args, "--no-api", "--status-every", "60"]
    ecu = Node("ecu", ["ecu", *bus_args, "--config", str(ecu_toml), "--mode", "preview"],
               out_dir / "ecu.log")
    daemon = Node("run", run_args, out_dir / "daemon-1.log")
    t_first_start = time.monotonic()
    player = threading.Thread(target=lambda: Player(tx, lambda: frames, MonotonicClock(),
                                                    spin_s=0.0).run(stop),
                              name="restart-traffic", daemon=True)
    again: Node | None = None
    try:
        first_frame = watch.wait("status", 0.0, lambda v: True, start_timeout_s)
        player.start()
        t_drive_end = time.monotonic() + drive_s
        t_valid = watch.wait("status", first_frame, lambda v: v, 30.0)
        _steady_preview(watch, t_valid, hold_s=1.0, timeout_s=30.0)
        t_kill = time.monotonic()
        daemon.proc.send_signal(signal.SIGKILL)
        daemon.proc.wait()
        t_restart = time.monotonic()
        again = Node("run", run_args, out_dir / "daemon-2.log")
        t_up = watch.wait("status", t_restart, lambda v: True, start_timeout_s)
        with watch.lock:
            up_valid = next(v for t, v in watch.status if t == t_up)
        t_back = watch.wait("status", t_up, lambda v: v, 30.0)
        t_left = watch.first("mode", t_kill, lambda m: m != PREVIEW)
        mode_left = next((m for t, m in watch.modes if t == t_left), None)
        # Preview again after its healthy half second; on a loaded machine a stalled input
        # may restart the new daemon's window first: give it the rest of the drive.
        t_preview = watch.wait("mode", t_back, lambda m: m == PREVIEW,
                               max(10.0, t_drive_end - time.monotonic()))
        with watch.lock:
            last_before = max((t for t, _ in watch.status if t <= t_kill), default=t_kill)
    finally:
        stop.set()
        for node in (again, daemon, ecu):
            if node is not None:
                node.stop()
        notifier.stop()
        rx.shutdown()
        tx.shutdown()
    return {
        "first_start_to_first_frame_s": first_frame - t_first_start,
        "startup_s": t_up - t_restart,
        "first_frame_to_valid_s": t_back - t_up,
        "start_to_valid_s": t_back - t_restart,
        "first_frame_valid": up_valid,
        "valid_gap_s": t_back - last_before,
        "ecu_left_preview_after_s": None if t_left is None else t_left - last_before,
        "ecu_mode_in_gap": mode_name(mode_left) if mode_left is not None else None,
        "ecu_preview_again_after_valid_s": t_preview - t_back,
        "kill_to_restart_s": t_restart - t_kill,
    }


def format_restart(r: dict[str, Any]) -> str:
    def ms(key: str) -> str:
        v = r.get(key)
        return "-" if v is None else f"{v * 1e3:.0f} ms"

    return "\n".join([
        f"start-up of hil run (start to its first frame): {ms('startup_s')} "
        f"(the first start: {ms('first_start_to_first_frame_s')})",
        f"first frame to first valid prediction: {ms('first_frame_to_valid_s')} "
        f"(start to it: {ms('start_to_valid_s')}; the first frame "
        f"{'valid' if r.get('first_frame_valid') else 'invalid'})",
        f"valid predictions gap (last frame of the killed process to the first valid one): "
        f"{ms('valid_gap_s')}",
        f"ECU: left preview {ms('ecu_left_preview_after_s')} after the last frame, for "
        f"{r.get('ecu_mode_in_gap') or '-'}; back in preview "
        f"{ms('ecu_preview_again_after_valid_s')} after the first valid prediction",
    ])
