"""Run a scenario: road, speed, vehicle and sensors in, a :class:`DriveRecord` out."""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hil.drive import DriveEvent, DriveRecord
from hil.errors import HilError
from hil.sim.params import VehicleParams, builtin_vehicles, load_vehicle, vehicle_path
from hil.sim.road import RoadProfile
from hil.sim.scenario import Scenario
from hil.sim.sensors import (
    StreamingLowpass,
    imu_kinematics,
    imu_offset_from_cg_m,
    imu_readout,
    measure_wheel_speeds,
)
from hil.sim.vehicle import N_DOF, RideModel

GENERATOR = "hil.sim 1"
#: Road beyond the last position the front axle reaches, so interpolation never runs out.
_ROAD_MARGIN_M = 10.0


@dataclasses.dataclass(frozen=True)
class DriveSetup:
    """A scenario made ready to integrate: the vehicle, the road under the wheels and the
    speed profile on the substep grid (substep ``k``; ``k = n_lead`` is time 0)."""

    scenario: Scenario
    params: VehicleParams
    n_sub: int  # substeps per output sample
    h: float  # substep (s)
    n_lead: int  # lead-in substeps before time 0
    n_out: int  # output samples
    road: RoadProfile
    road_offset_m: float
    imu_offset_from_cg_m: np.ndarray

    @property
    def n_steps(self) -> int:
        return self.n_lead + self.n_out * self.n_sub

    def kinematics(self, k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance, speed and acceleration at substeps ``k`` (constant speed before 0)."""
        speed_profile = self.scenario.speed
        v0 = float(speed_profile.speed_mps(np.array([0.0]))[0])
        t = (k - self.n_lead) * self.h
        after = np.maximum(t, 0.0)
        distance = np.where(t < 0, v0 * t, speed_profile.distance_m(after))
        speed = np.where(t < 0, v0, speed_profile.speed_mps(after))
        accel = np.where(t < 0, 0.0, speed_profile.accel_mps2(after))
        return distance, speed, accel

    def road_under_wheels(self, distance: np.ndarray) -> np.ndarray:
        front = self.road_offset_m + distance
        fl, fr = self.road.height_m(front)
        rl, rr = self.road.height_m(front - self.params.wheelbase_m)
        return np.column_stack([fl, fr, rl, rr])

    def pitch_moment_nm(self, accel_mps2: np.ndarray) -> np.ndarray:
        """Longitudinal acceleration pitches the body: m·a·h about the ground (no anti-dive)."""
        return -self.params.sprung_mass_kg * accel_mps2 * self.params.cg_height_m


def prepare(scenario: Scenario) -> DriveSetup:
    params = load_vehicle(
        scenario.vehicle, total_mass_kg=scenario.total_mass_kg, payload_kg=scenario.payload_kg
    )
    n_sub = round(scenario.substep_hz / scenario.sample_rate_hz)
    duration = scenario.run_duration_s()
    n_out = round(duration * scenario.sample_rate_hz)
    if n_out < 1:
        raise HilError(f"{scenario.source or scenario.name}: duration {duration:g} s is shorter "
                       f"than one sample at {scenario.sample_rate_hz:g} Hz")
    n_lead = round(scenario.lead_in_s * scenario.sample_rate_hz) * n_sub
    setup = DriveSetup(scenario, params, n_sub, 1.0 / scenario.substep_hz, n_lead, n_out,
                       road=None, road_offset_m=0.0,  # type: ignore[arg-type]
                       imu_offset_from_cg_m=imu_offset_from_cg_m(
                           params, scenario.sensors.imu_position_m))
    last_distance = float(setup.kinematics(np.array([setup.n_steps]))[0][0])
    road, offset = _build_road(scenario, params, last_distance)
    return dataclasses.replace(setup, road=road, road_offset_m=offset)


def simulate(
    scenario: Scenario,
    progress: Callable[[float], None] | None = None,
    chunk_substeps: int = 20_000,
    keep_state: bool = False,
) -> DriveRecord:
    """Simulate one run; the same scenario (and seed) gives the same record, bit for bit,
    with the same numpy and scipy builds.

    Time 0 is when the front axle is at road position 0 of the scenario; the vehicle drives
    ``lead_in_s`` before that at the initial speed so start-up transients have died out.
    The integration runs in chunks of ``chunk_substeps`` and keeps only output-rate samples,
    so memory grows with the output, not with the 2 kHz substeps. ``progress`` is called
    with the fraction done. ``keep_state`` adds the full plant state at each sample to the
    record's extras as ``state`` (N, 14): what hil.model.ceiling re-runs the plant from.
    """
    setup = prepare(scenario)
    params, n_sub, n_lead, n_steps = setup.params, setup.n_sub, setup.n_lead, setup.n_steps
    cfg = scenario.sensors
    force_filter = StreamingLowpass(scenario.substep_hz, cfg.bandwidth_hz)
    rate_filter = StreamingLowpass(scenario.substep_hz, cfg.bandwidth_hz)
    model = RideModel(params, substep_s=setup.h)
    parts: dict[str, list[np.ndarray]] = {name: [] for name in OUTPUTS}

    for k0 in range(0, n_steps, chunk_substeps):
        k1 = min(k0 + chunk_substeps, n_steps)
        k = np.arange(k0, k1 + 1)
        distance, speed, accel = setup.kinematics(k)
        zr = setup.road_under_wheels(distance)
        pitch_moment = setup.pitch_moment_nm(accel)
        n = k1 - k0
        states, inputs = model.run(zr, pitch_moment)
        outputs = output_samples(setup, model, states, inputs, zr[:n], speed[:n], accel[:n])
        force, rate = force_filter(outputs["force"]), rate_filter(outputs["rate"])
        outputs.update(force=force, rate=rate)
        keep = (k[:n] >= n_lead) & ((k[:n] - n_lead) % n_sub == 0)
        for name, arr in outputs.items():
            parts[name].append(arr[keep])
        if progress is not None:
            progress(k1 / n_steps)

    out = {name: np.concatenate(arrs) for name, arrs in parts.items()}
    rng = np.random.default_rng([scenario.seed, 0x5E7])
    imu_accel, imu_rate = imu_readout(out["force"], out["rate"], cfg, rng)
    tyre_load = model.tyre_load_n(out["x"], out["zr"], out["w"])
    static = np.array(params.static_tyre_load_n())
    wheel_speed = measure_wheel_speeds(
        out["speed"], tyre_load - static, np.array(params.tyre_stiffness_n_per_m),
        params.rolling_radius_m, cfg, rng,
    )
    return drive_record(setup, model, out, imu_accel, imu_rate, wheel_speed,
                        extras={"state": out["x"].copy()} if keep_state else None)


#: The per-substep outputs a run keeps at its sample rate.
OUTPUTS = ("x", "zr", "w", "qdd", "speed", "force", "rate")


def output_samples(setup: DriveSetup, model: RideModel, states: np.ndarray, inputs: np.ndarray,
                   zr: np.ndarray, speed: np.ndarray, accel: np.ndarray
                   ) -> dict[str, np.ndarray]:
    """Outputs at the start of each substep, with the contact forces of that instant; the
    IMU's specific force and rate before its low-pass."""
    inputs = model.output_inputs(inputs, states, zr)
    qdd = model.accelerations(states, zr, inputs)
    force, rate = imu_kinematics(
        offset_from_cg_m=setup.imu_offset_from_cg_m,
        heave_accel_mps2=qdd[:, 0],
        pitch_rad=states[:, 1],
        roll_rad=states[:, 2],
        pitch_rate_radps=states[:, N_DOF + 1],
        roll_rate_radps=states[:, N_DOF + 2],
        pitch_accel_radps2=qdd[:, 1],
        roll_accel_radps2=qdd[:, 2],
        longitudinal_accel_mps2=accel,
    )
    return {"x": states, "zr": zr, "w": inputs, "qdd": qdd, "speed": speed, "force": force,
            "rate": rate}


def drive_record(setup: DriveSetup, model: RideModel, out: dict[str, np.ndarray],
                 imu_accel: np.ndarray, imu_rate: np.ndarray, wheel_speed: np.ndarray,
                 extras: dict[str, np.ndarray] | None = None,
                 meta: dict[str, object] | None = None) -> DriveRecord:
    """The record of a run from its kept outputs (:data:`OUTPUTS`) and sensor readings."""
    scenario, params = setup.scenario, setup.params
    x_out, zr_out, w_out, qdd = out["x"], out["zr"], out["w"], out["qdd"]
    scenario_meta = scenario.as_dict()
    scenario_meta["vehicle"] = _vehicle_label(scenario.vehicle)
    return DriveRecord(
        sample_rate_hz=scenario.sample_rate_hz,
        time_s=np.arange(len(x_out)) / scenario.sample_rate_hz,
        imu_accel_mps2=imu_accel,
        imu_rate_radps=imu_rate,
        wheel_speed_mps=wheel_speed,
        vehicle_speed_mps=out["speed"],
        heave_accel_mps2=qdd[:, 0].copy(),
        pitch_rate_radps=x_out[:, N_DOF + 1].copy(),
        roll_rate_radps=x_out[:, N_DOF + 2].copy(),
        events=_events(scenario, params.wheelbase_m, len(x_out) / scenario.sample_rate_hz),
        extras={
            "road_height_m": zr_out,
            "suspension_travel_m": model.suspension_deflection_m(x_out),
            "tyre_load_n": model.tyre_load_n(x_out, zr_out, w_out),
            "passive_damper_force_n": model.passive_damper_force_n(x_out),
            "body_heave_m": x_out[:, 0].copy(),
            "body_pitch_rad": x_out[:, 1].copy(),
            "body_roll_rad": x_out[:, 2].copy(),
            "wheel_travel_m": x_out[:, 3:N_DOF].copy(),
            **(extras or {}),
        },
        meta={
            "source": "simulator",
            "generator": GENERATOR,
            "scenario": scenario_meta,
            "vehicle": params.as_dict(),
            "vehicle_file_sha256": _vehicle_sha256(scenario.vehicle),
            "ride_frequencies_hz": params.ride_frequencies_hz(),
            "imu_offset_from_cg_m": setup.imu_offset_from_cg_m.tolist(),
            "truth_channels": "heave_accel_mps2, pitch_rate_radps and roll_rate_radps are the "
            "noise-free motion of the sprung centre of mass; imu_* are the sensor's readings",
            "wheel_speed_model": "vehicle speed scaled by the rolling-radius change of each "
            "tyre's dynamic deflection; no slip",
            **(meta or {}),
        },
    )


def _build_road(scenario: Scenario, params: VehicleParams, last_distance_m: float
                ) -> tuple[RoadProfile, float]:
    """The road in road coordinates: the rear axle starts at 0 when the lead-in begins."""
    v0 = float(scenario.speed.speed_mps(np.array([0.0]))[0])
    offset = params.wheelbase_m + v0 * scenario.lead_in_s
    furthest = max([last_distance_m, scenario.road_length_m or 0.0]
                   + [ob.end_m for ob in scenario.obstacles])
    shifted = [dataclasses.replace(ob, position_m=ob.position_m + offset)
               for ob in scenario.obstacles]
    try:
        road = RoadProfile.build(
            offset + furthest + _ROAD_MARGIN_M,
            road_class=scenario.road_class,
            seed=scenario.seed,
            obstacles=shifted,
            dx_m=scenario.dx_m,
            track_width_m=(params.track_front_m + params.track_rear_m) / 2,
            coherence_a=scenario.coherence_a,
            contact_length_m=scenario.contact_length_m,
        )
    except ValueError as exc:
        raise HilError(f"{scenario.source or scenario.name}: road: {exc}") from None
    return road, offset


def _vehicle_label(vehicle: str) -> str:
    """A built-in name as is; a file by its name only, so the record does not depend on the
    directory the scenario was run from (its contents are hashed alongside)."""
    return vehicle if vehicle in builtin_vehicles() else Path(vehicle).name


def _vehicle_sha256(vehicle: str) -> str:
    return hashlib.sha256(vehicle_path(vehicle).read_bytes()).hexdigest()


def _events(scenario: Scenario, wheelbase_m: float, duration_s: float) -> list[DriveEvent]:
    """Front- and rear-axle arrival at each obstacle, per track, within the run."""
    events = []
    for ob in scenario.obstacles:
        tracks = {"left": ob.position_m, "right": ob.position_m + ob.stagger_m}
        if ob.side == "both" and ob.stagger_m == 0:
            tracks = {"both": ob.position_m}
        elif ob.side != "both":
            tracks = {ob.side: ob.position_m}
        sign = -1.0 if ob.kind == "pothole" else 1.0
        for side, position in tracks.items():
            for axle, where in (("front", position), ("rear", position + wheelbase_m)):
                t = scenario.speed.time_at_distance_s(where, horizon_s=duration_s)
                if t is not None:
                    events.append(DriveEvent(time_s=round(t, 6), kind=ob.kind, side=side,
                                             height_m=sign * ob.height_m, axle=axle))
    return sorted(events, key=lambda e: (e.time_s, e.axle, e.side))
