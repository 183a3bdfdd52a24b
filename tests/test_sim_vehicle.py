"""Physics of the ride model: analytic transfer functions, natural frequencies, energy,
lift-off and the external damper-force input."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hil.sim.params import VehicleParams, load_vehicle
from hil.sim.vehicle import N_DOF, RideModel, natural_frequencies_hz, ride_matrices
from hil.units import GRAVITY_MPS2

H_S = 0.0005  # the simulator's default substep (2 kHz)
#: Every check on both plant paths: numpy and the compiled kernel (hil/sim/kernel.py).
pytestmark = pytest.mark.usefixtures("plant_kernel")


def symmetric_van(**changes: float) -> VehicleParams:
    """The van made symmetric front/rear (CoM mid-wheelbase, equal corners, no anti-roll
    bars): in-phase road input then excites pure heave, and each corner is a quarter car
    carrying a quarter of the sprung mass."""
    p = load_vehicle("lcf_van")
    c = dataclasses.replace(
        p,
        cg_behind_front_axle_m=p.wheelbase_m / 2,
        track_rear_m=p.track_front_m,
        spring_n_per_m=(150e3,) * 4,
        damper_ns_per_m=(8e3,) * 4,
        anti_roll_front_nm_per_rad=0.0,
        anti_roll_rear_nm_per_rad=0.0,
        unsprung_mass_kg=(175.0,) * 4,
        tyre_stiffness_n_per_m=(1.2e6,) * 4,
        tyre_damping_ns_per_m=(700.0,) * 4,
        bump_stop_clearance_m=(1.0,) * 4,
        rebound_clearance_m=(1.0,) * 4,
    )
    return dataclasses.replace(c, **changes)


def quarter_car_response(p: VehicleParams, f_hz: float) -> complex:
    """Analytic body-displacement / road-displacement transfer of a 2-DOF quarter car."""
    w = 2 * math.pi * f_hz
    ms, mu = p.sprung_mass_kg / 4, p.unsprung_mass_kg[0]
    ks, cs = p.spring_n_per_m[0], p.damper_ns_per_m[0]
    kt, ct = p.tyre_stiffness_n_per_m[0], p.tyre_damping_ns_per_m[0]
    susp = ks + 1j * w * cs
    a = np.array([[-(w**2) * ms + susp, -susp],
                  [-susp, -(w**2) * mu + susp + kt + 1j * w * ct]])
    rhs = np.array([0.0, kt + 1j * w * ct])
    return complex(np.linalg.solve(a, rhs)[0])


def drive_sinusoid(model: RideModel, amp_m: np.ndarray, f_hz: float, duration_s: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Road z = amp·sin(2πft) under each wheel; returns (t, states) at every substep."""
    n = round(duration_s / model.substep_s)
    t = np.arange(n + 1) * model.substep_s
    road = np.sin(2 * np.pi * f_hz * t)[:, None] * amp_m[None, :]
    return t, after_each(model, road)


def after_each(model: RideModel, road: np.ndarray, **inputs: np.ndarray) -> np.ndarray:
    """:meth:`RideModel.run` over the road: the start state, then the state after each
    substep (n + 1, 14)."""
    before, _ = model.run(road, **inputs)
    return np.vstack([before, model.x])


def fit_phasor(t: np.ndarray, y: np.ndarray, f_hz: float) -> complex:
    """Least-squares amplitude and phase of y ≈ Re(P·e^{jωt}) ... as a complex P (sin basis)."""
    w = 2 * math.pi * f_hz
    basis = np.column_stack([np.sin(w * t), np.cos(w * t)])
    (s, c), *_ = np.linalg.lstsq(basis, y, rcond=None)
    return complex(s, c)  # y = s·sin + c·cos = Im((s + jc)·e^{jωt}) for a unit sin input


@pytest.mark.parametrize("f_hz", [0.7, 1.5, 4.0, 10.0, 14.0, 20.0])
def test_heave_matches_the_analytic_quarter_car(f_hz: float) -> None:
    p = symmetric_van()
    model = RideModel(p, substep_s=H_S)
    amp = 0.002
    t, states = drive_sinusoid(model, np.full(4, amp), f_hz, duration_s=8.0)
    settled = t > 6.0
    measured = fit_phasor(t[settled], states[settled, 0], f_hz) / amp
    expected = quarter_car_response(p, f_hz)
    # First-order hold of a sinusoid at 2 kHz errs by ~(ωh)²/8 (4e-4 at 20 Hz).
    assert abs(measured) == pytest.approx(abs(expected), rel=1e-3)
    assert np.angle(measured) == pytest.approx(np.angle(expected), abs=2e-3)
    # Symmetric input excites no pitch or roll.
    assert np.max(np.abs(states[:, 1:3])) < 1e-12


@pytest.mark.parametrize("f_hz", [1.2, 6.0, 13.0])
def test_full_vehicle_matches_its_state_space_frequency_response(f_hz: float) -> None:
    """Left-wheels-only excitation of the real van (pitch, roll and heave coupled): the
    integrator reproduces the linear model's exact frequency response in every DOF."""
    p = load_vehicle("lcf_van")
    model = RideModel(p, substep_s=H_S)
    amp = np.array([0.002, 0.0, 0.002, 0.0])
    t, states = drive_sinusoid(model, amp, f_hz, duration_s=9.0)
    a, br, bw = model.matrices.state_space()
    w = 2 * math.pi * f_hz
    # Road z and its slope dz/dt (which drives tyre damping through the w inputs).
    b_eff = br @ amp + bw[:, 0:4] @ (1j * w * amp)
    x_hat = np.linalg.solve(1j * w * np.eye(14) - a, b_eff)
    settled = t > 7.0
    for dof in range(N_DOF):
        measured = fit_phasor(t[settled], states[settled, dof], f_hz)
        expected = x_hat[dof]
        scale = np.max(np.abs(x_hat[:N_DOF]))
        assert abs(measured - expected) < 2e-3 * scale, (dof, measured, expected)


def test_natural_frequencies_match_the_two_mass_solution() -> None:
    p = symmetric_van()
    ms, mu = p.sprung_mass_kg / 4, p.unsprung_mass_kg[0]
    ks, kt = p.spring_n_per_m[0], p.tyre_stiffness_n_per_m[0]
    # ms·mu·ω⁴ − (ms(ks+kt) + mu·ks)·ω² + ks·kt = 0
    b = ms * (ks + kt) + mu * ks
    disc = math.sqrt(b * b - 4 * ms * mu * ks * kt)
    body = math.sqrt((b - disc) / (2 * ms * mu)) / (2 * math.pi)
    hop = math.sqrt((b + disc) / (2 * ms * mu)) / (2 * math.pi)
    freqs = natural_frequencies_hz(p)
    assert np.min(np.abs(freqs - body)) < 1e-9 * body
    assert np.min(np.abs(freqs - hop)) < 1e-9 * hop
    # Sanity of the numbers themselves: a truck body near 1.5-2 Hz, wheel hop near 13 Hz.
    assert 1.4 < body < 2.2 and 11.0 < hop < 15.0


def test_undamped_free_vibration_oscillates_at_the_natural_frequency() -> None:
    p = symmetric_van(damper_ns_per_m=(0.0,) * 4, tyre_damping_ns_per_m=(0.0,) * 4)
    model = RideModel(p, substep_s=H_S)
    mu = p.unsprung_mass_kg[0]
    ks, kt = p.spring_n_per_m[0], p.tyre_stiffness_n_per_m[0]
    # Start in the body mode shape so only that mode rings.
    w2 = natural_frequencies_hz(p)[0] ** 2 * (2 * math.pi) ** 2
    wheel_ratio = ks / (ks + kt - mu * w2)
    model.x[0] = 0.01
    model.x[3:7] = 0.01 * wheel_ratio
    z = after_each(model, np.zeros((int(10.0 / H_S) + 1, 4)))[1:, 0]
    crossings = np.nonzero(np.diff(np.signbit(z)))[0]
    period_s = 2 * (crossings[-1] - crossings[0]) * H_S / (len(crossings) - 1)
    assert 1 / period_s == pytest.approx(natural_frequencies_hz(p)[0], rel=1e-3)


def test_damped_free_decay_only_loses_energy() -> None:
    p = load_vehicle("lcf_van")
    model = RideModel(p, substep_s=H_S)
    model.x[0], model.x[1], model.x[2] = 0.03, 0.01, -0.01  # 3 cm, ~0.6 degree each
    e = model.energy_j(after_each(model, np.zeros((int(6.0 / H_S) + 1, 4))))
    assert np.all(np.diff(e) <= 1e-12 * e[0])
    assert e[-1] < 1e-3 * e[0]


def _undamped_run(init: list[float], duration_s: float) -> tuple[np.ndarray, int]:
    p = load_vehicle("lcf_van")
    p = dataclasses.replace(p, damper_ns_per_m=(0.0,) * 4, tyre_damping_ns_per_m=(0.0,) * 4)
    model = RideModel(p, substep_s=H_S)
    model.x[: len(init)] = init
    before, inputs = model.run(np.zeros((int(duration_s / H_S) + 1, 4)))
    energy = model.energy_j(np.vstack([before, model.x]))
    return energy, int(np.sum(np.any(inputs[:, 9:] != 0.0, axis=1)))


def test_undamped_energy_does_not_drift() -> None:
    """Linear range: the exact discretisation conserves energy to round-off over 10 s."""
    energy, contact_steps = _undamped_run([0.01, 0.003, 0.0, 0.0, 0.001], 10.0)
    assert contact_steps == 0
    assert np.max(np.abs(energy - energy[0])) < 1e-9 * energy[0]


def test_undamped_energy_with_lift_off_stays_bounded() -> None:
    """Large oscillation: tyres leave the road hundreds of times; the trapezoidal contact
    correction keeps the energy error below 2e-4 of the total over 10 s (holding the
    contact force over each step instead would gain or lose energy at every landing)."""
    energy, contact_steps = _undamped_run([0.02, 0.01, 0.0, 0.0, 0.005], 10.0)
    assert contact_steps > 100
    assert np.max(np.abs(energy - energy[0])) < 2e-4 * energy[0]


def test_equilibrium_is_at_rest_and_static_loads_carry_the_weight() -> None:
    p = load_vehicle("lcf_van", total_mass_kg=9000)
    model = RideModel(p, substep_s=H_S)
    model.run(np.zeros((2001, 4)))
    assert np.max(np.abs(model.x)) == 0.0
    assert sum(p.static_tyre_load_n()) == pytest.approx(p.total_mass_kg * GRAVITY_MPS2, rel=1e-12)


def test_tyre_lifts_off_and_never_pulls() -> None:
    """A wheel over a 15 cm drop loses contact (zero load, never negative) and lands again."""
    p = load_vehicle("lcf_van")
    model = RideModel(p, substep_s=H_S)
    n = int(1.5 / H_S)
    road = np.zeros((n + 1, 4))
    road[200:, 0] = -0.15  # FL drops into a deep hole after 0.1 s
    before, inputs = model.run(road)
    after = np.vstack([before[1:], model.x])
    loads = model.tyre_load_n(after, road[1:], inputs)
    assert np.all(loads >= 0.0)
    airborne = loads[:, 0] == 0.0
    assert 0.02 < airborne.mean() * 1.5 < 0.5  # in the air for 20-500 ms
    assert loads[-1, 0] > 0.5 * p.static_tyre_load_n()[0]  # landed and carrying again
    # And it stays on the road once it has landed.
    assert not airborne[-200:].any()


def _deepest_compression_m(p: VehicleParams) -> float:
    model = RideModel(p, substep_s=H_S)
    n = int(1.0 / H_S)
    road = np.zeros((n + 1, 4))
    road[:, 2] = road[:, 3] = np.clip((np.arange(n + 1) - 100) / 100, 0, 1) * 0.15
    # The rear axle climbs a 15 cm ramp in 50 ms.
    return float(np.max(-model.suspension_deflection_m(after_each(model, road)[1:])[:, 2]))


def test_bump_stop_limits_compression() -> None:
    p = load_vehicle("lcf_van", total_mass_kg=9000)
    with_stop = _deepest_compression_m(p)
    without = _deepest_compression_m(dataclasses.replace(p, bump_stop_n_per_m=0.0))
    assert with_stop > p.bump_stop_clearance_m[2]  # it reached the stop
    assert without > with_stop + 0.02  # and the stop took at least 2 cm off the travel


def test_external_damper_force_lifts_the_body_by_force_over_spring_rate() -> None:
    p = symmetric_van()
    model = RideModel(p, substep_s=H_S)
    force = np.full(4, 1500.0)  # N, extension on every corner
    model.run(np.zeros((int(8.0 / H_S) + 1, 4)), external_force_n=force)
    assert model.x[0] == pytest.approx(force[0] / p.spring_n_per_m[0], rel=1e-6)
    assert np.max(np.abs(model.x[3:7])) < 1e-9  # the tyres carry the same load as before


def test_deflection_matrix_signs() -> None:
    """Body up or wheel down extends a corner; nose-down pitch compresses the front."""
    m = ride_matrices(load_vehicle("lcf_van"))
    d = m.deflection
    assert np.all(d[:, 0] == 1.0)
    assert np.all(d[:2, 1] < 0) and np.all(d[2:, 1] > 0)
    assert d[0, 2] > 0 and d[1, 2] < 0  # roll left-up extends the left corners
    assert np.array_equal(d[:, 3:], -np.eye(4))


def test_anti_roll_bar_adds_its_stiffness_to_body_roll() -> None:
    """Static roll stiffness of the body (wheels held) grows by exactly the bar's k_arb."""
    p = load_vehicle("lcf_van")
    without = dataclasses.replace(p, anti_roll_front_nm_per_rad=0.0)
    k = ride_matrices(p).stiffness
    k0 = ride_matrices(without).stiffness
    assert k[2, 2] - k0[2, 2] == pytest.approx(p.anti_roll_front_nm_per_rad, rel=1e-12)
    # Springs alone: k_s·t²/2 per axle.
    springs = (p.spring_n_per_m[0] * p.track_front_m**2 / 2
               + p.spring_n_per_m[2] * p.track_rear_m**2 / 2)
    assert k0[2, 2] == pytest.approx(springs, rel=1e-12)


def test_pitch_moment_gives_the_static_pitch_angle() -> None:
    """A constant pitch moment M settles at theta = M / K_pitch of the suspension in series
    with the tyres (wheels free), and nowhere else."""
    p = load_vehicle("lcf_van")
    model = RideModel(p, substep_s=H_S)
    moment = 20000.0  # N·m, nose down
    n = int(10.0 / H_S)
    model.run(np.zeros((n + 1, 4)), pitch_moment_nm=np.full(n, moment))
    k = ride_matrices(p).stiffness
    static = np.linalg.solve(k, np.array([0, moment, 0, 0, 0, 0, 0]))
    np.testing.assert_allclose(model.x[:N_DOF], static, rtol=1e-6, atol=1e-12)
    assert model.x[1] > 0  # nose down
