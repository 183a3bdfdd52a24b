"""The simulator as the closed loop's plant: the vehicle's sensor nodes and its MR dampers on
the bus.

Every plant cycle (1 ms, the greatest common period of what it sends) it takes the DamperCmd
frames that arrived (E2E-checked; a bad one is counted and the last good command holds),
integrates the ride model with MR dampers (:class:`~hil.sim.semi_active.SemiActiveRide`)
over the cycle's substeps (in one call of the compiled plant kernel, :mod:`hil.sim.kernel`,
where it loads; numpy otherwise, the same to round-off), and sends, at the DBC's rates,
what the vehicle's sensors read at the cycle's start: ImuAccel and ImuRate (2 ms;
low-pass, noise, bias and quantisation as in ``hil sim``), WheelSpeeds (10 ms) and
SuspensionTravel (5 ms). A command therefore acts from the first plant cycle after it was
sent, then through the damper's delay and coil lag.

Time on the bus is the drive's time: 0 when the front axle reaches the track's start. The
plant drives the scenario's lead-in before that (silently until ``bus_lead_s`` before 0, so
the predictor's window, 2.24 s with the bundled model's level history, is full and the ECU
settled when the track starts) and keeps a
:class:`~hil.drive.DriveRecord` of the track from 0, like ``hil sim``'s, with the damper
currents and forces added.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable

import can
import numpy as np

from hil.canbus.bus_facts import (
    ACCEL_SIGNALS,
    CURRENT_SIGNALS,
    DAMPER_CMD_MESSAGE,
    IMU_ACCEL_MESSAGE,
    IMU_RATE_MESSAGE,
    RATE_SIGNALS,
    TRAVEL_MESSAGE,
    TRAVEL_SIGNALS,
    WHEEL_MESSAGE,
    WHEEL_SIGNALS,
)
from hil.canbus.codec import Codec, Decoded, Packer
from hil.canbus.contract import BusContract
from hil.canbus.link import BusLink
from hil.canbus.receiver import FrameReceiver
from hil.clock import Clock
from hil.drive import DriveRecord
from hil.errors import HilError
from hil.ratekeeper import RateKeeper
from hil.sim import kernel as plant_kernel
from hil.sim.mr_damper import MRDamperParams
from hil.sim.run import OUTPUTS, drive_record, output_samples, prepare
from hil.sim.scenario import Scenario
from hil.sim.semi_active import SemiActiveRide
from hil.sim.sensors import StreamingLowpass, imu_readout, measure_wheel_speeds
from hil.units import DEG_PER_RAD

PLANT_PERIOD_S = 0.001
#: Substeps of kinematics and road computed at once (the per-cycle numpy calls are small).
_CHUNK_SUBSTEPS = 2000
_ROW = plant_kernel.SLICE


class PlantNode:
    def __init__(self, scenario: Scenario, damper: MRDamperParams, *,
                 open_bus: Callable[[], can.BusABC], clock: Clock, contract: BusContract,
                 bus_lead_s: float = 2.8, initial_current_a: float = 1.0) -> None:
        self.setup = setup = prepare(scenario)
        self.scenario = scenario
        self.clock = clock
        self.contract = contract
        self.ride = SemiActiveRide(setup.params, damper, substep_s=setup.h)
        cfg = scenario.sensors
        self._rng = np.random.default_rng([scenario.seed, 0x5E7])
        kernel = plant_kernel.active()
        #: The cycles in C (hil.sim.kernel), or None: numpy, as hil.sim.run does it.
        self.kernel: plant_kernel.PlantCycle | None = None if kernel is None else kernel.plant(
            self.ride, cfg, scenario.substep_hz, setup.imu_offset_from_cg_m, self._rng)
        self.ride.command(initial_current_a)
        codec = Codec(contract)
        self.packer = Packer(codec)
        self.receiver = FrameReceiver(codec)
        self.link = BusLink(open_bus, clock, self._on_frame, contract, channel="plant")
        self.keeper: RateKeeper | None = None
        self.substeps_per_cycle = self._substeps(PLANT_PERIOD_S)
        self.every = {name: self._substeps(contract.message(name).cycle_time_s)
                      for name in (IMU_ACCEL_MESSAGE, WHEEL_MESSAGE, TRAVEL_MESSAGE)}
        if self.every[IMU_ACCEL_MESSAGE] != setup.n_sub:
            raise ValueError(f"the scenario samples at {scenario.sample_rate_hz:g} Hz but the "
                             "DBC's IMU sends at another rate; they must be equal")
        self.bus_from_k = max(0, setup.n_lead - round(bus_lead_s / setup.h))
        self._force_filter = StreamingLowpass(scenario.substep_hz, cfg.bandwidth_hz)
        self._rate_filter = StreamingLowpass(scenario.substep_hz, cfg.bandwidth_hz)
        self._static_load = np.array(setup.params.static_tyre_load_n())
        self._kt = np.array(setup.params.tyre_stiffness_n_per_m)
        self.k = 0  # the next substep
        self._chunk_k0 = -1
        self._parts: dict[str, list[np.ndarray]] = {
            n: [] for n in (*OUTPUTS, "imu_accel", "imu_rate", "wheel", "cmd", "eff",
                            "damper_force")}
        self.commands = 0
        self.command_rejects: Counter[str] = Counter()
        self.late_cycles = 0  # real time only: cycles that started a period or more late

    def _substeps(self, period_s: float) -> int:
        n = round(period_s / self.setup.h)
        if n < 1 or abs(n * self.setup.h - period_s) > 1e-9:
            raise ValueError(f"a period of {period_s * 1e3:g} ms is not a whole number of "
                             f"{self.setup.h * 1e3:g} ms substeps")
        return n

    @property
    def start_time_s(self) -> float:
        """The bus time of the plant's first cycle (the start of the lead-in)."""
        return -self.setup.n_lead * self.setup.h

    @property
    def done(self) -> bool:
        return self.k >= self.setup.n_steps

    def time_at(self, k: int) -> float:
        return (k - self.setup.n_lead) * self.setup.h

    # ------------------------------------------------------------------ node
    def start(self) -> None:
        self.link.open()
        self.keeper = RateKeeper(PLANT_PERIOD_S, self.clock, start_s=self.clock.now())

    def finish(self) -> None:
        self.link.close()

    def run(self, stop: threading.Event | None = None) -> int:
        """Real time: one cycle per millisecond of the clock until the track ends. Simulated
        time is never skipped: a late cycle is counted (``late_cycles``) and the plant
        catches up by running the next ones back to back."""
        stop = stop or threading.Event()
        self.start()
        start_s, period_s = self.clock.now(), PLANT_PERIOD_S
        n = 0
        try:
            while not stop.is_set() and not self.done:
                deadline_s = start_s + n * period_s
                if self.clock.now() - deadline_s > period_s:
                    self.late_cycles += 1
                self.link.receive_until(deadline_s)
                self.cycle()
                n += 1
        finally:
            self.finish()
        return 0

    def _on_frame(self, msg: can.Message) -> None:
        result = self.receiver.receive(msg, self.clock.now())
        if not isinstance(result, Decoded):
            spec = self.contract.by_id(msg.arbitration_id)
            if spec is not None and spec.name == DAMPER_CMD_MESSAGE:
                self.command_rejects[result.kind.value] += 1
            return
        if result.name != DAMPER_CMD_MESSAGE:
            return
        currents = np.array([result.values.get(s, np.nan) for s in CURRENT_SIGNALS])
        held = self.ride.damper.commanded_current_a
        self.ride.command(np.where(np.isfinite(currents), currents, held))
        self.commands += 1

    def cycle(self) -> None:
        """Integrate one plant cycle from the clock's now; send what is due at its start."""
        if self.done:
            return
        if self.kernel is not None:
            self._cycle_kernel(self.kernel)
            return
        setup, k0 = self.setup, self.k
        n = min(self.substeps_per_cycle, setup.n_steps - k0)
        zr, speed, accel, moment = self._kinematics(k0, n)
        states = np.empty((n, 14))
        inputs = np.empty((n, 17))
        cmd = self.ride.damper.commanded_current_a.copy()
        eff = self.ride.damper.effective_current_a.copy()
        force_n = None
        for j in range(n):
            states[j] = self.ride.x
            inputs[j] = self.ride.substep(zr[j], zr[j + 1], None, moment[j])
            if j == 0:
                force_n = self.ride.last_damper_force_n.copy()
        out = output_samples(setup, self.ride.model, states, inputs, zr[:n], speed[:n],
                             accel[:n])
        force = out["force"] = self._force_filter(out["force"])
        rate = out["rate"] = self._rate_filter(out["rate"])
        self.k = k0 + n
        rel = k0 - setup.n_lead
        if rel % setup.n_sub:
            imu = None
        else:
            imu = imu_readout(force[:1], rate[:1], self.scenario.sensors, self._rng)
        t_s = self.time_at(k0)
        frames: list[can.Message] = []
        on_bus = k0 >= self.bus_from_k
        if imu is not None:
            load = self.ride.model.tyre_load_n(states[:1], zr[:1], out["w"][:1])
            wheel = measure_wheel_speeds(speed[:1], load - self._static_load, self._kt,
                                         setup.params.rolling_radius_m, self.scenario.sensors,
                                         self._rng)
            if on_bus:
                frames += self._imu_frames(t_s, imu[0][0], imu[1][0])
                if rel % self.every[WHEEL_MESSAGE] == 0:
                    frames.append(self.packer.pack(
                        WHEEL_MESSAGE, dict(zip(WHEEL_SIGNALS, wheel[0].tolist(), strict=True)),
                        timestamp=t_s, saturate=True).message)
            if rel >= 0:
                for name, arr in out.items():
                    self._parts[name].append(arr[:1])
                self._parts["imu_accel"].append(imu[0])
                self._parts["imu_rate"].append(imu[1])
                self._parts["wheel"].append(wheel)
                self._parts["cmd"].append(cmd[None])
                self._parts["eff"].append(eff[None])
                self._parts["damper_force"].append(force_n[None])
        if on_bus and rel % self.every[TRAVEL_MESSAGE] == 0:
            travel_mm = self.ride.model.suspension_deflection_m(states[0]) * 1e3
            frames.append(self.packer.pack(
                TRAVEL_MESSAGE, dict(zip(TRAVEL_SIGNALS, travel_mm.tolist(), strict=True)),
                timestamp=t_s, saturate=True).message)
        if frames:
            self.link.send(frames)

    def _cycle_kernel(self, kernel: plant_kernel.PlantCycle) -> None:
        """:meth:`cycle` in one call of the compiled kernel: the same substeps, outputs,
        filters and sensor readings (the same noise draws), then the same frames."""
        setup, k0 = self.setup, self.k
        n = min(self.substeps_per_cycle, setup.n_steps - k0)
        offset = self._chunk_offset(k0, n)
        rel = k0 - setup.n_lead
        sample = rel % setup.n_sub == 0
        row = kernel.cycle(offset, n, sample, keep=sample and rel >= 0)
        self.k = k0 + n
        if k0 < self.bus_from_k:
            return
        t_s = self.time_at(k0)
        frames: list[can.Message] = []
        if sample:
            frames += self._imu_frames(t_s, row[_ROW["imu_accel"]], row[_ROW["imu_rate"]])
            if rel % self.every[WHEEL_MESSAGE] == 0:
                wheel = row[_ROW["wheel"]].tolist()
                frames.append(self.packer.pack(
                    WHEEL_MESSAGE, dict(zip(WHEEL_SIGNALS, wheel, strict=True)),
                    timestamp=t_s, saturate=True).message)
        if rel % self.every[TRAVEL_MESSAGE] == 0:
            travel_mm = row[_ROW["travel_mm"]].tolist()
            frames.append(self.packer.pack(
                TRAVEL_MESSAGE, dict(zip(TRAVEL_SIGNALS, travel_mm, strict=True)),
                timestamp=t_s, saturate=True).message)
        if frames:
            self.link.send(frames)

    def _imu_frames(self, t_s: float, accel: np.ndarray, rate_radps: np.ndarray
                    ) -> list[can.Message]:
        rate_dps = rate_radps * DEG_PER_RAD
        return [
            self.packer.pack(IMU_ACCEL_MESSAGE,
                             dict(zip(ACCEL_SIGNALS, accel.tolist(), strict=True)),
                             timestamp=t_s, saturate=True).message,
            self.packer.pack(IMU_RATE_MESSAGE,
                             dict(zip(RATE_SIGNALS, rate_dps.tolist(), strict=True)),
                             timestamp=t_s, saturate=True).message,
        ]

    def _chunk_offset(self, k0: int, n: int) -> int:
        """Where substep ``k0`` lies in the precomputed chunk of road, speed, acceleration
        and pitch moment, which holds ``k0 .. k0 + n`` (made anew when it does not)."""
        c0 = self._chunk_k0
        if c0 < 0 or k0 + n + 1 > c0 + _CHUNK_SUBSTEPS + 1 or k0 < c0:
            c0 = self._chunk_k0 = k0
            k = np.arange(c0, c0 + _CHUNK_SUBSTEPS + 1)
            distance, speed, accel = self.setup.kinematics(k)
            self._chunk = (self.setup.road_under_wheels(distance), speed, accel,
                           self.setup.pitch_moment_nm(accel))
            if self.kernel is not None:
                self.kernel.set_chunk(*self._chunk)
        return k0 - c0

    def _kinematics(self, k0: int, n: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Road under the wheels (n + 1 rows), speed, acceleration and pitch moment for
        substeps ``k0 .. k0 + n``, from a precomputed chunk."""
        i = self._chunk_offset(k0, n)
        zr, speed, accel, moment = self._chunk
        return zr[i:i + n + 1], speed[i:i + n + 1], accel[i:i + n + 1], moment[i:i + n + 1]

    # -------------------------------------------------------------- record
    def imu_accel_so_far(self) -> np.ndarray | None:
        """(N, 3) the IMU accelerations sampled on the track so far (any thread: a copy of
        the chunk list, then one concatenation); None before the first."""
        if self.kernel is not None:
            return self.kernel.kept("imu_accel") if self.kernel.rows else None
        chunks = list(self._parts["imu_accel"])
        return np.concatenate(chunks) if chunks else None

    @property
    def samples_kept(self) -> int:
        """How many track samples the record holds so far."""
        return self.kernel.rows if self.kernel is not None else len(self._parts["qdd"])

    def heave_accel_since(self, start: int) -> np.ndarray:
        """(n,) the record's heave acceleration (m/s²) of track samples ``start`` on, without
        copying the whole record (an observer that reads it every few cycles)."""
        if self.kernel is None:
            parts = self._parts["qdd"][start:]
            return np.concatenate(parts)[:, 0] if parts else np.zeros(0)
        return self.kernel.kept_since("qdd", start)[:, 0]

    def record(self, meta: dict[str, object] | None = None) -> DriveRecord:
        """The track from time 0 as a :class:`DriveRecord` (as far as the plant got)."""
        if self.kernel is not None:
            rows = self.kernel.kept()
            parts = {n: self.kernel.field(rows, n) for n in (
                *OUTPUTS, "imu_accel", "imu_rate", "wheel", "cmd", "eff", "damper_force")}
        else:
            parts = {n: np.concatenate(p) if p else np.zeros((0,))
                     for n, p in self._parts.items()}
        if not len(parts["imu_accel"]):
            raise HilError("the plant stopped in its lead-in, before the track began: "
                           "no drive to report")
        out = {n: parts[n] for n in OUTPUTS}
        extras = {"damper_current_cmd_a": parts["cmd"], "damper_current_a": parts["eff"],
                  "damper_force_n": parts["damper_force"]}
        return drive_record(self.setup, self.ride.model, out, parts["imu_accel"],
                            parts["imu_rate"], parts["wheel"], extras=extras, meta=meta)
