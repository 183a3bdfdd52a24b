"""The ECU's control cycle: ``EcuController.step(now_s, inputs) -> EcuCycle``, no I/O.

Per cycle: the IMU frames that arrived are placed on the IMU's sample grid by their alive
counter (the daemon's :class:`~hil.node.align.ImuAligner`) and integrated to corner body
velocities; the two newest SuspensionTravel frames give the dampers' relative velocity (the
newest also the travel the stop guard needs); the mode logic decides from the inputs' health
what may run; in preview the event law's level follows the predictions
(:mod:`sim_ecu.events`); the control law turns all that into four coil currents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.canbus.bus_facts import FaultBit
from hil.node.align import ImuAligner
from hil.sim.mr_damper import MRDamperParams
from sim_ecu.axle import AxlePreview
from sim_ecu.control import N_CORNERS, ControlConfig, StopClearance, currents_for
from sim_ecu.estimator import BodyVelocityEstimator, EstimatorConfig
from sim_ecu.events import EventLevel
from sim_ecu.inputs import EcuInputs
from sim_ecu.modes import DamperMode, ModeConfig, ModeManager

#: A lost IMU sample the alive counter allows is interpolated (as the daemon does).
MAX_IMU_FILL = 1


@dataclass(frozen=True)
class EcuCycle:
    time_s: float
    mode: DamperMode
    faults: frozenset[FaultBit]
    changed: bool
    currents_a: np.ndarray  # (4,) FL, FR, RL, RR
    body_velocity_mps: np.ndarray  # (4,)
    relative_velocity_mps: np.ndarray  # (4,), extension positive
    preview_db: np.ndarray | None  # the energies the law used (preview only)


class EcuController:
    def __init__(self, control: ControlConfig, modes: ModeConfig, damper: MRDamperParams,
                 estimator: EstimatorConfig, clearance: StopClearance | None = None) -> None:
        self.control = control
        self.clearance = clearance
        self.events = EventLevel(control)
        # the wheelbase from the corners' positions (front x positive)
        self.axle = AxlePreview(estimator.corner_x_m[0] - estimator.corner_x_m[2])
        self.travel_m: np.ndarray | None = None
        self.damper = damper
        self.modes = ModeManager(modes)
        self.aligner = ImuAligner(MAX_IMU_FILL)
        self.estimator = BodyVelocityEstimator(estimator)
        self.body_velocity_mps = np.zeros(N_CORNERS)
        self.relative_velocity_mps = np.zeros(N_CORNERS)
        self.cycles = 0
        self.imu_restarts = 0

    def step(self, now_s: float, inputs: EcuInputs) -> EcuCycle:
        self.cycles += 1
        samples = self.aligner.feed(inputs.imu.imu_accel, inputs.imu.imu_rate)
        if samples.discontinuity:  # the integral's history is gone: start it again
            self.estimator.reset()
            self.imu_restarts += 1
        if len(samples.accel_mps2):
            self.body_velocity_mps = self.estimator.push(samples.accel_mps2,
                                                         samples.rate_radps)[-1]
        if len(inputs.travel) == 2:
            old, new = inputs.travel
            dt_s = new.frame_time_s - old.frame_time_s
            if dt_s > 0:
                v = (new.travel_m - old.travel_m) / dt_s
                self.relative_velocity_mps = np.where(np.isfinite(v), v, 0.0)
        if inputs.travel:
            self.travel_m = inputs.travel[-1].travel_m
            wheel = inputs.imu.wheel_latest
            speed = float(np.mean(wheel[1])) if wheel is not None else None
            self.axle.push(inputs.travel[-1].received_s, self.travel_m,
                           self.relative_velocity_mps, speed)
        decision = self.modes.step(now_s, inputs.health)
        energy = None
        level = None
        if decision.mode is DamperMode.PREVIEW and inputs.prediction is not None:
            energy = inputs.prediction.energy_db
            if self.control.preview_law in ("event", "axle"):
                level = self.events.update(now_s, energy)
        rear_view = release_view = None
        if energy is not None and self.control.preview_law == "axle":
            rear_view = self.axle.rear_view(now_s, self.control.axle_lead_s,
                                            self.control.axle_window_s)
            if self.control.axle_release_m > 0:
                release_view = self.axle.rear_view(now_s, self.control.axle_release_lead_s)
        currents = currents_for(decision.mode, self.control, self.damper,
                                self.body_velocity_mps, self.relative_velocity_mps, energy,
                                event_level=level, travel_m=self.travel_m,
                                clearance=self.clearance, rear_view=rear_view,
                                release_view=release_view)
        return EcuCycle(now_s, decision.mode, decision.faults, decision.changed, currents,
                        self.body_velocity_mps.copy(), self.relative_velocity_mps.copy(),
                        energy)
