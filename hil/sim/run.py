"""Run a scenario: road, speed, vehicle and sensors in, a :class:`DriveRecord` out."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hil.drive import DriveEvent, DriveRecord
from hil.sim.params import load_vehicle
from hil.sim.road import RoadProfile
from hil.sim.scenario import Scenario
from hil.sim.sensors import imu_kinematics, imu_lowpass, imu_readout, measure_wheel_speeds
from hil.sim.vehicle import N_DOF, RideModel

GENERATOR = "hil.sim 1"
#: Road beyond the last position the front axle reaches, so interpolation never runs out.
_ROAD_MARGIN_M = 10.0


def simulate(
    scenario: Scenario,
    progress: Callable[[float], None] | None = None,
) -> DriveRecord:
    """Simulate one run; the same scenario (and seed) gives the same record, bit for bit.

    Time 0 is when the front axle is at road position 0 of the scenario; the vehicle drives
    ``lead_in_s`` before that at the initial speed so start-up transients have died out.
    ``progress`` is called with the fraction done.
    """
    params = load_vehicle(
        scenario.vehicle, total_mass_kg=scenario.total_mass_kg, payload_kg=scenario.payload_kg
    )
    n_sub = round(scenario.substep_hz / scenario.sample_rate_hz)
    h = 1.0 / scenario.substep_hz
    duration = scenario.run_duration_s()
    n_out = round(duration * scenario.sample_rate_hz)
    n_lead = round(scenario.lead_in_s * scenario.sample_rate_hz) * n_sub
    n_steps = n_lead + n_out * n_sub
    t = (np.arange(n_steps + 1) - n_lead) * h

    v0 = scenario.speed.speed_mps(np.array([0.0]))[0]
    distance = np.where(t < 0, v0 * t, scenario.speed.distance_m(np.maximum(t, 0.0)))
    speed = np.where(t < 0, v0, scenario.speed.speed_mps(np.maximum(t, 0.0)))
    accel = np.where(t < 0, 0.0, scenario.speed.accel_mps2(np.maximum(t, 0.0)))

    # Road coordinates: the rear axle starts on the road at 0 when the lead-in begins.
    offset = params.wheelbase_m + v0 * scenario.lead_in_s
    road_length = offset + max(float(distance[-1]), scenario.road_length_m or 0.0) + _ROAD_MARGIN_M
    shifted = [
        type(ob)(**{**ob.__dict__, "position_m": ob.position_m + offset})
        for ob in scenario.obstacles
    ]
    road = RoadProfile.build(
        road_length,
        road_class=scenario.road_class,
        seed=scenario.seed,
        obstacles=shifted,
        dx_m=scenario.dx_m,
        track_width_m=(params.track_front_m + params.track_rear_m) / 2,
        coherence_a=scenario.coherence_a,
        contact_length_m=scenario.contact_length_m,
    )
    front = offset + distance
    fl, fr = road.height_m(front)
    rl, rr = road.height_m(front - params.wheelbase_m)
    zr = np.column_stack([fl, fr, rl, rr])
    # Longitudinal acceleration pitches the body: m·a·h about the ground (no anti-dive).
    pitch_moment = -params.sprung_mass_kg * accel * params.cg_height_m

    model = RideModel(params, substep_s=h)
    states = np.empty((n_steps + 1, 14))
    inputs = np.empty((n_steps + 1, 17))
    states[0] = model.x
    chunk = max(n_steps // 100, 1)
    for k in range(n_steps):
        inputs[k] = model.substep(zr[k], zr[k + 1], None, pitch_moment[k])
        states[k + 1] = model.x
        if progress is not None and k % chunk == 0:
            progress(k / n_steps)
    inputs[n_steps] = inputs[n_steps - 1]
    if progress is not None:
        progress(1.0)

    qdd = model.accelerations(states, zr, inputs)
    cfg = scenario.sensors
    mount = np.array(cfg.imu_position_m)
    offset_from_cg = np.array([
        mount[0] + params.cg_behind_front_axle_m,
        mount[1],
        mount[2] - params.cg_height_m,
    ])
    force, rate = imu_kinematics(
        offset_from_cg_m=offset_from_cg,
        heave_accel_mps2=qdd[:, 0],
        pitch_rad=states[:, 1],
        roll_rad=states[:, 2],
        pitch_rate_radps=states[:, N_DOF + 1],
        roll_rate_radps=states[:, N_DOF + 2],
        pitch_accel_radps2=qdd[:, 1],
        roll_accel_radps2=qdd[:, 2],
        longitudinal_accel_mps2=accel,
    )
    force, rate = imu_lowpass(force, rate, scenario.substep_hz, cfg)

    out = slice(n_lead, n_steps, n_sub)  # output samples: t = 0, 1/fs, ...
    rng = np.random.default_rng([scenario.seed, 0x5E7])
    imu_accel, imu_rate = imu_readout(force[out], rate[out], cfg, rng)
    tyre_load = model.tyre_load_n(states[out], zr[out], inputs[out])
    static = np.array(params.static_tyre_load_n())
    wheel_speed = measure_wheel_speeds(
        speed[out], tyre_load - static, np.array(params.tyre_stiffness_n_per_m),
        params.rolling_radius_m, cfg, rng,
    )
    x_out = states[out]
    time_s = np.arange(n_out) / scenario.sample_rate_hz

    return DriveRecord(
        sample_rate_hz=scenario.sample_rate_hz,
        time_s=time_s,
        imu_accel_mps2=imu_accel,
        imu_rate_radps=imu_rate,
        wheel_speed_mps=wheel_speed,
        vehicle_speed_mps=speed[out].copy(),
        heave_accel_mps2=qdd[out, 0].copy(),
        pitch_rate_radps=x_out[:, N_DOF + 1].copy(),
        roll_rate_radps=x_out[:, N_DOF + 2].copy(),
        events=_events(scenario, params.wheelbase_m, duration),
        extras={
            "road_height_m": zr[out].copy(),
            "suspension_travel_m": model.suspension_deflection_m(x_out),
            "tyre_load_n": tyre_load,
            "passive_damper_force_n": model.passive_damper_force_n(x_out),
            "body_heave_m": x_out[:, 0].copy(),
            "body_pitch_rad": x_out[:, 1].copy(),
            "body_roll_rad": x_out[:, 2].copy(),
            "wheel_travel_m": x_out[:, 3:N_DOF].copy(),
        },
        meta={
            "source": "simulator",
            "generator": GENERATOR,
            "scenario": scenario.as_dict(),
            "vehicle": params.as_dict(),
            "ride_frequencies_hz": params.ride_frequencies_hz(),
            "imu_offset_from_cg_m": offset_from_cg.tolist(),
            "truth_channels": "heave_accel_mps2, pitch_rate_radps and roll_rate_radps are the "
            "noise-free motion of the sprung centre of mass; imu_* are the sensor's readings",
            "wheel_speed_model": "vehicle speed scaled by the rolling-radius change of each "
            "tyre's dynamic deflection; no slip",
        },
    )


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
