"""Development-road measurement of candidate models (never a test track): mean R in
log(E + floor) (hil.model.scores), false-trigger rates on flat and class A roads
(hil.model.flat_road's levels), and median axle lead on heave 3-8 Hz at 30 km/h
(hil.model.shock_timing). Usage:

  python configs/dev-roads/measure.py OUT.json LABEL=CARD [LABEL=CARD ...]
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from hil.model.evaluate import Condition, condition_scenario, evaluate_condition, models_from_cards
from hil.model.flat_road import flat_road_stats, trigger_levels
from hil.model.ridge import RidgeBaseline
from hil.model.scores import model_space_to_si, scores_si
from hil.model.shock_timing import lead_summary, shock_timings
from hil.sim.scenario import load_scenario, which_test_track

torch.set_num_threads(1)
ROADS = ("dev_rough", "dev_proving", "configs/dev-roads/dev_flat.toml",
         "configs/dev-roads/dev_class_a.toml")
SPEEDS = (15.0, 30.0, 60.0, 120.0)
MASS = 5500.0


def main() -> None:
    out, specs = sys.argv[1], sys.argv[2:]
    cards = tuple(tuple(s.split("=", 1)) for s in specs)
    models = models_from_cards(cards)[0]

    import hil
    ridge = RidgeBaseline.load(Path(hil.__file__).parent / "model/bundled/ridge.json")
    results = []
    t0 = time.time()
    for road in ROADS:
        assert which_test_track(load_scenario(road)) is None
        for v in SPEEDS:
            cond = Condition(road, v, MASS)
            results.append(evaluate_condition(cond, condition_scenario(cond), models, 5, ridge))
            print(f"{road} {v:g} km/h {time.time() - t0:.0f} s", flush=True)
    names = list(results[0].drive.predictions)
    levels = trigger_levels()
    table = {}
    flat = flat_road_stats([r for r in results if r.smooth_road])
    for name in names:
        rs, by_speed = [], {}
        for r in results:
            if "dev_flat" in r.condition.track:
                continue
            r_log = scores_si(model_space_to_si(r.drive.predictions[name]),
                              model_space_to_si(r.drive.target))["log_floor"]
            rs.append(r_log)
            by_speed.setdefault(r.condition.speed_kmh, []).append(r_log)
        per_channel = np.nanmean(np.array(rs), axis=0)
        a_rows = [r for r in results if "dev_class_a" in r.condition.track]
        p = np.concatenate([r.drive.predictions[name] for r in a_rows])
        t = np.concatenate([r.drive.target for r in a_rows])
        ft_a = ((p > levels) & (t < levels)).mean(axis=0)
        timings = [tm for r in results if r.condition.speed_kmh == 30.0
                   for tm in shock_timings(r.drive, 1)]
        lead = lead_summary(timings)
        table[name] = {
            "mean_r_log_floor": float(np.nanmean(per_channel)),
            "r_per_channel": per_channel.tolist(),
            "mean_r_by_speed_kmh": {f"{v:g}": float(np.nanmean(np.array(x)))
                                    for v, x in sorted(by_speed.items())},
            "ft_flat_max_heave_pitch": float(flat.false_trigger_rate[name][:8].max()),
            "ft_flat": flat.false_trigger_rate[name].tolist(),
            "ft_class_a_max_heave_pitch": float(ft_a[:8].max()),
            "ft_class_a": ft_a.tolist(),
            "flat_mean_energy_heave_3_8": float(flat.mean_energy[name][1]),
            "lead_rear_ms": 1000 * lead.get("rear", {}).get(name, {}).get("median_s", np.nan),
            "lead_front_ms": 1000 * lead.get("front", {}).get(name, {}).get("median_s", np.nan),
            "lead_shocks": {a: lead[a].get(name, {}).get("shocks") for a in lead},
        }
    oracle = lead_summary([tm for r in results if r.condition.speed_kmh == 30.0
                           for tm in shock_timings(r.drive, 1)])
    table["oracle"] = {a: oracle[a]["oracle"]["median_s"] * 1000 for a in oracle}
    Path(out).write_text(json.dumps(table, indent=1))
    print(f"{'predictor':34s} {'R logfl':>8s} {'FT flat':>8s} {'FT A':>8s} {'rear ms':>8s}"
          f" {'front ms':>8s}")
    for name, d in table.items():
        if name == "oracle":
            print("oracle lead (ms):", d)
            continue
        print(f"{name:34s} {d['mean_r_log_floor']:8.3f}"
              f" {100 * d['ft_flat_max_heave_pitch']:7.1f}%"
              f" {100 * d['ft_class_a_max_heave_pitch']:7.1f}%"
              f" {d['lead_rear_ms']:8.0f} {d['lead_front_ms']:8.0f}  by speed "
              + " ".join(f"{v}:{x:.3f}" for v, x in d["mean_r_by_speed_kmh"].items()))
    print(f"wall {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
