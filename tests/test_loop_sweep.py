"""The ECU's parameters come from development roads, never from a test track."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.harness.loop import sweep
from hil.sim.scenario import load_scenario
from sim_ecu.control import ControlConfig

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "configs" / "ecu-sweep.json"
TEST_TRACKS = ("track_a", "track_b")


def test_the_development_cases_are_no_test_track_and_share_no_seed_with_one():
    tracks = [load_scenario(t) for t in TEST_TRACKS]
    for case in sweep.dev_cases():
        s = case.scenario
        assert s.name not in TEST_TRACKS
        assert s.seed not in {t.seed for t in tracks}
        for t in tracks:  # not a test track renamed: its own road and obstacles
            assert (s.road_class, s.road_length_m, s.obstacles) != (
                t.road_class, t.road_length_m, t.obstacles)


def test_the_shipped_defaults_are_the_development_sweeps_winners():
    result = json.loads(RESULT.read_text(encoding="utf-8"))
    assert set(result["cases"]) == {c.label for c in sweep.dev_cases()}
    assert not any(t in label for label in result["cases"] for t in TEST_TRACKS)
    defaults = ControlConfig()
    stages = [s for s in ("skyhook", "preview", "axle") if s in result["chosen"]]
    assert "axle" in stages  # the axle law's parameters come from the sweep too
    for stage in stages:
        for key, value in result["chosen"][stage].items():
            if stage == "axle" and key == "preview_law":
                continue  # the axle law is selectable; the default law is stage 2's
            assert getattr(defaults, key) == value, (stage, key)
    # and each winner is the best feasible candidate the file lists
    for stage in stages:
        rows = result[stage]
        feasible = [r for r in rows if r["feasible"]] or rows
        top = min(feasible, key=lambda r: r["wk_change_pct"])
        assert top["control"] == result["chosen"][stage]


def _row(wk, tyre, hits):
    return {"wk_rms_mps2": wk, "tyre_load_rms_ratio": tyre, "travel_limit_hits": hits}


def test_the_choice_takes_the_lowest_wk_that_keeps_tyre_load_and_stop_hits():
    ref = [_row(2.0, 0.5, 10), _row(1.0, 0.5, 10)]
    comfy_but_loose = sweep.score({"k": 1}, [_row(1.5, 0.6, 10), _row(0.8, 0.6, 10)], ref)
    better = sweep.score({"k": 2}, [_row(1.8, 0.5, 10), _row(0.9, 0.5, 9)], ref)
    hits_more = sweep.score({"k": 3}, [_row(1.7, 0.5, 15), _row(0.9, 0.5, 9)], ref)
    assert comfy_but_loose.wk_change_pct == pytest.approx(-22.5)
    assert not comfy_but_loose.feasible and not hits_more.feasible and better.feasible
    assert better.wk_change_pct == pytest.approx(-10.0)
    assert sweep.best([comfy_but_loose, better, hits_more]) is better


def test_the_axle_stage_builds_on_the_recorded_winners_and_keeps_them():
    result = json.loads(RESULT.read_text(encoding="utf-8"))
    earlier = {k: v for k, v in result.items() if k != "axle"}
    earlier["chosen"] = {k: v for k, v in result["chosen"].items() if k != "axle"}
    merged = sweep.with_axle(earlier, {"axle": result["axle"],
                                       "chosen_axle": result["chosen"]["axle"]})
    assert merged == result
    axle = result["chosen"]["axle"]
    assert axle["preview_law"] == "axle"
    for stage in ("skyhook", "preview"):  # on top of stages 1 and 2's winners, unchanged
        for key, value in result["chosen"][stage].items():
            if key != "preview_law":
                assert axle[key] == value, (stage, key)
    assert "| axle_guard_m |" in sweep.markdown(result)
