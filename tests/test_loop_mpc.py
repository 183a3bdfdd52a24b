"""The clairvoyant (NON-CAUSAL) model-predictive controller: its simulation ahead is the
plant's own, with skyhook as its only plan it is the ECU's skyhook run, and on a short
development run it does no worse than skyhook in its own cost."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hil.clock import ManualClock
from hil.harness.loop.closed_loop import StampedVirtualBus, run_case
from hil.harness.loop.mpc import MpcConfig, Planner, run_cost
from hil.harness.loop.plant import PlantNode
from hil.harness.loop.sweep import dev_cases
from hil.sim.mr_damper import MRDamperParams
from hil.sim.run import prepare
from sim_ecu.control import ControlConfig
from tests.ecu_traffic import CODEC


def dev_case(index: int, duration_s: float, controller: str):
    """One development case (dev_rough / dev_proving at 25 / 50 km/h), cut short."""
    case = dev_cases()[index]
    return dataclasses.replace(case, controller=controller,
                               scenario=case.scenario.with_overrides(duration_s=duration_s))


def test_the_plans_hold_each_action_then_leave_it_to_skyhook():
    cfg = MpcConfig(levels_a=(0.0, 2.0), holds=(1, 4), period_s=0.02, horizon_s=0.1,
                    per_corner=False)
    plans = cfg.plans()
    assert plans.shape == (1 + (3**2 - 1) * 2, 20, 4)
    assert np.isnan(plans[0]).all()
    assert not np.isnan(plans[1:, 0]).all(axis=1).any()  # each acts in its first cycle
    held = (~np.isnan(plans[1:])).any(axis=2).sum(axis=1)
    assert sorted(set(held.tolist())) == [4, 16]  # 1 and 4 periods of 4 cycles
    rear = dataclasses.replace(cfg, rear_only=True).plans()
    assert np.isnan(rear[:, :, :2]).all() and len(rear) == 1 + 2 * 2
    corners = dataclasses.replace(cfg, per_corner=True).plans()
    assert len(corners) == 1 + (3**4 - 1) * 2
    assert len(np.unique(np.nan_to_num(corners[:, 0], nan=-1), axis=0)) == 3**4  # per corner


def test_the_array_current_for_force_is_the_ecus_scalar_one():
    damper = MRDamperParams()
    rng = np.random.default_rng(7)
    v = rng.normal(0, 0.3, 400)
    f = rng.normal(0, 4000, 400)
    v[:5] = 0.0
    f[5:10] = 0.0
    want = [damper.current_for_force_a_scalar(a, b) for a, b in zip(v, f, strict=True)]
    np.testing.assert_allclose(damper.current_for_force_many_a(v, f), want, atol=1e-7)


@pytest.mark.usefixtures("plant_kernel")
def test_its_simulation_ahead_is_the_plant_with_its_dampers_and_coil_lag():
    scenario = dev_case(1, 3.0, "skyhook").scenario  # dev_rough, 50 km/h: bumps at 2.2 s
    damper = dataclasses.replace(MRDamperParams(), lag_s=0.03)
    clock = ManualClock(-scenario.lead_in_s)
    channel = f"mpc-test-{id(clock)}"
    plant = PlantNode(scenario, damper, clock=clock, contract=CODEC.contract,
                      open_bus=lambda: StampedVirtualBus(clock, channel=channel))
    plant.start()
    planner = Planner(plant, ControlConfig(), MRDamperParams(),
                      MpcConfig(horizon_s=0.4, levels_a=(0.6,), holds=(1,)))
    try:
        while plant.time_at(plant.k) < 2.0:
            plant.cycle()
        plant.ride.command(0.6)  # the coil still at the initial 1 A: the lag acts ahead
        plan = np.full((1, planner.config.horizon_ticks, 4), 0.6)
        ahead = planner.simulate(plan)
        start = plant.samples_kept
        while plant.samples_kept < start + ahead["heave"].shape[1]:
            plant.cycle()
    finally:
        plant.finish()
    truth = plant.heave_accel_since(start)
    assert ahead["heave"].shape == (1, 200) and np.ptp(truth) > 1.0  # something to follow
    np.testing.assert_allclose(ahead["heave"][0], truth, rtol=0, atol=1e-9 * np.ptp(truth))


def test_with_skyhook_its_only_plan_it_is_the_ecus_skyhook_run_bit_for_bit():
    only = MpcConfig(levels_a=(), horizon_s=0.05)
    sky = run_case(dev_case(3, 1.5, "skyhook"))
    mpc = run_case(dev_case(3, 1.5, "mpc"), mpc_config=only)
    assert mpc.mpc is not None and mpc.mpc["decisions"] > 50 and mpc.mpc["candidates"] == 1
    for name in ("heave_accel_mps2", "pitch_rate_radps", "roll_rate_radps"):
        np.testing.assert_array_equal(getattr(mpc.record, name), getattr(sky.record, name))
    np.testing.assert_array_equal(mpc.record.extras["damper_current_cmd_a"],
                                  sky.record.extras["damper_current_cmd_a"])


def test_on_a_short_development_run_its_own_cost_is_at_most_skyhooks():
    cfg = MpcConfig(horizon_s=0.2, levels_a=(0.0, 2.0), holds=(1,), per_corner=False)
    sky = run_case(dev_case(1, 2.6, "skyhook"))  # dev_rough, 50 km/h: bumps at 2.2 s
    mpc = run_case(dev_case(1, 2.6, "mpc"), mpc_config=cfg)
    params = prepare(sky.case.scenario).params
    own, base = run_cost(mpc.record, cfg, params), run_cost(sky.record, cfg, params)
    assert mpc.mpc is not None and mpc.mpc["skyhook_chosen_share"] < 1.0
    assert own <= base and math.isfinite(own)
