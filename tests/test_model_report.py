"""The eval tables (hil.model.report): NaN handling, strict JSON, Markdown shapes."""

from __future__ import annotations

import json

import numpy as np

from hil.jsonsafe import json_safe
from hil.model.report import flat_table, lead_table, r_table


def test_a_channel_nan_in_every_condition_prints_a_dash_and_stays_out_of_the_mean() -> None:
    r = [0.5] * 8 + [float("nan")] * 4
    table = r_table({"model": r})
    row = table.splitlines()[2]
    assert row.count("—") == 4 and row.endswith("| 0.500 |")
    assert len(table.splitlines()[0].split("|")) == len(row.split("|"))


def test_reports_are_strict_json() -> None:
    text = json.dumps(json_safe({"a": [1.0, float("nan")], "b": {"c": float("inf")}}),
                      allow_nan=False)
    assert json.loads(text) == {"a": [1.0, None], "b": {"c": None}}


def test_lead_table_rows_per_axle_and_the_oracle_last() -> None:
    s = {"median_s": 0.12, "q1_s": 0.1, "q3_s": 0.2, "shocks": 6, "no_peak": 1}
    lead = {"speed_kmh": 30.0, "by_channel": {"heave 3–8Hz": {
        "front": {"oracle": s, "model": s}, "rear": {"model": s, "oracle": s}}}}
    lines = lead_table(lead).splitlines()
    assert [line.split("|")[1:3] for line in lines[2:]] == [
        [" front ", " model "], [" front ", " oracle "], [" rear ", " model "],
        [" rear ", " oracle "]]
    assert "+120 [+100, +200] (n=6, 1 without a peak)" in lines[2]


def test_flat_table_says_when_a_track_has_no_flat_road() -> None:
    assert "no flat road known" in flat_table(None)
    flat = {"truth_mean_energy_si": list(np.zeros(12)),
            "mean_energy_si": {"m": list(np.full(12, 0.5))},
            "false_trigger_rate": {"m": list(np.full(12, 0.25))},
            "any_false_trigger_rate": {"m": 0.75}}
    row = flat_table(flat).splitlines()[-1]
    assert row.startswith("| m | 5.00e-01 / 25.0 %") and row.endswith("| 75.0 % |")
