"""``hil pvs``: load a PVS dataset folder, summarise it, optionally save the 500 Hz drive."""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from hil.drive import DriveRecord
from hil.pvs.layout import SENSORS, SIDES, AxisMap


def axis_map(text: str) -> AxisMap:
    try:
        return AxisMap.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_pvs_arguments(p: argparse.ArgumentParser) -> None:
    """Which side, sensor and axis map of a PVS folder to read (``hil pvs``, ``hil convert``)."""
    p.add_argument("--side", choices=SIDES, default="left",
                   help="which sensor network to read (default: %(default)s)")
    p.add_argument("--sensor", choices=SENSORS, default="dashboard",
                   help="which MPU-9250 of that side (default: %(default)s)")
    p.add_argument("--axes", type=axis_map, default=AxisMap(), metavar="MAP",
                   help="vehicle axes (ISO 8855: x forward, y left, z up) in sensor axes, e.g. "
                   "'x=-y,y=x,z=z'; must be a rotation (default: identity, an assumption: "
                   "check it against the mounting)")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "pvs", help="load a PVS dataset folder into a 500 Hz drive record and summarise it",
        description="Read dataset_gps_mpu_<side>.csv and dataset_labels.csv from a PVS folder "
        "(e.g. 'PVS 9'), map the chosen IMU to vehicle axes, resample 100 Hz -> 500 Hz, remove "
        "gravity from the heave channel, derive speeds from the 1 Hz GPS (PVS has no wheel-speed "
        "sensors: all four wheels get the GPS speed) and turn speed-bump labels into events. "
        "See docs/pvs.md.",
    )
    p.add_argument("folder", metavar="FOLDER", help="a PVS folder, e.g. 'PVS 9'")
    add_pvs_arguments(p)
    p.add_argument("--out", metavar="FILE.npz", default=None,
                   help="save the drive record (load it with hil.drive.load_drive)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=run)


def summary(record: DriveRecord) -> dict[str, Any]:
    meta = record.meta
    return {
        "folder": meta["folder"], "side": meta["side"], "sensor": meta["sensor"],
        "axis_map": meta["axis_map"],
        "rows": meta["original_rows"],
        "samples": record.n_samples, "rate_hz": record.sample_rate_hz,
        "duration_s": round(record.duration_s, 2),
        "speed_min_mps": round(float(np.min(record.vehicle_speed_mps)), 2),
        "speed_max_mps": round(float(np.max(record.vehicle_speed_mps)), 2),
        "bump_events": len(record.events),
        "gravity_mean_mps2": meta["gravity_mean_mps2"],
        "jitter": meta["jitter"],
        "warnings": meta["warnings"],
    }


def run(args: argparse.Namespace) -> int:
    from hil.pvs.loader import load_pvs  # scipy is slow to import; only when it runs

    record = load_pvs(args.folder, side=args.side, sensor=args.sensor, axes=args.axes)
    saved = str(record.save(args.out)) if args.out else None
    info = summary(record)
    if args.json:
        print(json.dumps({**info, "out": saved}, indent=2))
        return 0
    j = info["jitter"]
    g = info["gravity_mean_mps2"]
    print(f"{info['folder']}  {info['side']} {info['sensor']}  axes {info['axis_map']}")
    print(f"rows        {info['rows']} at 100 Hz -> {info['samples']} at "
          f"{info['rate_hz']:g} Hz ({info['duration_s']:.2f} s)")
    print(f"speed       {info['speed_min_mps']:.2f} .. {info['speed_max_mps']:.2f} m/s "
          "(GPS; wheel speeds derived, all four equal)")
    print(f"bumps       {info['bump_events']} labelled speed-bump event(s)")
    print(f"gravity     x {g[0]:+.3f}  y {g[1]:+.3f}  z {g[2]:+.3f} m/s² (mean, vehicle axes)")
    print(f"timestamps  step {j['step_min_s']:.3f} .. {j['step_max_s']:.3f} s, "
          f"max offset from 100 Hz grid {j['max_offset_from_grid_s']:.3f} s")
    for warning in info["warnings"]:
        print(f"warning     {warning}")
    if saved:
        print(f"saved       {saved}")
    return 0
