#!/usr/bin/env python3
"""How fast the lockstep closed loop runs: one case with the daemon (Track B, 60 km/h,
5500 kg, preview, 20 ms coil lag, 20 s of track plus the 3 s lead-in), the model loaded
once, ``run_case`` timed N times (wall and CPU seconds, and the multiple of real time).
The CLI's imports and model loading (about 1.5 s) are not counted. Interleave it with the
code before a change to compare: this machine's speed drifts.

    scripts/lockstep_speed.py [N] [LABEL]
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from hil.harness.loop.closed_loop import LoopCase, run_case
from hil.sim.mr_damper import MRDamperParams
from hil.sim.scenario import load_scenario
from service.config import DaemonConfig
from service.daemon import open_runner

TRACK_S = 20.0


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    label = sys.argv[2] if len(sys.argv) > 2 else "lockstep"
    runner = open_runner(DaemonConfig())
    scenario = load_scenario("track_b").with_overrides(speed_kmh=60.0, total_mass_kg=5500.0,
                                                       duration_s=TRACK_S)
    case = LoopCase(scenario, "preview", dataclasses.replace(MRDamperParams(), lag_s=0.02))
    bus_s = TRACK_S + scenario.lead_in_s
    for _ in range(runs):
        t, c = time.perf_counter(), time.process_time()
        run_case(case, runner=runner)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        print(f"{label}: {wall:.2f} s wall, {cpu:.2f} CPU-s for {bus_s:g} s of bus time: "
              f"{bus_s / wall:.2f}x real time", flush=True)


if __name__ == "__main__":
    main()
