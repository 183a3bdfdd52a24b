"""``hil sim``: run one scenario through the ride simulator and write the drive record."""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from hil.cli.options import non_negative_int, positive_float
from hil.errors import HilError
from hil.sim.params import load_vehicle
from hil.sim.scenario import builtin_scenarios, load_scenario


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "sim", help="simulate a scenario (road, vehicle, sensors) into a drive record",
        description="Run a scenario file through the 7-DOF ride simulator and write the "
        "drive record (.npz at the scenario's sample rate, default 500 Hz: IMU, wheel speeds, "
        "body truth, road, tyre loads). The same scenario and seed always give the same "
        "bytes (with the same numpy and scipy). "
        "Built-in scenarios: "
        f"{', '.join(builtin_scenarios())}. The format is in docs/simulator.md.",
        epilog="Example: hil sim track_b --speed-kmh 120 --mass-kg 9000 --out runs/b.npz "
        "--plot runs/b.png",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="a TOML scenario file or a built-in name")
    p.add_argument("--out", "-o", metavar="FILE", help="drive record to write (.npz)")
    p.add_argument("--plot", metavar="PNG", help="also draw road, body response and wheel speeds")
    p.add_argument("--speed-kmh", type=positive_float, metavar="KMH",
                   help="drive at this constant speed instead of the file's speed profile")
    p.add_argument("--mass-kg", type=positive_float, metavar="KG",
                   help="total vehicle mass (payload is what exceeds the empty vehicle)")
    p.add_argument("--seed", type=non_negative_int, metavar="N",
                   help="replace the scenario's seed (road and sensor noise)")
    p.add_argument("--duration-s", type=positive_float, metavar="S",
                   help="simulate this long instead of to the end of the road")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not args.out and not args.plot:
        raise HilError("nothing to write: give --out FILE and/or --plot PNG")
    scenario = load_scenario(args.scenario).with_overrides(
        speed_kmh=args.speed_kmh, total_mass_kg=args.mass_kg, seed=args.seed,
        duration_s=args.duration_s,
    )
    from tqdm import tqdm

    from hil.sim.kernel import fallback_note
    from hil.sim.run import simulate

    if note := fallback_note():
        print(f"hil sim: {note}", file=sys.stderr)
    start = time.perf_counter()
    with tqdm(total=100, desc=f"sim {scenario.name}", unit="%", disable=None,
              bar_format="{l_bar}{bar}| {elapsed}<{remaining}") as bar:
        def progress(fraction: float) -> None:
            bar.update(int(fraction * 100) - bar.n)

        record = simulate(scenario, progress=progress)
    elapsed = time.perf_counter() - start
    summary = _summary(record, scenario, elapsed)
    if args.out:
        path = record.save(args.out)
        summary["out"] = str(path)
        summary["out_bytes"] = path.stat().st_size
    if args.plot:
        from hil.sim.plot import plot_run

        summary["plot"] = str(plot_run(record, args.plot))
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        for key, value in summary.items():
            print(f"{key:<24} {value}")
    return 0


def _summary(record, scenario, elapsed_s: float) -> dict:  # type: ignore[no-untyped-def]
    params = load_vehicle(scenario.vehicle, total_mass_kg=scenario.total_mass_kg,
                          payload_kg=scenario.payload_kg)
    tyre = record.extras["tyre_load_n"]
    lo, hi = scenario.speed.range_kmh()
    return {
        "scenario": scenario.name,
        "vehicle": f"{params.name}, {params.total_mass_kg:.0f} kg "
        f"(payload {params.payload_kg:.0f} kg)",
        "speed_kmh": f"{lo:g}" if lo == hi else f"{lo:g}-{hi:g}",
        "road": scenario.road_class or "smooth",
        "seed": scenario.seed,
        "duration_s": round(record.duration_s, 3),
        "samples": record.n_samples,
        "events": len(record.events),
        "heave_rms_mps2": round(float(np.std(record.heave_accel_mps2)), 3),
        "heave_peak_mps2": round(float(np.max(np.abs(record.heave_accel_mps2))), 3),
        "tyre_lift_off_share": round(float(np.mean(tyre <= 0.0)), 5),
        "sim_time_s": round(elapsed_s, 2),
        "realtime_factor": round(record.duration_s / elapsed_s, 1),
    }
