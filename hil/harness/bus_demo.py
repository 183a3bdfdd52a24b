"""``hil demo --bus-only``: sensor nodes, a rogue node injecting faulty frames and an
E2E-checking receiver as separate python-can nodes on one bus, in real time.

The sensor signals are a synthetic drive (body bounce near 1.3 Hz, pitch and roll motion, a
speed bump every 3 s, sensor noise). They are test signals, not vehicle dynamics: the ride
simulator replaces them when it lands. Everything else is the real path: DBC encoding with
E2E protection through cantools, python-can buses, a Notifier-driven listener, per-stream
alive-counter checks and E2E state, and a count of every rejected frame by kind.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np

from hil.canbus.bus_facts import (
    ACCEL_SIGNALS,
    IMU_ACCEL_MESSAGE,
    IMU_RATE_MESSAGE,
    INPUT_MESSAGES,
    RATE_SIGNALS,
    WHEEL_MESSAGE,
    WHEEL_SIGNALS,
)
from hil.canbus.busload import exact_frame_bits, nominal_load
from hil.canbus.codec import Codec, Decoded, Packer, RejectKind
from hil.canbus.contract import BusContract, load_contract
from hil.canbus.e2e import protect
from hil.canbus.factory import make_bus
from hil.canbus.receiver import FrameReceiver
from hil.clock import Clock, MonotonicClock
from hil.errors import HilError
from hil.ratekeeper import RateKeeper
from hil.units import GRAVITY_MPS2

IMU_PERIOD_S = 0.002
WHEEL_EVERY_N_IMU = 5  # 100 Hz wheel speeds on the 500 Hz IMU grid
SENSOR_STREAMS = INPUT_MESSAGES


@dataclass(frozen=True)
class BusDemoConfig:
    duration_s: float = 10.0
    interface: str = "virtual"
    channel: str = "hil-demo"
    speed_mps: float = 13.9
    inject_faults: bool = True
    record_path: str | None = None
    dbc_path: str | None = None
    seed: int = 7


class SyntheticDrive:
    """Deterministic test signals for the sensor node (see the module docstring)."""

    def __init__(self, speed_mps: float, seed: int) -> None:
        self.speed_mps = speed_mps
        self._rng = np.random.default_rng(seed)
        self.bump_period_s = 3.0

    def _bump(self, t_s: float) -> float:
        phase = t_s % self.bump_period_s - 1.0
        return math.exp(-((phase / 0.04) ** 2)) * math.sin(2 * math.pi * 12 * phase)

    def imu(self, t_s: float) -> tuple[dict[str, float], dict[str, float]]:
        n = self._rng.normal(size=6)
        heave = 0.6 * math.sin(2 * math.pi * 1.3 * t_s) + 6.0 * self._bump(t_s)
        accel = (0.05 * n[0],
                 0.3 * math.sin(2 * math.pi * 0.7 * t_s) + 0.05 * n[1],
                 GRAVITY_MPS2 + heave + 0.05 * n[2])
        rate = (2.0 * math.sin(2 * math.pi * 0.9 * t_s) + 0.1 * n[3],
                1.5 * math.sin(2 * math.pi * 1.1 * t_s) + 20.0 * self._bump(t_s - 0.36)
                + 0.1 * n[4],
                0.1 * n[5])
        return dict(zip(ACCEL_SIGNALS, accel, strict=True)), dict(zip(RATE_SIGNALS, rate,
                                                                      strict=True))

    def wheels(self, t_s: float) -> dict[str, float]:
        v = self.speed_mps * (1 + 0.02 * math.sin(2 * math.pi * 0.05 * t_s))
        return dict.fromkeys(WHEEL_SIGNALS, v)


class SensorNode(threading.Thread):
    """The IMU and wheel-speed nodes: one frame set per 2 ms deadline of a RateKeeper."""

    def __init__(self, bus: can.BusABC, codec: Codec, drive: SyntheticDrive, clock: Clock,
                 stop: threading.Event) -> None:
        super().__init__(name="sensor-node", daemon=True)
        self.bus, self.drive, self.clock, self.stop = bus, drive, clock, stop
        self.packer = Packer(codec)
        self.sent: Counter[str] = Counter()
        self.keeper = RateKeeper(IMU_PERIOD_S, clock)
        self.error: BaseException | None = None
        self.span_s = 0.0  # from the first deadline to the one it stopped at

    def run(self) -> None:
        t0 = self.keeper.deadline_s
        tick, wheel_slot = 0, -1
        try:
            while not self.stop.is_set():
                t_s = self.keeper.deadline_s - t0
                accel, rate = self.drive.imu(t_s)
                self._send(IMU_ACCEL_MESSAGE, accel)
                self._send(IMU_RATE_MESSAGE, rate)
                if tick // WHEEL_EVERY_N_IMU > wheel_slot:  # late rather than lost after a skip
                    wheel_slot = tick // WHEEL_EVERY_N_IMU
                    self._send(WHEEL_MESSAGE, self.drive.wheels(t_s))
                tick += 1 + self.keeper.wait()
            # Deadlines that passed while it slept through the stop (a stalled thread) are
            # missed ones too: every deadline up to now is either sent or counted.
            self.keeper.advance()
            self.span_s = self.keeper.deadline_s - t0
        except BaseException as exc:  # reported in the summary, never silently lost
            self.error = exc

    def _send(self, name: str, values: dict[str, float]) -> None:
        self.bus.send(self.packer.pack(name, values, saturate=True).message)
        self.sent[name] += 1


class RogueNode(threading.Thread):
    """A node that misbehaves on the bus: replays a captured IMU frame and sends corrupt or
    foreign frames of its own (the library's :class:`~hil.faults.injector.FaultInjector`
    changes a sender's frames instead)."""

    def __init__(self, bus: can.BusABC, contract: BusContract, duration_s: float,
                 stop: threading.Event, clock: Clock, allow_error_frames: bool) -> None:
        super().__init__(name="rogue-node", daemon=True)
        self.bus, self.contract, self.stop, self.clock = bus, contract, stop, clock
        self.captured: deque[can.Message] = deque(maxlen=8)
        self.injected: Counter[RejectKind] = Counter()
        imu = contract.message(IMU_ACCEL_MESSAGE)
        self._imu_id = imu.frame_id
        plan: list[tuple[float, Callable[[], None]]] = [
            (0.20, self._bad_crc), (0.35, self._wrong_dlc), (0.50, self._unknown_id),
            (0.65, self._replay), (0.80, self._out_of_range),
        ]
        if allow_error_frames:
            plan.append((0.90, self._error_frame))
        self.plan = [(frac * duration_s, action) for frac, action in plan]

    def on_frame(self, msg: can.Message) -> None:
        if msg.arbitration_id == self._imu_id and not msg.is_error_frame:
            self.captured.append(msg)

    def run(self) -> None:
        t0 = self.clock.now()
        for at_s, action in self.plan:
            self.clock.sleep_until(t0 + at_s)
            if self.stop.is_set():
                return
            if len(self.captured) == self.captured.maxlen:
                action()

    def _send(self, kind: RejectKind, **fields: object) -> None:
        self.bus.send(can.Message(is_extended_id=False, **fields))  # type: ignore[arg-type]
        self.injected[kind] += 1

    def _bad_crc(self) -> None:
        data = bytearray(self.captured[-1].data)
        data[4] ^= 0x10
        self._send(RejectKind.BAD_CRC, arbitration_id=self._imu_id, data=data)

    def _wrong_dlc(self) -> None:
        self._send(RejectKind.WRONG_DLC, arbitration_id=self._imu_id,
                   data=bytes(self.captured[-1].data[:6]))

    def _unknown_id(self) -> None:
        self._send(RejectKind.UNKNOWN_ID, arbitration_id=0x7A5, data=bytes(8))

    def _replay(self) -> None:
        # A genuine frame 6 cycles older than the newest one received: its CRC is valid, only
        # the counter gives it away. Exactly two frames fail the counter check: the replay and
        # the next genuine frame -- as long as the receiver is less than 8 frames (16 ms)
        # behind, beyond which the 4-bit counter wraps into the accepted window.
        old = self.captured[1]
        self.bus.send(can.Message(arbitration_id=old.arbitration_id, is_extended_id=False,
                                  data=bytes(old.data)))
        self.injected[RejectKind.COUNTER_JUMP] += 2

    def _out_of_range(self) -> None:
        msg = self.contract.cantools_message(IMU_ACCEL_MESSAGE)
        spec = self.contract.message(IMU_ACCEL_MESSAGE)
        raw = {spec.crc_signal: 0, spec.counter_signal: 0,
               **dict(zip(ACCEL_SIGNALS, (0, 0, 65000), strict=True))}  # 162.5 m/s^2: > 16 g
        data = protect(msg.encode(raw, scaling=False, strict=False), 0, spec.data_ids)
        self._send(RejectKind.OUT_OF_RANGE, arbitration_id=self._imu_id, data=bytes(data))

    def _error_frame(self) -> None:
        self.bus.send(can.Message(is_error_frame=True, arbitration_id=0, data=bytes(8)))
        self.injected[RejectKind.ERROR_FRAME] += 1


class Monitor(can.Listener):
    """Decodes and stores; the only work done on the Notifier thread."""

    def __init__(self, receiver: FrameReceiver, clock: Clock,
                 on_frame: Callable[[can.Message], None] | None = None) -> None:
        self.receiver, self.clock, self._on_frame = receiver, clock, on_frame
        self.lock = threading.Lock()
        self.frames: Counter[str] = Counter()
        self.bits = 0
        self.latency_s: list[float] = []
        self.latest: dict[str, Decoded] = {}

    def on_message_received(self, msg: can.Message) -> None:
        wall_s = time.time()
        with self.lock:
            result = self.receiver.receive(msg, self.clock.now())
            if not msg.is_error_frame:
                self.bits += exact_frame_bits(msg.arbitration_id, bytes(msg.data),
                                              msg.is_extended_id)
            accepted = isinstance(result, Decoded)
            if accepted:
                self.frames[result.name] += 1
                self.latest[result.name] = result
                if msg.timestamp:
                    self.latency_s.append(wall_s - msg.timestamp)
        if accepted and self._on_frame is not None:  # the rogue node replays genuine frames only
            self._on_frame(msg)


@dataclass
class BusDemoReport:
    duration_s: float
    sent: Counter[str]
    received: Counter[str]
    rejects: Counter[RejectKind]
    injected: Counter[RejectKind]
    stream_states: dict[str, str]
    stream_transitions: dict[str, int]
    measured_load_pct: float
    nominal_sensor_load_pct: float
    latency_ms: dict[str, float]
    missed_deadlines: int
    sensor_span_s: float = 0.0  # the sensor node's own run, first deadline to its stop
    #: Per stream: counter checks restarted after a silence of a counter wrap (a stall).
    resyncs: dict[str, int] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    interrupted: bool = False

    @property
    def faults_all_detected(self) -> bool:
        return all(self.rejects[k] == n for k, n in self.injected.items()) and not (
            set(self.rejects) - set(self.injected))

    @property
    def ok(self) -> bool:
        return (not self.errors and self.faults_all_detected and
                all(s == "valid" for s in self.stream_states.values()))


MIN_FAULT_DURATION_S = 1.0  # the last fault needs time for the stream to recover before the end


def run_bus_demo(config: BusDemoConfig, clock: Clock | None = None,
                 status: Callable[[str], None] | None = None,
                 stop: threading.Event | None = None) -> BusDemoReport:
    """Run the bus demo for ``config.duration_s``, or until ``stop`` is set or Ctrl-C
    (either ends it with the report so far)."""
    if config.inject_faults and config.duration_s < MIN_FAULT_DURATION_S:
        raise HilError(f"a demo with fault injection needs at least {MIN_FAULT_DURATION_S:g} s "
                       f"(got {config.duration_s:g} s); add --no-faults for shorter runs")
    clock = clock or MonotonicClock()
    contract = load_contract(config.dbc_path)
    codec = Codec(contract)
    nodes_stop = threading.Event()
    logger = _open_logger(config.record_path) if config.record_path else None
    buses: list[can.BusABC] = []
    try:
        for send_only in (True, True, False):  # sensors, rogue node, monitor
            buses.append(make_bus(config.interface, config.channel, send_only=send_only))
    except BaseException:
        for bus in buses:
            bus.shutdown()
        if logger is not None:
            logger.stop()
        raise
    sensor_bus, rogue_bus, monitor_bus = buses
    drive = SyntheticDrive(config.speed_mps, config.seed)
    sensor = SensorNode(sensor_bus, codec, drive, clock, nodes_stop)
    rogue = RogueNode(rogue_bus, contract, config.duration_s, nodes_stop, clock,
                      allow_error_frames=config.interface == "virtual")
    receiver = FrameReceiver(codec)
    monitor = Monitor(receiver, clock, on_frame=rogue.on_frame)
    listeners: list[can.Listener] = [monitor]
    if logger is not None:
        listeners.append(logger)
    notifier = can.Notifier(monitor_bus, listeners, timeout=0.05)
    t_start = clock.now()
    interrupted = False
    try:
        sensor.start()
        if config.inject_faults:
            rogue.start()
        next_status = t_start + 0.5
        try:
            while clock.now() - t_start < config.duration_s and sensor.is_alive():
                if stop is not None and stop.is_set():
                    interrupted = True
                    break
                clock.sleep_until(min(next_status, t_start + config.duration_s))
                if status is not None and clock.now() >= next_status:
                    status(_status_line(clock.now() - t_start, monitor, receiver, contract))
                    next_status += 0.5
        except KeyboardInterrupt:
            interrupted = True  # Ctrl-C: stop the nodes and report what ran so far
    finally:
        t_stop = clock.now()
        nodes_stop.set()
        sensor.join(timeout=2)
        if rogue.is_alive():
            rogue.join(timeout=2)
        time.sleep(0.1)  # let the Notifier drain what is already queued
        notifier.stop(timeout=1)
        for bus in buses:
            bus.shutdown()
    elapsed_s = t_stop - t_start
    errors = [f"sensor node stopped: {sensor.error!r}"] if sensor.error else []
    lat = np.array(monitor.latency_s) * 1e3 if monitor.latency_s else np.zeros(1)
    nominal = nominal_load(contract)
    now_s = clock.now()
    return BusDemoReport(
        duration_s=elapsed_s,
        sent=sensor.sent,
        received=monitor.frames,
        rejects=receiver.rejects,
        injected=rogue.injected,
        stream_states={n: receiver.health(n, now_s).state.value for n in SENSOR_STREAMS},
        stream_transitions={n: receiver.state_transitions(n) for n in SENSOR_STREAMS},
        resyncs={n: receiver.resyncs(n) for n in SENSOR_STREAMS},
        measured_load_pct=100.0 * monitor.bits / elapsed_s / contract.bitrate_bps,
        nominal_sensor_load_pct=sum(r.load_pct for r in nominal.rows if r.name in SENSOR_STREAMS),
        latency_ms={"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                    "max": float(lat.max())},
        missed_deadlines=sensor.keeper.missed_total,
        sensor_span_s=sensor.span_s,
        errors=errors,
        interrupted=interrupted,
    )


def _open_logger(path: str) -> can.Listener:
    try:
        return can.Logger(path)
    except Exception as exc:  # unknown suffix (ValueError), missing folder (OSError), ...
        raise HilError(f"cannot record to {path}: {exc}") from None


def _status_line(t_s: float, monitor: Monitor, receiver: FrameReceiver,
                 contract: BusContract) -> str:
    with monitor.lock:
        frames = sum(monitor.frames.values())
        load = 100.0 * monitor.bits / max(t_s, 1e-9) / contract.bitrate_bps
        rejects = sum(receiver.rejects.values())
        imu = receiver.health(IMU_ACCEL_MESSAGE, monitor.clock.now()).state.value
        accel = monitor.latest.get(IMU_ACCEL_MESSAGE)
    az = f"{accel.values.get(ACCEL_SIGNALS[2], float('nan')):6.2f}" if accel else "   n/a"
    return (f"t={t_s:5.1f}s  rx {frames:6d} frames  bus {load:4.1f}%  "
            f"IMU {imu:<7}  az {az} m/s^2  rejected {rejects}")


def format_report(report: BusDemoReport, contract: BusContract) -> str:
    lines = [f"demo: {report.duration_s:.1f} s of sensor traffic on the bus"
             + (" (interrupted)" if report.interrupted else ""), ""]
    lines.append(f"{'stream':<12} {'sent':>7} {'accepted':>9} {'rate Hz':>8} {'DBC Hz':>7} "
                 f"{'state':<8} {'transitions':>11}")
    for name in SENSOR_STREAMS:
        spec = contract.message(name)
        rate = report.received[name] / report.duration_s
        lines.append(f"{name:<12} {report.sent[name]:>7} {report.received[name]:>9} "
                     f"{rate:>8.1f} {spec.rate_hz:>7.0f} {report.stream_states[name]:<8} "
                     f"{report.stream_transitions[name]:>11}")
    lines += ["", f"{'rejected frames':<16} {'injected':>8} {'detected':>8}"]
    for kind in sorted(set(report.injected) | set(report.rejects)):
        lines.append(f"{kind.value:<16} {report.injected[kind]:>8} {report.rejects[kind]:>8}")
    lat = report.latency_ms
    lines += [
        "",
        f"bus load measured (exact bit stuffing): {report.measured_load_pct:.1f} %  "
        f"(worst case of these streams from the DBC: {report.nominal_sensor_load_pct:.1f} %)",
        f"send-to-decode latency: p50 {lat['p50']:.3f} ms, p99 {lat['p99']:.3f} ms, "
        f"max {lat['max']:.3f} ms",
        f"sensor deadlines missed: {report.missed_deadlines}",
    ]
    lines += [f"error: {e}" for e in report.errors]
    lines.append("result: " + ("OK, every injected fault was detected and counted"
                               if report.ok else "FAILED (see above)"))
    return "\n".join(lines)
