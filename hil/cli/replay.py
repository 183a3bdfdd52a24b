"""``hil replay``: a CAN trace onto a bus with its recorded timing."""

from __future__ import annotations

import argparse
import textwrap

from hil.cli.options import (
    add_bus_arguments,
    fault_argument,
    positive_float,
    positive_seconds,
    resolve_bus,
)

#: The sensor nodes' messages: what ``--inputs-only`` keeps of a bench recording.
INPUT_SENDERS = ("IMU", "WheelSpeed", "Dampers")


def non_negative_seconds(text: str) -> float:
    if text.strip() in ("0", "0s", "0ms"):
        return 0.0
    return positive_seconds(text)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "replay", help="send a CAN trace (.blf .asc .log .mf4 .trc .csv) onto a bus with its "
        "recorded timing",
        description=textwrap.fill(
            "Send the frames of a trace at their recorded times: each frame's send time is "
            "its own timestamp from the trace's first frame, divided by --speed, on a "
            "monotonic clock, so nothing drifts however long it runs. Frames go out "
            "unchanged (alive counters and CRCs as recorded), except that with --loop each "
            "later pass continues every protected message's alive counter from the pass "
            "before and recomputes its CRC, so a receiver sees no counter jump at the seam. "
            "Error frames are skipped. At the end "
            "it reports the frames sent and how late they went out against the trace "
            "(median, 99th percentile, max).", width=88, break_on_hyphens=False),
        epilog="Examples:\n  hil replay runs/pvs9.blf --iface vcan0\n"
        "  hil replay bench.log --iface vcan0 --speed 2 --start 120s --duration 30s\n"
        "  hil replay bench.blf --iface vcan0 --inputs-only --loop   # a recorded run's "
        "sensors into a live daemon",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("trace", metavar="TRACE", help="the trace file; format by suffix")
    add_bus_arguments(p, default_interface="socketcan")
    p.add_argument("--speed", type=positive_float, default=1.0,
                   help="playback speed, 2 = twice as fast (default: %(default)s)")
    p.add_argument("--start", dest="start_s", type=non_negative_seconds, default=0.0,
                   metavar="TIME", help="begin this far into the trace, e.g. 120s")
    p.add_argument("--duration", dest="duration_s", type=positive_seconds, default=None,
                   metavar="TIME", help="send this much of the trace (trace time), e.g. 30s")
    p.add_argument("--loop", action="store_true",
                   help="start again at the end, until Ctrl-C; alive counters and CRCs "
                   "continue across passes")
    sel = p.add_argument_group("which frames")
    sel.add_argument("--only", metavar="IDS", default=None,
                     help="send only these: comma-separated ids (0x0A0) or DBC message names")
    sel.add_argument("--exclude", metavar="IDS", default=None,
                     help="never send these (ids or message names)")
    sel.add_argument("--inputs-only", action="store_true",
                     help="only the sensor nodes' frames (IMU, wheel speeds, suspension "
                     "travel): replay a bench recording into a live daemon and ECU")
    faults = p.add_argument_group("fault injection (docs/faults.md)")
    faults.add_argument(
        "--inject", type=fault_argument("from the first frame sent"), action="append",
        default=[], metavar="FAULT",
        help="a fault in the replayed frames, KIND:TARGET[=ARG]@START[+DURATION], START in "
        "seconds from the first frame sent: drop, delay (=30ms), repeat (=N), "
        "freeze-counter, corrupt-crc, stick (MSG.SIGNAL[=VALUE]), slow (=2) of a DBC "
        "message, or burst:ID=FRAMES_PER_S; e.g. drop:ImuAccel@10+0.2. Repeatable. The "
        "replay then also listens for PredStatus and DamperStatus and reports when the "
        "daemon flagged each fault and the ECU fell back")
    faults.add_argument(
        "--fault-api", type=int, default=None, metavar="PORT",
        help="serve GET/POST /faults on 127.0.0.1:PORT while replaying, to inject faults "
        "by hand (POST needs the HIL_API_TOKEN bearer token; e.g. curl -H 'Authorization: "
        "Bearer $HIL_API_TOKEN' -d '{\"fault\": \"drop:ImuAccel@+0+0.2\"}' "
        "127.0.0.1:PORT/faults)")
    p.add_argument("--spin-us", type=float, default=200.0, metavar="US",
                   help="busy-wait this long before each send for precise timing; 0 sleeps "
                   "only (default: %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", metavar="FILE", help="also write the report as JSON")
    p.set_defaults(func=run)


def parse_ids(text: str | None, contract) -> frozenset[int] | None:  # type: ignore[no-untyped-def]
    from hil.errors import HilError

    if text is None:
        return None
    out = set()
    for item in (t.strip() for t in text.split(",")):
        if not item:
            continue
        if item in contract.messages:
            out.add(contract.message(item).frame_id)
            continue
        try:
            out.add(int(item, 16))  # ids are hex, as candump writes them, 0x optional
        except ValueError:
            raise HilError(f"{item!r} is neither a frame id nor a message of the DBC "
                           f"({', '.join(contract.messages)})") from None
    return frozenset(out)


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    from collections import Counter

    from tqdm import tqdm

    from hil.canbus.contract import load_contract
    from hil.canbus.factory import make_bus
    from hil.cli.options import node_session
    from hil.clock import MonotonicClock
    from hil.errors import HilError
    from hil.jsonsafe import json_safe
    from hil.trace.formats import read_trace, trace_format
    from hil.trace.player import LoopCounters, Player, ReplayWindow

    fmt = trace_format(args.trace)
    frames = read_trace(args.trace)
    first = next(frames, None)  # a bad file fails before the bus opens
    frames.close()
    if first is None:
        raise HilError(f"{args.trace}: no frames")
    contract = load_contract(args.dbc)
    only = parse_ids(args.only, contract)
    if args.inputs_only:
        inputs = frozenset(m.frame_id for m in contract.messages.values()
                           if set(m.senders) & set(INPUT_SENDERS))
        only = inputs if only is None else only & inputs
    window = ReplayWindow(speed=args.speed, start_s=args.start_s, duration_s=args.duration_s,
                          loop=args.loop, only_ids=only,
                          exclude_ids=parse_ids(args.exclude, contract) or frozenset())
    interface, channel = resolve_bus(args, virtual_channel="hil-replay")
    bus = make_bus(interface, channel, send_only=True)
    clock = MonotonicClock()
    faulting = bool(args.inject) or args.fault_api is not None
    if faulting:
        from hil.faults.session import FaultSession

        session = FaultSession(bus, contract, clock, [f for g in args.inject for f in g],
                               interface, channel, api_port=args.fault_api)
        bus = session.bus
    bar = tqdm(desc=f"replay {args.trace}", unit="s", disable=True if args.quiet else None,
               bar_format="{desc}: {n:.1f} s of trace [{elapsed}, {rate_fmt}]{postfix}")

    def progress(report, trace_s: float) -> None:  # type: ignore[no-untyped-def]
        bar.update(trace_s - bar.n)
        bar.set_postfix_str(f"{report.total_sent} frames, late p99 "
                            f"{report.lateness.percentile(99) * 1e6:.0f} µs", refresh=False)

    print(f"hil replay: {args.trace} ({fmt.name}) -> {interface} {channel}, speed "
          f"{args.speed:g}" + (", looping" if args.loop else ""), file=sys.stderr)
    try:
        if faulting:
            session.start()
            if (line := session.endpoint_line()) is not None:
                print(f"hil replay: {line}", file=sys.stderr, flush=True)
        with node_session("hil.replay", "hil replay") as stop:
            player = Player(bus, lambda: read_trace(args.trace), clock, window,
                            spin_s=max(args.spin_us, 0.0) * 1e-6, progress=progress,
                            counters=LoopCounters(contract) if args.loop else None)
            report = player.run(stop)
    finally:
        bar.close()
        if faulting:
            session.stop()  # after a moment for the daemon's and ECU's last reactions
        bus.shutdown()
    names = Counter({contract.label(fid): n for fid, n in report.sent.items()})
    late = report.lateness.summary()
    print(f"sent        {report.total_sent} frames, {report.trace_span_s:.3f} s of trace in "
          f"{report.wall_s:.3f} s, {report.passes} pass(es)"
          + (" (interrupted)" if report.interrupted else ""))
    for name, n in sorted(names.items()):
        print(f"  {name:<18} {n:>9}")
    for reason, n in sorted(report.skipped.items()):
        print(f"skipped     {n} ({reason})")
    if report.rewritten:
        print(f"counters    {report.rewritten} frame(s) of later passes sent with their alive "
              "counter continued and the CRC recomputed")
    if report.out_of_order:
        print(f"order       {report.out_of_order} frame(s) stamped earlier than the one before "
              "them, sent at once")
    if late["count"]:
        print(f"late        p50 {late['p50_s'] * 1e6:.0f} µs, p99 {late['p99_s'] * 1e6:.0f} µs,"
              f" max {late['max_s'] * 1e6:.0f} µs against the trace's timestamps (send call "
              "returned; last frame "
              f"{report.last_lateness_s * 1e6:.0f} µs)")
    outcomes = session.outcomes() if faulting else []
    if outcomes:
        from hil.faults.monitor import format_outcomes

        print(format_outcomes(outcomes))
    if args.json:
        info = {"trace": args.trace, "format": fmt.name, "interface": interface,
                "channel": channel, "window": {"speed": args.speed, "start_s": args.start_s,
                                               "duration_s": args.duration_s,
                                               "loop": args.loop},
                "sent_by_message": dict(sorted(names.items())), **report.as_dict(),
                "faults": [o.as_dict() for o in outcomes]}
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(json_safe(info), fh, indent=1)
            fh.write("\n")
    if not report.total_sent and not report.interrupted:
        print(f"hil replay: nothing sent: no frame of {args.trace} is in the window and passes "
              "the filters", file=sys.stderr)
        return 1
    return 0
