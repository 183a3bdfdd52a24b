"""The closed hardware-in-the-loop: plant, predictor daemon (or the oracle) and damper ECU,
each a node with its own bus on one shared channel.

``run_case`` runs them in one process on python-can ``virtual`` buses in lockstep virtual
time; ``run_realtime`` runs each node's own loop on a thread, on the monotonic clock, over a
virtual channel or a SocketCAN device (with the daemon and the ECU as separate processes).

Lockstep: one :class:`~hil.clock.ManualClock` for all; the node whose next deadline is the
earliest takes every frame already on its bus, runs its cycle and sends, then the clock moves
to the next deadline. Ties go plant, daemon, ECU (a sensor sample is on the bus before the
cycles of that instant). Nothing waits on real time, so a run is as fast as the machine
allows and gives the same numbers every time: the frames carry the virtual time as their
timestamp, and the only nondeterminism left would be the model's arithmetic.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import can
import numpy as np
from can.interfaces.virtual import VirtualBus

from hil.canbus.bus_facts import DAMPER_CMD_MESSAGE
from hil.canbus.codec import Codec
from hil.canbus.contract import BusContract, load_contract
from hil.canbus.link import BusLink
from hil.clock import Clock, ManualClock
from hil.drive import DriveRecord
from hil.errors import HilError
from hil.faults.bus import FaultBus
from hil.faults.injector import FaultInjector
from hil.faults.monitor import FaultMonitor, FaultOutcome
from hil.faults.spec import FaultSpec
from hil.harness.loop.mpc import MPC_CONTROLLERS, MpcConfig
from hil.harness.loop.plant import PlantNode
from hil.metrics.ride import RideMetrics, ride_metrics
from hil.model.runner import ModelRunner
from hil.ratekeeper import RateKeeper
from hil.sim.mr_damper import MRDamperParams
from hil.sim.scenario import Scenario
from service.config import DaemonConfig
from sim_ecu.config import EcuConfig
from sim_ecu.controller import EcuCycle
from sim_ecu.node import EcuNode
from sim_ecu.node import read_messages as ecu_reads

#: ``oracle`` is preview fed with the true future energies instead of the model's (see
#: :class:`OracleNode`): what the law could do with a perfect prediction. ``mpc`` and
#: ``mpc_rear`` are the clairvoyant model-predictive controller (:mod:`hil.harness.loop.mpc`),
#: NON-CAUSAL: the plant's true state and the road ahead, a bound for any semi-active law.
CONTROLLERS = ("passive", "skyhook", "preview", "oracle", *MPC_CONTROLLERS)
_channels = itertools.count()


class LockstepNode(Protocol):
    keeper: RateKeeper | None
    link: BusLink

    def start(self) -> None: ...
    def cycle(self) -> Any: ...
    def finish(self) -> None: ...


class StampedVirtualBus(VirtualBus):
    """A python-can virtual bus whose sent frames carry the (virtual) clock's time, filtered
    as a kernel filters a socket: ``accept_ids`` (11-bit ids; None: every frame) decides
    what is queued to this bus at the sender, so the node never receives, decodes or counts
    a frame it does not read, and a zero-timeout ``recv`` finds every queued frame (the
    python-can ``can_filters`` of a virtual bus act in ``recv``, where a filtered frame ends
    a zero-timeout read with frames still behind it).

    Each receiver gets its own :class:`can.Message`, as python-can's virtual bus gives, built
    directly instead of by ``deepcopy`` (a sixth of a lockstep loop's time went there)."""

    def __init__(self, clock: Clock, accept_ids: Iterable[int] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(preserve_timestamps=True, **kwargs)
        self._clock = clock
        # On the receive queue itself, which the channel's senders hold (a plain virtual
        # bus's queue has none: it takes every frame).
        self.queue.hil_accept_ids = None if accept_ids is None else frozenset(accept_ids)  # type: ignore[attr-defined]

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        msg.timestamp = now = self._clock.now()
        fid, data = msg.arbitration_id, msg.data
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            accept = getattr(bus_queue, "hil_accept_ids", None)
            if accept is not None and fid not in accept:
                continue
            copy = can.Message(timestamp=now, arbitration_id=fid,
                               is_extended_id=msg.is_extended_id,
                               is_remote_frame=msg.is_remote_frame,
                               is_error_frame=msg.is_error_frame, channel=self.channel_id,
                               dlc=msg.dlc, data=bytearray(data), is_fd=msg.is_fd,
                               is_rx=bus_queue is not self.queue,
                               bitrate_switch=msg.bitrate_switch,
                               error_state_indicator=msg.error_state_indicator, check=False)
            try:
                bus_queue.put(copy, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:  # as python-can's own send: the others have it
            raise can.CanOperationError("Could not send message to one or more recipients")


def frame_ids(contract: BusContract, names: Iterable[str]) -> frozenset[int]:
    """The 11-bit ids of the named DBC messages: a :class:`StampedVirtualBus` filter."""
    return frozenset(contract.message(n).frame_id for n in names)


def run_lockstep(clock: ManualClock, nodes: Sequence[LockstepNode],
                 until: Callable[[], bool],
                 progress: Callable[[], None] | None = None) -> int:
    """Start the nodes, cycle them in deadline order until ``until()``, finish them; return
    the number of cycles run."""
    started: list[LockstepNode] = []
    cycles = 0
    try:
        for node in nodes:
            node.start()
            started.append(node)
        rank = {id(n): i for i, n in enumerate(nodes)}

        def due(node: LockstepNode) -> tuple[float, int]:
            assert node.keeper is not None
            return round(node.keeper.deadline_s, 9), rank[id(node)]

        while not until():
            node = min(nodes, key=due)
            assert node.keeper is not None
            clock.sleep_until(node.keeper.deadline_s)
            node.link.drain()
            node.cycle()
            node.keeper.advance()
            cycles += 1
            if progress is not None:
                progress()
    finally:
        for node in reversed(started):
            node.finish()
    return cycles


class OracleNode:
    """A predictor that knows the future: every 10 ms it sends PredHeave/Pitch/Roll and
    PredStatus with the true band energies of the next 0.5 s (the training target's
    definition, ``future_band_energy``) of a reference run, in place of the daemon; invalid
    before the track starts and where the reference has no full horizon left."""

    def __init__(self, reference: DriveRecord, *, open_bus: Callable[[], can.BusABC],
                 clock: Clock, contract: BusContract, start_s: float) -> None:
        from hil.spectral.targets import future_band_energy
        from service.frames import OutputEncoder

        target = future_band_energy(reference.modes(), reference.sample_rate_hz)
        self.energy_db = target.db()
        # Every full horizon inside the record counts: the training target also asks that
        # the CWT's cone of influence at the record's ends be clear, which would leave the
        # first ~2.5 s of track without an oracle. There the lowest band sees the record's
        # start (a small error), a price worth paying for a future from the track's start.
        n = len(self.energy_db)
        inside = np.arange(n) + target.window_start + target.window_samples <= n
        self.valid = inside & np.all(np.isfinite(self.energy_db), axis=(1, 2))
        self.rate_hz = reference.sample_rate_hz
        self.clock = clock
        self.encoder = OutputEncoder(Codec(contract), 0, 500.0)
        self.link = BusLink(open_bus, clock, lambda msg: None, contract, channel="oracle")
        self.keeper: RateKeeper | None = None
        self._start_s = start_s

    def start(self) -> None:
        self.link.open()
        self.keeper = RateKeeper(0.010, self.clock, start_s=self._start_s)

    def cycle(self) -> None:
        i = round(self.clock.now() * self.rate_hz)
        ok = 0 <= i < len(self.valid) and bool(self.valid[i])
        frames = self.encoder.cycle_frames(ok, frozenset(), self.energy_db[i] if ok else None,
                                           None)
        self.link.send(frames)

    def finish(self) -> None:
        self.link.close()


@dataclass(frozen=True)
class LoopCase:
    scenario: Scenario
    controller: str  # passive | skyhook | preview
    damper: MRDamperParams  # the plant's dampers (lag, delay)
    #: Faults injected into what the nodes send (track time; hil.faults).
    faults: tuple[FaultSpec, ...] = ()

    @property
    def label(self) -> str:
        s = self.scenario
        lag = self.damper.lag_s * 1e3 + self.damper.delay_s * 1e3
        return (f"{s.name} {speed_kmh(s):g} km/h {total_mass(s)} {self.controller} "
                f"{lag:g} ms")


@dataclass
class LoopResult:
    case: LoopCase
    record: DriveRecord
    metrics: RideMetrics
    ecu: dict[str, Any]
    daemon: dict[str, Any] | None
    wall_s: float
    cycles: int
    history: list[EcuCycle] = dataclasses.field(default_factory=list, repr=False)
    injected: Counter[str] = dataclasses.field(default_factory=Counter)  # frames, by fault
    #: Per injected fault: when the daemon flagged it and the ECU fell back, and recovered.
    fault_outcomes: list[FaultOutcome] = dataclasses.field(default_factory=list)
    #: The share of the ECU's cycles on the track (time >= 0) that ran in preview.
    preview_share: float = 0.0
    #: The clairvoyant controller's decisions (mpc, mpc_rear only).
    mpc: dict[str, Any] | None = None

    def row(self) -> dict[str, Any]:
        """One flat row for the comparison table and its JSON."""
        m, s, d = self.metrics, self.case.scenario, self.case.damper
        tyre = m.tyre_load_rms_ratio or (math.nan,) * 4
        travel = m.travel_peak_m or (math.nan,) * 4
        peaks = m.obstacle_peaks_mps2
        return {
            "track": s.name, "speed_kmh": speed_kmh(s), "load": total_mass(s),
            "controller": self.case.controller, "lag_ms": d.lag_s * 1e3,
            "delay_ms": d.delay_s * 1e3,
            "wk_rms_mps2": m.wk_rms_mps2, "vdv_mps175": m.vdv_mps175,
            "peak_accel_mps2": m.peak_accel_mps2,
            "obstacle_peak_mean_mps2": float(sum(peaks) / len(peaks)) if peaks else math.nan,
            "tyre_load_rms_ratio": max(tyre), "travel_peak_m": max(travel),
            "travel_limit_hits": sum(m.travel_limit_hits or (0,)),
            "preview_share": self.preview_share,
            "wall_s": self.wall_s,
        }


def speed_kmh(scenario: Scenario) -> float:
    v = float(scenario.speed.speed_mps([0.0])[0]) * 3.6
    return round(v, 3)


def total_mass(scenario: Scenario) -> str:
    if scenario.total_mass_kg is not None:
        return f"{scenario.total_mass_kg:g} kg"
    return "nominal" if scenario.payload_kg is None else f"+{scenario.payload_kg:g} kg payload"


def run_case(case: LoopCase, *, ecu_config: EcuConfig | None = None,
             daemon_config: DaemonConfig | None = None, runner: ModelRunner | None = None,
             contract: BusContract | None = None,
             progress: Callable[[float], None] | None = None,
             reference: DriveRecord | None = None,
             mpc_config: MpcConfig | None = None) -> LoopResult:
    """One closed-loop run in lockstep. The daemon runs only for ``preview`` (the other
    controllers do not read it); ``runner`` is required then. ``oracle`` takes its future
    from ``reference`` (the skyhook run of the same case) or runs that first. ``mpc`` and
    ``mpc_rear`` (NON-CAUSAL) run the ECU's skyhook with the clairvoyant planner's
    currents in place of its own (``mpc_config``; ``rear_only`` set by the name)."""
    from service.daemon import Daemon
    from service.daemon import read_messages as daemon_reads

    if case.controller not in CONTROLLERS:
        raise ValueError(f"controller {case.controller!r} is not one of {CONTROLLERS}")
    contract = contract or load_contract()
    plant_start = -case.scenario.lead_in_s
    clock = ManualClock(plant_start)
    channel = f"hil-loop-{next(_channels)}"

    codec = Codec(contract)
    injector = FaultInjector.of(codec, case.faults) if case.faults else None

    def bus_for(reads: Iterable[str] | None) -> Callable[[], can.BusABC]:
        """A node's bus, passing only the messages it reads, as the nodes' kernel filters
        do on SocketCAN (None: every frame, a node configured without them)."""
        accept = None if reads is None else frame_ids(contract, reads)

        def bus() -> can.BusABC:
            plain = StampedVirtualBus(clock, accept, channel=channel)
            # With faults, every node sends through the one injector: each fault acts on
            # the frames of its message, whoever sends them, on the track's time line.
            return plain if injector is None else FaultBus(plain, injector, clock,
                                                           origin_s=0.0)
        return bus

    plant = PlantNode(case.scenario, case.damper, open_bus=bus_for([DAMPER_CMD_MESSAGE]),
                      clock=clock, contract=contract)
    ecu_cfg = dataclasses.replace(
        ecu_config or EcuConfig(), interface="virtual", channel=channel,
        vehicle=case.scenario.vehicle, total_mass_kg=case.scenario.total_mass_kg,
        imu_position_m=case.scenario.sensors.imu_position_m, status_every_s=0.0,
        duration_s=None)
    mode = {"oracle": "preview", "mpc": "skyhook", "mpc_rear": "skyhook"}
    ecu_cfg = ecu_cfg.with_overrides({"mode": mode.get(case.controller, case.controller)})
    ecu = EcuNode(ecu_cfg, open_bus=bus_for(ecu_reads(ecu_cfg)), clock=clock, contract=contract,
                  wall=clock.now, keep_history=True)
    planner = None
    if case.controller in MPC_CONTROLLERS:
        from hil.harness.loop.mpc import MpcController, Planner

        config = dataclasses.replace(mpc_config or MpcConfig(),
                                     rear_only=case.controller == "mpc_rear")
        planner = Planner(plant, ecu_cfg.control, ecu_cfg.damper, config)
        ecu.controller = MpcController(ecu.controller, planner)  # type: ignore[assignment]
    nodes: list[Any] = [plant]
    daemon = None
    if case.controller == "oracle":
        if reference is None:
            reference = run_case(dataclasses.replace(case, controller="skyhook", faults=()),
                                 ecu_config=ecu_config, contract=contract).record
        nodes.append(OracleNode(reference, open_bus=bus_for(()), clock=clock, contract=contract,
                                start_s=plant_start))
    if case.controller == "preview":
        if runner is None:
            raise ValueError("the preview controller needs the predictor's model (runner)")
        d_cfg = dataclasses.replace(daemon_config or DaemonConfig(), interface="virtual",
                                    channel=channel, status_every_s=0.0, duration_s=None)
        daemon = Daemon(d_cfg, runner, open_bus=bus_for(daemon_reads(d_cfg)), clock=clock,
                        contract=contract, wall=clock.now)
        nodes.append(daemon)
    nodes.append(ecu)
    total = plant.setup.n_steps
    last = [0.0]

    monitor = FaultMonitor(codec, clock.now) if injector is not None else None
    watch = StampedVirtualBus(clock, channel=channel) if monitor is not None else None

    def tick() -> None:
        if watch is not None:
            while (msg := watch.recv(0)) is not None:
                monitor.observe(msg, msg.timestamp)
        if progress is not None:
            done = plant.k / total
            if done - last[0] >= 0.01:
                last[0] = done
                progress(done)

    t0 = time.perf_counter()
    try:
        cycles = run_lockstep(clock, nodes, lambda: plant.done, tick)
    finally:
        if watch is not None:
            tick()
            watch.shutdown()
    wall_s = time.perf_counter() - t0
    record = plant.record(meta={"closed_loop": {
        "controller": case.controller, "damper": dataclasses.asdict(case.damper),
        "ecu_control": dataclasses.asdict(ecu_cfg.control),
        **({"mpc": planner.summary()} if planner is not None else {})}})
    from service.report import summary_dict

    return LoopResult(case, record, ride_metrics(record), ecu.summary_dict(),
                      summary_dict(daemon) if daemon is not None else None, wall_s, cycles,
                      history=ecu.history,
                      injected=injector.injected if injector else Counter(),
                      fault_outcomes=monitor.outcomes(injector.states)
                      if injector and monitor else [],
                      preview_share=_preview_share(ecu.history),
                      mpc=planner.summary() if planner is not None else None)


def _preview_share(history: Sequence[EcuCycle]) -> float:
    on_track = [h for h in history if h.time_s >= 0]
    if not on_track:
        return 0.0
    return sum(h.mode.name == "PREVIEW" for h in on_track) / len(on_track)


NODES = ("plant", "daemon", "ecu")


@dataclass
class RealtimeResult:
    case: LoopCase
    record: DriveRecord
    metrics: RideMetrics
    ecu: dict[str, Any] | None  # None: the ECU ran in another process
    daemon: dict[str, Any] | None
    plant_late_cycles: int
    plant_cycles: int
    wall_s: float


def run_realtime(case: LoopCase, *, nodes: Sequence[str] = NODES, interface: str = "virtual",
                 channel: str | None = None, runner: ModelRunner | None = None,
                 ecu_config: EcuConfig | None = None,
                 daemon_config: DaemonConfig | None = None,
                 stop: threading.Event | None = None,
                 on_start: Callable[[dict[str, Any]], None] | None = None) -> RealtimeResult:
    """The loop in real time: each node in ``nodes`` runs its own loop on a thread of this
    process, on the monotonic clock, over ``interface``/``channel`` (a python-can virtual
    channel by default; ``socketcan``/``vcan0`` with the other nodes as separate processes,
    ``hil run`` and ``hil ecu``). The plant always runs here; the run ends with its track.
    ``on_start`` gets the nodes by name before they start (to serve the daemon's API,
    watch them)."""
    import sys

    from hil.canbus.factory import kernel_filters, make_bus
    from hil.clock import MonotonicClock
    from service.daemon import Daemon

    if case.controller == "oracle":
        raise ValueError("the oracle needs a reference run first: lockstep only")
    if case.controller in MPC_CONTROLLERS:
        raise ValueError(f"{case.controller} (NON-CAUSAL) reads the plant's state: lockstep "
                         "only")
    unknown = set(nodes) - set(NODES)
    if unknown or "plant" not in nodes:
        raise ValueError(f"nodes are {', '.join(NODES)}, the plant among them; got {nodes}")
    if "daemon" in nodes and runner is None:
        raise ValueError("the daemon needs its model (runner)")
    contract = load_contract()
    clock = MonotonicClock()
    channel = channel or f"hil-loop-rt-{next(_channels)}"
    stop = stop or threading.Event()
    plant = PlantNode(case.scenario, case.damper, clock=clock, contract=contract,
                      open_bus=lambda: make_bus(interface, channel, can_filters=kernel_filters(
                          contract, [DAMPER_CMD_MESSAGE])))
    local: list[Any] = [plant]
    ecu = daemon = None
    if "ecu" in nodes:
        cfg = dataclasses.replace(
            ecu_config or EcuConfig(), interface=interface, channel=channel,
            vehicle=case.scenario.vehicle, total_mass_kg=case.scenario.total_mass_kg,
            imu_position_m=case.scenario.sensors.imu_position_m, status_every_s=0.0,
            duration_s=None).with_overrides({"mode": case.controller})
        ecu = EcuNode(cfg, clock=clock, contract=contract)
        local.append(ecu)
    if "daemon" in nodes:
        assert runner is not None
        d_cfg = dataclasses.replace(daemon_config or DaemonConfig(), interface=interface,
                                    channel=channel, status_every_s=0.0, duration_s=None)
        daemon = Daemon(d_cfg, runner, clock=clock, contract=contract)
        local.append(daemon)
    if on_start is not None:
        on_start({"plant": plant, "daemon": daemon, "ecu": ecu})
    # The GIL is handed over every 5 ms by default: longer than a plant cycle.
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    threads = [threading.Thread(target=n.run, args=(stop,), name=type(n).__name__, daemon=True)
               for n in local[1:]]
    t0 = time.perf_counter()
    try:
        for t in threads:
            t.start()
        plant.run(stop)
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=5.0)
        sys.setswitchinterval(switch)
    wall_s = time.perf_counter() - t0
    from service.report import summary_dict

    record = plant.record(meta={"closed_loop": {"controller": case.controller,
                                                "realtime": True, "nodes": list(nodes)}})
    try:
        metrics = ride_metrics(record)
    except ValueError as exc:  # stopped too early for the metrics' settling skip
        raise HilError(f"stopped after {record.duration_s:.1f} s of track, too little to "
                       f"report: {exc}") from None
    return RealtimeResult(case, record, metrics,
                          ecu.summary_dict() if ecu is not None else None,
                          summary_dict(daemon) if daemon is not None else None,
                          plant.late_cycles, plant.k // plant.substeps_per_cycle, wall_s)
