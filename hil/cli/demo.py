"""``hil demo``: the whole system in one command (``--bus-only``: the bus demo)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.canbus.contract import load_contract
from hil.cli.options import add_bus_arguments, node_session, positive_seconds, resolve_bus


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo", help="the whole system in one command: simulator, daemon, damper ECU and the "
        "dashboard, in real time, then a summary and an HTML report",
        description="Drive Track A in closed loop and in real time, no CAN hardware and no vcan "
        "needed: the simulator sends the sensor frames, the daemon (hil run, bundled model) "
        "predicts, the damper ECU (hil ecu) commands the dampers in preview mode, and the "
        "daemon's API serves the live dashboard (its URL is printed). They run as three "
        "processes on python-can's udp_multicast bus, kept on this host; --iface vcan0 runs "
        "the same processes on SocketCAN, --interface virtual as threads of one process on "
        "the in-process bus (overloaded on two cores: see docs/demo.md). A status line "
        "shows cycle latency, missed cycles, the ECU's mode and the vertical RMS so far. "
        "Meanwhile a second process drives the same road with the passive and skyhook "
        "controllers (lockstep) for comparison. At the end: latency percentiles, missed "
        "cycles, ECU modes, the ride comfort of the three, the model's phase lead on the "
        "obstacles, and OUT/demo.json and OUT/demo.html. Ctrl-C (or SIGTERM) ends it with the "
        "summary so far. --bus-only runs the bus demo instead: the sensor nodes, a rogue node "
        "injecting faults and an E2E-checking receiver (also on --iface vcan0).",
        epilog="Examples: hil demo | hil demo --duration 20s --no-compare | hil demo --iface "
        "vcan0 | hil demo --bus-only --iface vcan0 --duration 10",
    )
    p.add_argument("--duration", type=positive_seconds, default=None, metavar="SECONDS",
                   help="track time to drive (default: 60 s; --bus-only: 10 s)")
    p.add_argument("--track", default="track_a", help="built-in track (default: track_a)")
    p.add_argument("--speed-kmh", type=float, default=60.0, help="default: 60")
    p.add_argument("--load-kg", type=float, default=5500.0,
                   help="total vehicle mass (default: 5500)")
    p.add_argument("--api-port", type=int, default=8080, metavar="PORT",
                   help="the dashboard's port (default: 8080; 0: none)")
    p.add_argument("--no-api", action="store_true", help="no API and dashboard")
    p.add_argument("--no-compare", action="store_true",
                   help="skip the passive and skyhook runs of the same drive")
    p.add_argument("--no-lead", action="store_true",
                   help="skip the model's phase lead at the end (an offline run of the "
                   "bundled model over the drive: seconds here, many minutes on an emulated "
                   "machine)")
    p.add_argument("--out", type=Path, default=Path("runs/demo"),
                   help="where demo.json and demo.html go (default: runs/demo)")
    p.add_argument("--start-timeout", type=positive_seconds, default=60.0, metavar="SECONDS",
                   help="how long the daemon and the ECU processes may take to start "
                   "(default: 60 s; more on a slow or emulated machine)")
    bus = p.add_argument_group("the bus demo (--bus-only)")
    bus.add_argument("--bus-only", action="store_true",
                     help="only the sensor nodes, a fault injector and an E2E receiver (on "
                     "the in-process bus, or the SocketCAN device --iface names)")
    bus.add_argument("--no-faults", action="store_true",
                     help="do not inject corrupt, replayed and foreign frames")
    bus.add_argument("--record", metavar="FILE", default=None,
                     help="also record the bus with python-can's writer for the file's "
                     "extension (.log candump, .asc, .blf, .csv)")
    add_bus_arguments(p, default_interface="udp_multicast")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.bus_only:
        return _bus_only(args)
    from hil.errors import HilError
    from hil.harness.demo import DemoConfig, format_summary, run_demo

    if args.record or args.no_faults:
        raise HilError("--record and --no-faults belong to the bus demo (--bus-only)")
    interface, channel = resolve_bus(args, virtual_channel="")
    config = DemoConfig(duration_s=args.duration or 60.0, track=args.track,
                        speed_kmh=args.speed_kmh, total_mass_kg=args.load_kg,
                        # No channel given: the demo draws a fresh one (a multicast group).
                        interface=interface, channel=channel if args.channel else None,
                        api_port=None if args.no_api or not args.api_port else args.api_port,
                        compare=not args.no_compare, lead=not args.no_lead,
                        out_dir=args.out,
                        start_timeout_s=args.start_timeout)
    tty = sys.stderr.isatty()

    def say(line: str) -> None:
        print(("\n" if tty else "") + f"hil demo: {line}", file=sys.stderr, flush=True)

    def status(line: str) -> None:
        if tty:
            print("\r" + line + "\x1b[K", end="", file=sys.stderr, flush=True)

    from hil.sim.kernel import fallback_note

    if note := fallback_note():
        say(note)
    say(f"{config.track} at {config.speed_kmh:g} km/h, {config.duration_s:g} s in real time "
        f"on {interface}: simulator, daemon, damper ECU"
        + ("" if config.api_port is not None else ", no API"))
    with node_session("hil.harness.demo", "hil demo", log_lines=False) as stop:
        report = run_demo(config, status=status, say=say, stop=stop)
    if tty:
        print(file=sys.stderr)
    print(format_summary(report))
    return 0


def _bus_only(args: argparse.Namespace) -> int:
    from hil.harness.bus_demo import BusDemoConfig, format_report, run_bus_demo

    if args.interface == "udp_multicast":  # the system demo's default: this one's is virtual
        args.interface = "virtual"
    interface, channel = resolve_bus(args, virtual_channel="hil-demo")
    contract = load_contract(args.dbc)
    config = BusDemoConfig(duration_s=args.duration or 10.0, interface=interface,
                           channel=channel, inject_faults=not args.no_faults,
                           record_path=args.record, dbc_path=args.dbc)
    tty = sys.stderr.isatty()

    def status(line: str) -> None:
        if tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)

    print(f"hil demo: {interface} bus {channel!r}, {config.duration_s:g} s", file=sys.stderr)
    with node_session("hil.harness.bus_demo", "hil demo", log_lines=False) as stop:
        report = run_bus_demo(config, status=status, stop=stop)  # SIGTERM ends it as Ctrl-C
    if tty:
        print(file=sys.stderr)
    print(format_report(report, contract))
    return 0
