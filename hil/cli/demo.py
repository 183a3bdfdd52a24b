"""``hil demo``: the whole system in one command, as far as it exists."""

from __future__ import annotations

import argparse
import sys

from hil.canbus.contract import load_contract
from hil.cli.options import add_bus_arguments, positive_seconds, resolve_bus
from hil.demo import DemoConfig, format_report, run_demo


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo", help="run the end-to-end path that exists, in real time, and print a summary",
        description="Start the IMU and wheel-speed nodes (synthetic drive), a fault injector "
        "and an E2E-checking receiver as separate python-can nodes on one bus, run them in "
        "real time, then print rates, E2E states, every rejected frame by kind, the measured "
        "bus load and the send-to-decode latency. Needs no CAN hardware: the default is the "
        "in-process virtual bus. Ctrl-C ends it early with the summary so far.",
    )
    p.add_argument("--duration", type=positive_seconds, default=10.0, metavar="SECONDS",
                   help="how long to run, e.g. 10, 30s (default: 10 s)")
    p.add_argument("--no-faults", action="store_true",
                   help="do not inject corrupt, replayed and foreign frames")
    p.add_argument("--record", metavar="FILE", default=None,
                   help="also record the bus with python-can's writer for the file's extension "
                   "(.log candump, .asc, .blf, .csv)")
    add_bus_arguments(p, default_interface="virtual")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    interface, channel = resolve_bus(args, virtual_channel="hil-demo")
    contract = load_contract(args.dbc)
    config = DemoConfig(duration_s=args.duration, interface=interface, channel=channel,
                        inject_faults=not args.no_faults, record_path=args.record,
                        dbc_path=args.dbc)
    tty = sys.stderr.isatty()

    def status(line: str) -> None:
        if tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)

    print(f"hil demo: {interface} bus {channel!r}, {config.duration_s:g} s", file=sys.stderr)
    report = run_demo(config, status=status)
    if tty:
        print(file=sys.stderr)
    print(format_report(report, contract))
    return 0 if report.ok else 1
