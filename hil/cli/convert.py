"""``hil convert``: a PVS folder, a simulator run or another trace into a CAN log file."""

from __future__ import annotations

import argparse
import json
import textwrap
from pathlib import Path

from hil.cli.pvs import add_pvs_arguments
from hil.errors import HilError, InputFileError
from hil.trace.formats import supported_formats_help


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "convert", help="turn a PVS drive, a simulator run or a trace into a CAN log",
        description=textwrap.fill(
            "Encode a drive through the DBC into the frames its sensor nodes would send "
            "(ImuAccel and ImuRate every 2 ms, WheelSpeeds every 10 ms, and for a simulated "
            "drive SuspensionTravel every 5 ms), with alive counters and CRCs, and write them "
            "with python-can's log writer for the output's suffix: "
            f"{supported_formats_help()}. Or convert a trace from one format into another. "
            "Replay the result with 'hil replay', can-utils' canplayer (.log) or "
            "python -m can.player.", width=88, break_on_hyphens=False),
        epilog="Examples:\n  hil convert pvs 'data/PVS 9' --out runs/pvs9.blf\n"
        "  hil convert sim runs/b.npz --out runs/b.log\n"
        "  hil convert sim track_b --speed-kmh 60 --out runs/b.asc\n"
        "  hil convert trace candump-2026-12-15.log --out bench.blf",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    kinds = p.add_subparsers(dest="source_kind", metavar="SOURCE", required=True,
                             parser_class=type(p))

    pvs = kinds.add_parser("pvs", help="a PVS dataset folder (see 'hil pvs --help')")
    pvs.add_argument("source", metavar="FOLDER", help="a PVS folder, e.g. 'PVS 9'")
    add_pvs_arguments(pvs)

    sim = kinds.add_parser("sim", help="a simulator run: a drive record (.npz) from 'hil sim', "
                           "or a scenario (built-in name or TOML file) simulated now")
    sim.add_argument("source", metavar="RUN", help="FILE.npz, or a scenario such as track_b")
    sim.add_argument("--speed-kmh", type=float, metavar="KMH",
                     help="for a scenario: drive at this constant speed")
    sim.add_argument("--mass-kg", type=float, metavar="KG", help="for a scenario: total mass")
    sim.add_argument("--duration-s", type=float, metavar="S",
                     help="for a scenario: simulate this long")
    sim.add_argument("--no-travel", action="store_true",
                     help="leave out the SuspensionTravel frames (the ECU needs them)")

    trace = kinds.add_parser("trace", help="another CAN log, into this output's format")
    trace.add_argument("source", metavar="TRACE", help="a .blf, .asc, .log, .mf4, .trc or .csv")

    for sub in (pvs, sim, trace):
        sub.add_argument("--out", "-o", required=True, metavar="FILE",
                         help=f"trace to write, format by suffix: {', '.join(_suffixes())}")
        sub.add_argument("--json", action="store_true", help="print the summary as JSON")
        sub.add_argument("--verify", action="store_true",
                         help="read the file back and check every frame (id, data, timing)")
        sub.add_argument("--dbc", default=None, metavar="FILE",
                         help="CAN database (default: the bundled dbc/pigcnn_bus.dbc)")
    for sub in (pvs, sim):
        sub.add_argument("--start-s", type=float, default=None, metavar="S",
                         help="timestamp of the first frame (default: the drive's Unix start "
                         "time for PVS, 0 for a simulator run)")
    p.set_defaults(func=run)
    for sub in (pvs, sim, trace):
        sub.set_defaults(func=run)


def _suffixes() -> list[str]:
    from hil.trace.formats import FORMATS

    return list(FORMATS)


def _load_sim(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from hil.drive import load_drive

    source = Path(args.source)
    if source.suffix == ".npz":
        if any(v is not None for v in (args.speed_kmh, args.mass_kg, args.duration_s)):
            raise HilError("--speed-kmh, --mass-kg and --duration-s apply to a scenario, "
                           f"not to the recorded run {source}")
        return load_drive(source)
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    scenario = load_scenario(args.source).with_overrides(
        speed_kmh=args.speed_kmh, total_mass_kg=args.mass_kg, duration_s=args.duration_s)
    print(f"simulating {scenario.name} ...", flush=True)
    return simulate(scenario)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hil.canbus.codec import Codec
    from hil.canbus.contract import load_contract
    from hil.trace import convert
    from hil.trace.compare import compare_traces
    from hil.trace.formats import read_trace, trace_format

    out = Path(args.out)
    trace_format(out)  # an unknown suffix fails before any work
    codec = Codec(load_contract(args.dbc))
    if args.source_kind == "trace":
        source = Path(args.source)
        trace_format(source)
        if source.resolve() == out.resolve():
            raise HilError(f"{out}: the output would overwrite its source")

        def frames():  # type: ignore[no-untyped-def]
            return read_trace(source)

        total, what = None, str(source)
    else:
        if args.source_kind == "pvs":
            from hil.pvs.loader import load_pvs

            record = load_pvs(args.source, side=args.side, sensor=args.sensor, axes=args.axes)
            start_s = (float(record.meta.get("start_unix_s", 0.0)) if args.start_s is None
                       else args.start_s)
            travel = False
        else:
            record = _load_sim(args)
            start_s = 0.0 if args.start_s is None else args.start_s
            travel = convert.has_travel(record) and not args.no_travel

        def frames():  # type: ignore[no-untyped-def]
            return convert.drive_frames(record, codec, start_s=start_s, travel=travel)

        total = convert.drive_frame_count(record, codec, travel)
        what = f"{args.source} ({record.duration_s:.1f} s drive)"
    with tqdm(total=total, desc=f"convert -> {out.name}", unit="frame", unit_scale=True,
              disable=True if args.json else None) as bar:
        report = convert.write_frames(frames(), out, codec, progress=bar.update)
    info = {"source": what, **report.as_dict()}
    if args.verify:  # read the file back: every frame as it was written
        result = compare_traces(frames(), read_trace(out))
        if not result.equal:
            raise InputFileError(f"{out}: read back differs from what was written: {result}")
        info["verified"] = str(result)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"wrote {out}: {report.total} frames, {report.duration_s:.3f} s of traffic, "
          f"{report.format}, {info['bytes']} bytes, in {report.elapsed_s:.1f} s")
    for name, n in sorted(report.frames.items()):
        print(f"  {name:<18} {n:>9}")
    if args.verify:
        print(f"verified    {info['verified']}")
    return 0
