"""Candidate models by speed on a development road long enough for every speed
(dev_rough_long.toml, 2 km: 60 s at 120 km/h, where dev_rough's 260 m leave about 2.4 s of
scored rows after the input window and the horizon). Never a test track. Mean R in
log(E + floor) over the 12 channels, and heave 0-3 / 3-8 Hz and pitch 0-3 Hz. Usage:

  python configs/dev-roads/at_speed.py OUT.json LABEL=CARD [LABEL=CARD ...]
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from hil.model.evaluate import Condition, condition_scenario, evaluate_condition, models_from_cards
from hil.model.ridge import RidgeBaseline
from hil.model.scores import model_space_to_si, scores_si
from hil.sim.scenario import load_scenario, which_test_track

torch.set_num_threads(1)
ROAD = str(Path(__file__).with_name("dev_rough_long.toml"))
SPEEDS = (15.0, 30.0, 60.0, 90.0, 120.0)
MASS = 5500.0
CHANNELS = {"heave 0-3": 0, "heave 3-8": 1, "pitch 0-3": 4}


def main() -> None:
    out, specs = sys.argv[1], sys.argv[2:]
    assert which_test_track(load_scenario(ROAD)) is None
    models = models_from_cards(tuple(tuple(s.split("=", 1)) for s in specs))[0]
    import hil
    ridge = RidgeBaseline.load(Path(hil.__file__).parent / "model/bundled/ridge.json")
    table: dict[str, dict[str, dict[str, float]]] = {}
    t0 = time.time()
    for v in SPEEDS:
        cond = Condition(ROAD, v, MASS)
        r = evaluate_condition(cond, condition_scenario(cond), models, 5, ridge)
        rows = len(r.drive.target)
        for name, p in r.drive.predictions.items():
            R = scores_si(model_space_to_si(p), model_space_to_si(r.drive.target))["log_floor"]
            table.setdefault(name, {})[f"{v:g}"] = {
                "rows": rows, "mean_r_log_floor": float(np.nanmean(R)),
                **{c: float(R[i]) for c, i in CHANNELS.items()}}
        print(f"{v:g} km/h: {rows} rows, {time.time() - t0:.0f} s", flush=True)
    Path(out).write_text(json.dumps(table, indent=1))
    print(f"{'predictor':28s} " + " ".join(f"{v:>7g}" for v in SPEEDS) + "   (mean R by km/h)")
    for name, by in table.items():
        print(f"{name:28s} " + " ".join(f"{by[f'{v:g}']['mean_r_log_floor']:7.3f}"
                                          for v in SPEEDS))
    for c in CHANNELS:
        print(f"-- {c}")
        for name, by in table.items():
            print(f"{name:28s} " + " ".join(f"{by[f'{v:g}'][c]:7.3f}" for v in SPEEDS))
    print(f"wall {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
