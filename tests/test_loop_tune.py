"""hil tune's search: development roads only, the shipped defaults as its first point, an
objective that puts every feasible trial first, and an ECU TOML the ECU reads back."""

from __future__ import annotations

import dataclasses

import pytest

from hil.errors import HilError
from hil.harness.loop import sweep, tune
from hil.harness.loop.closed_loop import LoopCase
from hil.sim.mr_damper import MRDamperParams
from hil.sim.scenario import load_scenario
from sim_ecu.config import load_config
from sim_ecu.control import ControlConfig


def test_tune_runs_the_development_cases_and_refuses_a_test_track_its_seed_or_road():
    cases = tune.development_cases()
    assert [c.label for c in cases] == [c.label for c in sweep.dev_cases()]
    assert all(c.scenario.duration_s is None or c.scenario.duration_s > 20 for c in cases)
    short = tune.development_cases(6.0)
    assert all(c.scenario.duration_s == 6.0 for c in short)
    dev = cases[0]
    track_a = load_scenario("track_a")
    for bad in (dataclasses.replace(dev, scenario=track_a),
                dataclasses.replace(dev, scenario=dataclasses.replace(dev.scenario,
                                                                      seed=track_a.seed)),
                dataclasses.replace(dev, scenario=dataclasses.replace(track_a, name="mine",
                                                                      seed=12345))):
        with pytest.raises(HilError, match="test track track_a"):
            tune.check_development([bad])
    tune.check_development([LoopCase(load_scenario("dev_rough"), "skyhook", MRDamperParams())])


@pytest.mark.parametrize("stage", tune.STAGES)
def test_a_stages_first_point_is_the_shipped_defaults(stage):
    shipped = ControlConfig()
    base = {k: getattr(shipped, k) for k in tune.SKYHOOK_SPACE}
    control = tune.control_of(stage, tune.defaults(stage), base)
    for key, value in control.items():
        assert getattr(shipped, key) == pytest.approx(value), key
    space = tune.SKYHOOK_SPACE if stage == "skyhook" else tune.PREVIEW_SPACE
    for key, value in tune.defaults(stage).items():  # inside the searched range
        lo, hi = space[key]
        assert lo <= value <= hi, key


def _row(wk, tyre=0.5, hits=10):
    return {"wk_rms_mps2": wk, "tyre_load_rms_ratio": tyre, "travel_limit_hits": hits}


def test_any_feasible_trial_beats_any_infeasible_one():
    ref = [_row(2.0), _row(1.0)]
    worse_but_ok = sweep.score({}, [_row(2.4), _row(1.2)], ref)  # +20 %
    comfy_loose = sweep.score({}, [_row(1.0, tyre=0.7), _row(0.5, tyre=0.7)], ref)  # -50 %
    assert worse_but_ok.feasible and not comfy_loose.feasible
    assert tune.objective(worse_but_ok) == pytest.approx(20.0)
    assert tune.objective(comfy_loose) == pytest.approx(-50.0 + 100.0)
    assert tune.objective(worse_but_ok) < tune.objective(comfy_loose)


def test_a_reference_without_ride_is_refused_not_divided_by():
    with pytest.raises(HilError, match="no Wk RMS"):
        sweep.score({}, [_row(1.0)], [_row(0.0)])


def test_the_written_ecu_toml_is_what_hil_ecu_reads_back(tmp_path):
    chosen = tune.control_of("preview", {**tune.defaults("preview"), "event_on_db": 4.25,
                                         "event_span_db": 10.5},
                             {"skyhook_ns_per_m": 12345.678, "groundhook_share": 0.25,
                              "stop_guard_m": 0.03})
    result = tune.TuneResult(["dev_rough 25 km/h"], "oracle", {}, tune._control_only(chosen),
                             {}, 1.0)
    path = tmp_path / "ecu.toml"
    path.write_text(tune.ecu_toml(result, "hil tune --trials 2"))
    control = load_config(path).control
    assert control.skyhook_ns_per_m == pytest.approx(12345.678)
    assert control.event_sky_ns_per_m == pytest.approx(12345.678)
    assert control.event_on_db == 4.25 and control.event_full_db == pytest.approx(14.75)
    assert control.preview_law == "event" and control.groundhook_share == 0.25
    assert control.current_max_a == ControlConfig().current_max_a  # the rest: defaults


@pytest.mark.slow
def test_the_shipped_skyhook_trial_takes_the_reference_rows_a_run_would_give():
    from hil.harness.loop.compare import run_loop_case

    case = next(c for c in tune.development_cases(4.0) if c.label.startswith("dev_rough 50"))
    case = dataclasses.replace(case, controller="skyhook")
    shipped = {k: getattr(ControlConfig(), k) for k in tune.SKYHOOK_SPACE}
    reference = [run_loop_case(case, {"ecu_config": sweep.ecu_config(shipped)}).row()]
    first = tune.control_of("skyhook", tune.defaults("skyhook"), {})
    stage = tune.Stage("skyhook", [case], "skyhook", reference, None, reference_control=shipped)

    def no_wall(rows):
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]

    ran = tune.run_trial(dataclasses.replace(stage, reference_control=None), first)
    assert no_wall(ran["rows"]) == no_wall(reference)  # the reuse gives what a run gives
    assert ran["objective"] == 0.0
    reused = tune.run_trial(stage, first)
    assert reused["rows"] == reference and reused["objective"] == 0.0
