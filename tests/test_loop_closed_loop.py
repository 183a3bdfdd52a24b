"""The closed loop in lockstep: plant, daemon and ECU on one virtual channel. The same
numbers every run; the currents the ECU decides are the ones the plant's dampers get; a
stale, corrupt or invalid prediction drops the ECU to skyhook within one control cycle of
being seen, and the loop runs on to the end."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hil.canbus.contract import load_contract
from hil.faults.spec import parse_faults
from hil.harness.loop.closed_loop import LoopCase, run_case
from hil.model.bundled import default_model_card
from hil.model.runner import ModelRunner
from hil.sim.mr_damper import MRDamperParams
from hil.sim.scenario import load_scenario

pytestmark = pytest.mark.slow
SCENARIO = load_scenario("track_a").with_overrides(duration_s=2.0)
ECU_CYCLE_S = 0.005


@pytest.fixture(scope="module")
def runner():
    return ModelRunner(default_model_card())


@pytest.fixture(scope="module")
def clean(runner):
    return run_case(LoopCase(SCENARIO, "preview", MRDamperParams()), runner=runner)


def test_a_run_is_deterministic(runner, clean):
    again = run_case(LoopCase(SCENARIO, "preview", MRDamperParams()), runner=runner)
    np.testing.assert_array_equal(again.record.heave_accel_mps2, clean.record.heave_accel_mps2)
    np.testing.assert_array_equal(again.record.extras["damper_current_cmd_a"],
                                  clean.record.extras["damper_current_cmd_a"])
    assert again.ecu["transitions"] == clean.ecu["transitions"]
    assert again.metrics == clean.metrics


def test_preview_runs_on_the_whole_track_and_its_currents_reach_the_dampers(clean):
    assert clean.record.n_samples == 1000
    on_track = [h for h in clean.history if h.time_s >= 0]
    assert all(h.mode.name == "PREVIEW" for h in on_track)
    assert clean.ecu["input_faults"] == {} and clean.daemon["input_faults"] == {}
    assert clean.daemon["valid_cycles"] >= 200  # from before the track's start
    # In lockstep on clean inputs every cycle after the warm-up is valid.
    assert clean.daemon["cycles_from_first_valid"] == clean.daemon["valid_cycles"]
    # The plant commands, at each 2 ms sample, the ECU's latest decision (sent at most one
    # 5 ms cycle earlier), to the DBC's 2 mA.
    cmd = clean.record.extras["damper_current_cmd_a"]
    times = np.array([h.time_s for h in clean.history])
    decided = np.array([h.currents_a for h in clean.history])
    for k in range(0, 1000, 7):
        t = k / 500
        last = np.searchsorted(times, t - 1e-6) - 1  # sent before the plant's cycle at t
        np.testing.assert_allclose(cmd[k], decided[last], atol=0.0011)
    assert np.ptp(cmd) > 0.5  # and they move


@pytest.mark.parametrize("kind, bit", [("stale", "FaultPredStale"),
                                       ("corrupt", "FaultPredE2E"),
                                       ("invalid", "FaultPredInvalid")])
def test_a_prediction_fault_drops_to_skyhook_within_one_cycle(runner, clean, kind, bit):
    start, end = 0.5, 0.505 if kind == "corrupt" else 0.7
    text = f"{kind}@{start}-{end}"
    case = LoopCase(SCENARIO, "preview", MRDamperParams(),
                    tuple(parse_faults(text, load_contract())))
    run = run_case(case, runner=runner)
    assert run.injected[text] >= 1
    assert run.record.n_samples == clean.record.n_samples  # the loop ran on to the end
    drop = next(h for h in run.history if h.time_s >= start and h.mode.name == "SKYHOOK")
    # Seen: the first faulty frame (sent at 0.5 s) or, stale, 50 ms after the last good one.
    seen = start + (0.05 - 0.01 if kind == "stale" else 0.0)
    assert seen <= drop.time_s <= seen + ECU_CYCLE_S + 1e-9
    assert bit in drop.faults
    back = next(h for h in run.history if h.time_s > drop.time_s and h.mode.name == "PREVIEW")
    assert back.time_s >= end + 0.5 - 0.01  # a healthy half second first


# Sensor faults, injected into the plant's frames: the daemon flags each at the first cycle
# its check can tell (stuck: 20 ms of the same three values; a silence: 20 ms; a slow clock: 8
# or 9 intervals stretched), and the ECU follows within one of its 5 ms cycles: to skyhook when
# only the prediction is gone, to the fail-safe current when its own IMU input is.
SENSOR_FAULTS = [
    ("stick:ImuAccel.AccelX_mps2@0.5+0.2,stick:ImuAccel.AccelY_mps2@0.5+0.2,"
     "stick:ImuAccel.AccelZ_mps2@0.5+0.2", "InputStuck", 0.018, "skyhook"),
    ("stick:ImuAccel.AccelZ_mps2=156.905@0.5+0.01", "InputSaturated", 0.0, "skyhook"),
    ("slow:ImuAccel=2@0.5+0.3,slow:ImuRate=2@0.5+0.3", "InputTiming", 0.032, "skyhook"),
    ("drop:WheelSpeeds@0.5+0.3", "StaleInput", 0.040, "skyhook"),
    ("drop:ImuAccel@0.5+0.1", "StaleInput", 0.018, "failsafe"),
    ("corrupt-crc:ImuRate@0.5+0.004", "InputE2EError", 0.0, "failsafe"),
]


@pytest.mark.parametrize(("faults", "reason", "decidable_s", "mode"), SENSOR_FAULTS,
                         ids=[f[0].split("@")[0] for f in SENSOR_FAULTS])
def test_a_sensor_fault_is_flagged_and_the_ecu_follows(runner, faults, reason, decidable_s,
                                                       mode):
    contract = load_contract()
    specs = tuple(s for text in faults.split(",") for s in parse_faults(text, contract))
    run = run_case(LoopCase(SCENARIO, "preview", MRDamperParams(), specs), runner=runner)
    assert run.record.n_samples == 1000  # the loop ran on to the end
    outcomes = run.fault_outcomes
    assert len(outcomes) == len(specs)
    o = min(outcomes, key=lambda o: o.detected_after_s)
    assert o.valid_before and o.ecu_mode_before == "preview"
    assert o.first_s == pytest.approx(0.5, abs=0.0021)
    # Flagged at the first daemon cycle (10 ms) after the fault became decidable.
    assert decidable_s <= o.detected_after_s <= decidable_s + 0.010 + 1e-9, o
    assert reason in o.reasons
    # The invalid cycles it caused count against the share valid after the warm-up.
    d = run.daemon
    assert d["cycles_from_first_valid"] > d["valid_cycles"] > 0
    # The ECU: within one cycle of the flag (or of its own IMU check, the same 20 ms).
    assert o.ecu_mode == mode
    if mode == "skyhook":
        assert o.detected_after_s <= o.ecu_fallback_after_s <= o.detected_after_s + 0.0051
    else:
        assert o.ecu_fallback_after_s <= decidable_s + ECU_CYCLE_S + 0.0021


def test_an_oracle_in_a_matrix_takes_its_skyhook_run_as_the_future_and_matches_one_alone():
    from hil.harness.loop.compare import run_matrix

    # Long enough for the oracle's future (its CWT's cone of influence at the record's ends).
    scenario = load_scenario("track_a").with_overrides(duration_s=8.0)
    case = LoopCase(scenario, "skyhook", MRDamperParams())
    oracle = dataclasses.replace(case, controller="oracle")
    alone = run_case(oracle)  # runs its own skyhook reference first
    seen = []
    both = run_matrix([oracle, case], on_result=lambda r: seen.append(r.case.controller)).values
    assert seen == ["skyhook", "oracle"]  # the reference first, and not run twice
    assert [r.case.controller for r in both] == ["oracle", "skyhook"]  # in case order
    assert both[0].metrics == alone.metrics
    np.testing.assert_array_equal(both[0].record.extras["damper_current_cmd_a"],
                                  alone.record.extras["damper_current_cmd_a"])
    assert both[0].preview_share > 0.2
