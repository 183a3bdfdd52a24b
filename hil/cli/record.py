"""``hil record``: everything on a bus into a trace file."""

from __future__ import annotations

import argparse
import textwrap

from hil.cli.options import add_bus_arguments, positive_int, positive_seconds, resolve_bus


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "record", help="record everything on a bus (inputs, predictions, damper commands) "
        "into a trace file",
        description=textwrap.fill(
            "Write every frame on the bus, in arrival order with the bus's receive timestamps "
            "(the kernel's on SocketCAN), through python-can's writer for the file's suffix "
            "(.blf .asc .log .mf4 .trc .csv). Unknown and corrupt frames are written too. At "
            "the end it prints the frames per message and what failed the CRC and alive-"
            "counter checks. Replay the file with 'hil replay', score the daemon's predictions "
            "in it with 'hil eval --trace FILE'. Ctrl-C ends the recording and closes the file "
            "cleanly.", width=88, break_on_hyphens=False),
        epilog="Examples:\n  hil record --iface vcan0 --out bench.blf\n"
        "  hil record --iface vcan0 --out bench.log --duration 60s --json bench.json\n"
        "  hil eval --trace bench.blf",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", "-o", required=True, metavar="FILE", help="trace to write")
    add_bus_arguments(p, default_interface="socketcan")
    p.add_argument("--duration", dest="duration_s", type=positive_seconds, default=None,
                   metavar="TIME", help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--max-frames", type=positive_int, default=None, metavar="N",
                   help="stop after N frames")
    p.add_argument("--quiet", action="store_true", help="no status line")
    p.add_argument("--json", metavar="FILE", help="also write the tally as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from hil.canbus.codec import Codec
    from hil.canbus.contract import load_contract
    from hil.canbus.factory import make_bus
    from hil.cli.options import node_session
    from hil.clock import MonotonicClock
    from hil.jsonsafe import json_safe
    from hil.trace.formats import open_writer, trace_format
    from hil.trace.recorder import Recorder, RecordReport

    fmt = trace_format(args.out)
    codec = Codec(load_contract(args.dbc))
    interface, channel = resolve_bus(args, virtual_channel="hil-record")
    bus = make_bus(interface, channel)

    def status(rep: RecordReport) -> None:
        print(f"hil record: {rep.total} frames, {rep.span_s:.1f} s"
              + (f", {sum(rep.rejects.values())} failed checks" if rep.rejects else ""),
              file=sys.stderr, flush=True)

    print(f"hil record: {interface} {channel} -> {args.out} ({fmt.name})", file=sys.stderr,
          flush=True)
    try:
        with node_session("hil.record", "hil record") as stop, open_writer(args.out) as writer:
            recorder = Recorder(bus, writer, codec, MonotonicClock(),
                                progress=None if args.quiet else status, progress_every_s=5.0)
            report = recorder.run(stop, duration_s=args.duration_s, max_frames=args.max_frames)
    finally:
        bus.shutdown()
    print(f"recorded    {report.total} frames, {report.span_s:.3f} s of traffic -> {args.out}"
          + (" (stopped by signal)" if report.interrupted else ""))
    for name, n in sorted(report.frames.items()):
        print(f"  {name:<18} {n:>9}")
    for kind, n in sorted(report.rejects.items()):
        print(f"failed      {n} {kind}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(json_safe({"out": args.out, "format": fmt.name, "interface": interface,
                                 "channel": channel, **report.as_dict()}), fh, indent=1)
            fh.write("\n")
    return 0
