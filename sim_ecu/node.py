"""``hil ecu``: the simulated MR-damper ECU as a node on the bus.

One thread owns the bus (:class:`~hil.canbus.link.BusLink`): it receives until each 5 ms
deadline, handing every frame to the :class:`~sim_ecu.inputs.EcuListener` (decode, E2E
check, store), then runs :meth:`EcuController.step` and sends DamperCmd, and DamperStatus
every 20 ms and in the cycle of any mode change, so a fallback shows on the bus in the
cycle that made it. Every transition is logged and counted. On stop it commands the
fail-safe current (the ECU is going away; an MR damper at 0 A is at its softest) and sends a
last status.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable

import can
import numpy as np

from hil.canbus.bus_facts import (
    DAMPER_STATUS_MESSAGE,
    FAULT_PREFIX,
    IMU_ACCEL_MESSAGE,
    INPUT_MESSAGES,
    TRAVEL_MESSAGE,
    DamperMode,
    FaultBit,
    check_contract,
)
from hil.canbus.codec import Codec
from hil.canbus.contract import BusContract, load_contract
from hil.canbus.factory import kernel_filters, make_bus
from hil.canbus.link import BusLink, run_cycles
from hil.canbus.receiver import FrameReceiver
from hil.clock import Clock, MonotonicClock
from hil.histogram import LatencyHistogram
from hil.node.inputs import InputStore
from hil.ratekeeper import RateKeeper
from hil.sim.params import load_vehicle
from hil.sim.sensors import imu_offset_from_cg_m
from sim_ecu.config import EcuConfig
from sim_ecu.control import StopClearance
from sim_ecu.controller import EcuController, EcuCycle
from sim_ecu.estimator import EstimatorConfig
from sim_ecu.frames import EcuEncoder
from sim_ecu.inputs import PREDICTOR_MESSAGES, EcuListener

log = logging.getLogger("hil.ecu")

RECEIVED_MESSAGES = (*INPUT_MESSAGES, *PREDICTOR_MESSAGES, TRAVEL_MESSAGE)


def read_messages(config: EcuConfig) -> tuple[str, ...] | None:
    """The messages the ECU's bus passes to it (its kernel filters); None: every frame."""
    return RECEIVED_MESSAGES if config.kernel_filters else None


def estimator_config(config: EcuConfig, imu_rate_hz: float) -> EstimatorConfig:
    params = load_vehicle(config.vehicle, total_mass_kg=config.total_mass_kg)
    offset = imu_offset_from_cg_m(params, config.imu_position_m)
    return EstimatorConfig(params.corner_x_m, params.corner_y_m,
                           tuple(float(v) for v in offset),  # type: ignore[arg-type]
                           sample_rate_hz=imu_rate_hz)


def stop_clearance(config: EcuConfig) -> StopClearance:
    """The loaded vehicle's travel to its stops (the stop guard's reference)."""
    params = load_vehicle(config.vehicle, total_mass_kg=config.total_mass_kg)
    return StopClearance(tuple(params.bump_stop_clearance_m),  # type: ignore[arg-type]
                         tuple(params.rebound_clearance_m))  # type: ignore[arg-type]


class EcuNode:
    def __init__(self, config: EcuConfig, *, open_bus: Callable[[], can.BusABC] | None = None,
                 clock: Clock | None = None, contract: BusContract | None = None,
                 wall: Callable[[], float] = time.time, keep_history: bool = False) -> None:
        self.config = config
        self.contract = contract or load_contract(config.dbc)
        check_contract(self.contract)
        self.clock = clock or MonotonicClock()
        codec = Codec(self.contract)
        rates = {n: self.contract.message(n).rate_hz for n in INPUT_MESSAGES}
        self.listener = EcuListener(FrameReceiver(codec), self.clock,
                                    InputStore(rates_hz=rates), wall=wall,
                                    frame_timestamps=config.frame_timestamps)
        self.controller = EcuController(
            config.control, config.modes, config.damper,
            estimator_config(config, self.contract.message(IMU_ACCEL_MESSAGE).rate_hz),
            stop_clearance(config))
        self.encoder = EcuEncoder(codec)
        if open_bus is None:
            reads = read_messages(config)
            filters = None if reads is None else kernel_filters(self.contract, reads)
            def open_bus() -> can.BusABC:
                return make_bus(config.interface, config.channel, can_filters=filters)
        self.link = BusLink(open_bus, self.clock, self.listener.on_message_received,
                            self.contract, channel=config.channel,
                            reconnect_interval_s=config.reconnect_interval_s, logger=log)
        self._status_every = max(1, round(
            self.contract.message(DAMPER_STATUS_MESSAGE).cycle_time_s / config.cycle_s))
        self.keeper: RateKeeper | None = None
        self.started = threading.Event()
        self.keep_history = keep_history
        self.history: list[EcuCycle] = []
        self.step_latency = LatencyHistogram()
        self.last: EcuCycle | None = None
        self.mode_cycles: Counter[str] = Counter()
        self.fault_cycles: Counter[str] = Counter()
        self._start_s = 0.0

    # ------------------------------------------------------------------ loop
    def start(self) -> None:
        self.link.open()
        self._start_s = self.clock.now()
        self.keeper = RateKeeper(self.config.cycle_s, self.clock)
        self.started.set()

    def run(self, stop: threading.Event | None = None) -> int:
        """Cycle until ``stop`` is set or ``duration_s`` has passed, then send the final
        frames; return 0."""
        return run_cycles(self, stop or threading.Event(), duration_s=self.config.duration_s,
                          status_every_s=self.config.status_every_s, logger=log)

    def finish(self) -> None:
        try:
            self._send_final()
        finally:
            self.link.close()

    def cycle(self) -> EcuCycle:
        """One control cycle at the clock's now: step, then DamperCmd (and DamperStatus)."""
        now_s = self.clock.now()
        t0 = time.perf_counter()
        out = self.controller.step(now_s, self.listener.take())
        self.step_latency.record(time.perf_counter() - t0)
        self.last = out
        self.mode_cycles[out.mode.name] += 1
        self.fault_cycles.update(out.faults)
        if self.keep_history:
            self.history.append(out)
        frames = [self.encoder.command(out.currents_a)]
        n = self.controller.cycles
        if out.changed or n % self._status_every == 1 or self._status_every == 1:
            frames.append(self.encoder.status(out.mode, out.faults,
                                              self.controller.modes.transition_count))
        if out.changed:
            t = self.controller.modes.transitions[-1]
            log.info("t=%.3fs mode %s -> %s (%s)", now_s - self._start_s, t.old.name.lower(),
                     t.new.name.lower(), ",".join(sorted(t.faults)) or "healthy")
        self.link.send(frames)
        return out

    def _send_final(self) -> None:
        failsafe = np.full(4, self.config.control.failsafe_current_a)
        self.link.send([self.encoder.command(failsafe),
                        self.encoder.status(DamperMode.FAILSAFE, frozenset(),
                                            self.controller.modes.transition_count)])

    # -------------------------------------------------------------- reports
    def status_line(self) -> str:
        last = self.last
        keeper = self.keeper
        mode = last.mode.name.lower() if last else "-"
        faults = (",".join(sorted(f.removeprefix(FAULT_PREFIX) for f in last.faults))
                  if last else "-")
        currents = " ".join(f"{i:.2f}" for i in last.currents_a) if last else "-"
        return (f"t={self.clock.now() - self._start_s:7.1f}s cycles={self.controller.cycles} "
                f"missed={keeper.missed_total if keeper else 0} mode={mode} "
                f"faults={faults or '-'} currents_A=[{currents}] "
                f"transitions={self.controller.modes.transition_count} "
                f"bus={'up' if self.link.health.up else 'DOWN'}")

    def summary_dict(self) -> dict:
        modes = self.controller.modes
        keeper = self.keeper
        return {
            "cycles": self.controller.cycles,
            "cycle_ms": self.config.cycle_ms,
            "missed_deadlines": keeper.missed_total if keeper else 0,
            "requested_mode": self.config.mode,
            "mode_cycles": dict(self.mode_cycles),
            "fault_cycles": {b.value: self.fault_cycles.get(b, 0) for b in FaultBit},
            "transitions": [{"time_s": round(t.time_s - self._start_s, 6),
                             "from": t.old.name.lower(), "to": t.new.name.lower(),
                             "faults": sorted(f.value for f in t.faults)}
                            for t in modes.transitions],
            "predictions_valid": self.listener.predictions_valid,
            "predictions_invalid": self.listener.predictions_invalid,
            "imu_restarts": self.controller.imu_restarts,
            # The cycle's compute (take the inputs, step the controller), wall time.
            "step": {(k.removesuffix("_s") + "_ms" if k.endswith("_s") else k):
                     (v * 1e3 if k.endswith("_s") else v)
                     for k, v in self.step_latency.summary().items()},
            "frames_stored": dict(self.listener.store.stored),
            "input_faults": dict(self.listener.store.fault_counts),
            "frames_sent": dict(self.link.sent),
            "bus": {"outages": self.link.health.outages, "reopens": self.link.health.reopens,
                    "errors": dict(self.link.health.errors)},
        }

    def summary(self) -> str:
        d = self.summary_dict()
        lines = [
            f"cycles {d['cycles']} of {d['cycle_ms']:g} ms, missed deadlines "
            f"{d['missed_deadlines']}, requested mode {d['requested_mode']}",
            "cycles per mode: " + _counts(d["mode_cycles"]),
            "cycles with fault: " + _counts({k: v for k, v in d["fault_cycles"].items() if v}),
            f"mode transitions: {len(d['transitions'])}",
            f"step (inputs + controller): p50 {d['step']['p50_ms']:.3f} ms, "
            f"p99 {d['step']['p99_ms']:.3f} ms, max {d['step']['max_ms']:.3f} ms",
        ]
        for t in d["transitions"][:20]:
            lines.append(f"  t={t['time_s']:.3f}s {t['from']} -> {t['to']} "
                         f"({','.join(t['faults']) or 'healthy'})")
        if len(d["transitions"]) > 20:
            lines.append(f"  ... {len(d['transitions']) - 20} more")
        lines += [
            f"predictions used {d['predictions_valid']}, refused {d['predictions_invalid']}",
            "frames stored: " + _counts(d["frames_stored"]),
            "input faults: " + _counts(d["input_faults"]),
            "frames sent: " + _counts(d["frames_sent"]),
            f"bus: {d['bus']['outages']} outages, {d['bus']['reopens']} reopens",
        ]
        return "\n".join(lines)


def _counts(counter: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(counter.items())) or "none"
