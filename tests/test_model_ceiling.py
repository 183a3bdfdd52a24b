"""The causal ceiling: the plant re-run from the true state on the road already passed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hil.model.ceiling import CeilingConfig, ceiling_energy, rerun_modes
from hil.model.evaluate import causal_band_energy
from hil.model.features import FeatureConfig, from_model_space, input_modes, power_map
from hil.model.scores import scores_si
from hil.sim.run import prepare, simulate
from hil.sim.scenario import load_scenario
from hil.sim.vehicle import RideModel
from hil.spectral.targets import future_band_energy


@pytest.fixture(scope="module")
def run():
    """A Track-B-like development run: smooth road, bilateral 12 cm bumps and pits."""
    scenario = load_scenario("dev_proving").with_overrides(speed_kmh=30, duration_s=20)
    return scenario, prepare(scenario), simulate(scenario, keep_state=True)


def test_substep_many_is_substep_for_every_state() -> None:
    scenario = load_scenario("dev_proving")
    setup = prepare(scenario)
    rng = np.random.default_rng(0)
    x0 = rng.normal(0, 0.05, (6, 14))
    zr0, zr1 = rng.normal(0, 0.05, (6, 4)), rng.normal(0, 0.05, (6, 4))
    zr1[0] += 0.2  # tyre lift-off and stops in some rows
    many = RideModel(setup.params, substep_s=setup.h)
    x_many, w_many = many.substep_many(x0, zr0, zr1, np.full(6, 50.0))
    for r in range(6):
        one = RideModel(setup.params, substep_s=setup.h)
        one.x = x0[r].copy()
        w = one.substep(zr0[r], zr1[r], None, 50.0)
        np.testing.assert_allclose(x_many[r], one.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(w_many[r], w, rtol=0, atol=1e-9)


def test_rerun_with_the_whole_road_is_the_run_itself(run) -> None:
    """With the road ahead known (not causal), the re-run is the simulation bit for bit:
    the ceiling starts from the right state and records the same channels."""
    _, setup, record = run
    config = CeilingConfig()
    rows = np.array([2000, 3100, 4444])
    model = RideModel(setup.params, substep_s=setup.h)
    future = rerun_modes(setup, model, record.extras["state"][rows], rows, config, np.inf)
    idx = rows[:, None] + np.arange(1, future.shape[-1] + 1)
    truth = record.modes()[:, idx].transpose(1, 0, 2)
    np.testing.assert_allclose(future, truth, rtol=0, atol=1e-9)


def test_the_ceiling_is_causal(run) -> None:
    """A bump put anywhere beyond the front axle's position at t changes nothing the
    ceiling predicts at t; a ceiling that saw 2 m further would change."""
    _, setup, record = run
    rows = np.arange(2500, 6000, 500)
    config = CeilingConfig(chunk_rows=4)
    base = ceiling_energy(setup, record.extras["state"], record.modes(), rows, config)
    front_m = setup.road_offset_m + setup.kinematics(setup.n_lead + rows * setup.n_sub)[0]
    for i, r in enumerate(rows):
        road = setup.road
        ahead = road.x_m > front_m[i] + 1e-6
        bump = 0.1 * ahead * (road.x_m < front_m[i] + 1.5)  # just beyond the front axle
        moved = dataclasses.replace(setup, road=dataclasses.replace(
            road, left_m=road.left_m + bump, right_m=road.right_m + bump))
        one = np.array([r])
        now = ceiling_energy(moved, record.extras["state"], record.modes(), one, config)
        np.testing.assert_allclose(now[0], base[i], rtol=1e-9, atol=1e-20)  # round-off
        leaky = ceiling_energy(moved, record.extras["state"], record.modes(), one, config,
                               preview_m=2.0)
        assert np.abs(leaky[0] - base[i]).max() > 1e-3


def test_the_ceiling_beats_persistence_on_a_track_b_like_road(run) -> None:
    _, setup, record = run
    fs = record.sample_rate_hz
    target = future_band_energy(record.modes(), sample_rate_hz=fs)
    features = FeatureConfig()
    rows = np.nonzero(target.valid)[0]
    rows = rows[rows >= features.history_samples][::25]
    truth = target.energy[rows].astype(np.float64)
    ceiling = ceiling_energy(setup, record.extras["state"], record.modes(), rows)
    power = power_map(input_modes(record.imu_accel_mps2, record.imu_rate_radps, features),
                      features)
    persistence = from_model_space(
        causal_band_energy(power, round(0.5 * fs), features)[rows].astype(np.float64))
    c, p = scores_si(ceiling, truth), scores_si(persistence, truth)
    # Measured when written: ceiling 0.73 / 0.90, persistence 0.40 / 0.46 (log / linear).
    for space in ("log_floor", "linear"):
        assert np.nanmean(c[space]) > np.nanmean(p[space]) + 0.2
    # Heave and pitch 3-20 Hz: the ceiling is close to the truth itself.
    assert np.nanmin(c["linear"][[1, 2, 3, 5, 6, 7]]) > 0.8
