"""``hil loop``: the closed hardware-in-the-loop (plant, predictor, damper ECU) and the
comparison of passive, skyhook and preview control."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from hil.cli.options import (
    add_fanout_arguments,
    fanout_from_args,
    fault_argument,
    node_session,
    positive_seconds,
    report_failures,
    report_resumed,
    resolve_bus,
)
from hil.errors import HilError


def _numbers(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of numbers: {text!r}"
                                         ) from None
    if not values or any(not v >= 0 for v in values):
        raise argparse.ArgumentTypeError(f"need one or more numbers >= 0: {text!r}")
    return values


def _controllers(text: str) -> tuple[str, ...]:
    from hil.harness.loop.closed_loop import CONTROLLERS

    names = tuple(v.strip() for v in text.split(",") if v.strip())
    bad = [n for n in names if n not in CONTROLLERS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"controllers are {', '.join(CONTROLLERS)}; got "
                                         f"{text!r}")
    return names


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "loop", help="the closed loop: simulator, predictor daemon and damper ECU on one bus; "
        "compares passive, skyhook and preview ride",
        description="Close the loop through the simulator: the plant sends the IMU, "
        "wheel-speed and suspension-travel frames, the daemon (hil run) predicts, the ECU "
        "(hil ecu) commands the four MR dampers, and the commanded currents become damper "
        "forces in the plant's next steps. Runs in one process on python-can virtual buses in "
        "lockstep virtual time (deterministic, as fast as the machine allows). Every track, "
        "speed and load runs with each controller (and skyhook and preview at each coil lag); "
        "the ISO 2631-1 Wk-weighted RMS, VDV, obstacle peaks, suspension travel and dynamic "
        "tyre load are printed and saved with plots, preview's change against skyhook per "
        "case. docs/ecu.md describes the laws and holds the measured table.",
        epilog="Examples: hil loop (the full comparison, 40 runs on every CPU) | "
        "hil loop track_b --speeds 60 --loads 5500 --lags 25 | "
        "hil loop track_a --controllers preview --speeds 60 --loads 5500 --lags 25 "
        "--duration 20s --inject stale@10-10.5",
    )
    p.add_argument("scenarios", nargs="*", metavar="SCENARIO", default=None,
                   help="built-in track or scenario file (default: track_a track_b)")
    p.add_argument("--controllers", type=_controllers, default=None,
                   help="comma-separated (default: passive,skyhook,preview); also oracle "
                   "(preview fed the true future energies) and mpc, mpc_rear: the "
                   "clairvoyant model-predictive controller, NON-CAUSAL (it reads the "
                   "plant's true state and, mpc, the true road ahead; mpc_rear plans the "
                   "rear corners only, on the road the front axle has met): a bound for any "
                   "semi-active law, not an ECU (docs/ecu.md)")
    p.add_argument("--speeds", type=_numbers, default=None, metavar="KMH,...",
                   help="constant speeds in km/h (default: 30,60)")
    p.add_argument("--loads", type=_numbers, default=None, metavar="KG,...",
                   help="total vehicle masses in kg (default: 3500,5500)")
    p.add_argument("--lags", type=_numbers, default=None, metavar="MS,...",
                   help="the dampers' coil time constants in ms (default: 20,40)")
    p.add_argument("--delay-ms", type=float, default=0.0,
                   help="an extra pure delay of every damper command, ms (default: 0)")
    p.add_argument("--duration", dest="duration_s", type=positive_seconds, default=None,
                   help="only this much of each track (default: the whole track)")
    p.add_argument("--seed", type=int, default=None,
                   help="another road and sensor-noise seed than the track's own")
    p.add_argument("--ecu-config", metavar="FILE",
                   help="the ECU's TOML configuration (laws, timeouts); default: built-in")
    p.add_argument("--inject", type=fault_argument("of track time; or stale|corrupt|invalid@T0-T1"),
                   action="append", default=[], metavar="FAULT",
                   help="a fault in what the nodes send, KIND:TARGET[=ARG]@START[+DURATION] "
                   "in track seconds: drop, delay (=30ms), repeat (=N), freeze-counter, "
                   "corrupt-crc, stick (MSG.SIGNAL[=VALUE]), slow (=2: a sensor clock at "
                   "half rate) of a DBC message, or burst:ID=FRAMES_PER_S; e.g. "
                   "drop:ImuAccel@10+0.2, stick:ImuRate.RateY_dps@10+0.5, "
                   "burst:0x7E0=4000@10+1. The first forms, stale|corrupt|invalid@T0-T1, "
                   "fault the daemon's predictions. Repeatable; the runs report when the "
                   "daemon flagged each and the ECU fell back (docs/faults.md)")
    rt = p.add_argument_group("real time (one case)")
    rt.add_argument("--realtime", action="store_true",
                    help="run in real time, each node on its own thread, instead of lockstep "
                    "(one track, speed, load, lag and controller)")
    rt.add_argument("--nodes", default="plant,daemon,ecu", metavar="NODE,...",
                    help="with --realtime, the nodes this process runs (the plant always); "
                    "on vcan0 run the others as 'hil run' and 'hil ecu' (default: all)")
    rt.add_argument("--interface", default="virtual", metavar="NAME",
                    help="with --realtime, the python-can interface (default: virtual)")
    rt.add_argument("--iface", "--channel", dest="channel", default=None, metavar="CHANNEL",
                    help="with --realtime, the channel, e.g. vcan0 (implies socketcan)")
    mpc = p.add_argument_group("the clairvoyant controller (mpc, mpc_rear; NON-CAUSAL)")
    mpc.add_argument("--mpc-horizon-ms", type=float, default=None,
                     help="how far ahead each plan is simulated (default: 400)")
    mpc.add_argument("--mpc-period-ms", type=float, default=None,
                     help="a decision every this long, a multiple of 5 ms (default: 20)")
    mpc.add_argument("--mpc-levels", type=_numbers, default=None, metavar="A,...",
                     help="constant currents a plan may hold instead of skyhook "
                     "(default: 0,0.5,2)")
    mpc.add_argument("--mpc-per-axle", action="store_true",
                     help="one action per axle instead of per corner (fewer plans)")
    mpc.add_argument("--mpc-tyre-weight", type=float, default=None,
                     help="the cost's weight of the squared dynamic tyre load (default: 20)")
    mpc.add_argument("--mpc-skyhook-only", action="store_true",
                     help="no plans but skyhook (with --mpc-true-skyhook: skyhook on the true "
                     "state, no planning)")
    mpc.add_argument("--mpc-true-skyhook", action="store_true",
                     help="a corner on skyhook takes the true-state skyhook's current, not "
                     "the ECU's (its estimated velocities)")
    mpc.add_argument("--mpc-stop-weight", type=float, default=None,
                     help="the cost of each corner and sample beyond a stop (default: 10)")
    p.add_argument("--out", default="runs/loop", metavar="DIR",
                   help="where comparison.md, comparison.json and the plots go "
                   "(default: runs/loop)")
    add_fanout_arguments(p, results_default="OUT/cases", what="run")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from tqdm import tqdm

    from hil.harness.loop.compare import Matrix, markdown_table, rows_with_change, run_matrix, save
    from sim_ecu.config import load_config

    if args.delay_ms < 0:
        raise HilError("--delay-ms must not be negative")
    mpc_config = _mpc_config(args)
    if args.duration_s is not None and args.duration_s <= 1.0:
        raise HilError(f"--duration {args.duration_s:g}s: the ride metrics skip the track's "
                       "first second; give more than 1 s")
    matrix = Matrix()
    changes = {"tracks": tuple(args.scenarios) if args.scenarios else None,
               "speeds_kmh": args.speeds, "loads_kg": args.loads, "lags_ms": args.lags,
               "controllers": args.controllers, "duration_s": args.duration_s,
               "seed": args.seed, "delay_ms": args.delay_ms}
    matrix = dataclasses.replace(matrix, **{k: v for k, v in changes.items() if v is not None})
    cases = matrix.cases()
    if args.inject:
        faults = tuple(f for group in args.inject for f in group)
        cases = [dataclasses.replace(c, faults=faults) for c in cases]
    ecu_config = load_config(args.ecu_config)
    from hil.sim.kernel import fallback_note

    if note := fallback_note():
        print(f"hil loop: {note}", file=sys.stderr)
    if args.realtime:
        return _realtime(args, cases, ecu_config)
    command = "hil loop " + " ".join(shlex.quote(a) for a in sys.argv[2:]) \
        if sys.argv[1:2] == ["loop"] else "hil loop"
    options = fanout_from_args(args, str(Path(args.out) / "cases"))
    print(f"hil loop: {len(cases)} runs ({', '.join(matrix.tracks)}; "
          f"{', '.join(matrix.controllers)}) {options.describe(len(cases))}", file=sys.stderr)
    with tqdm(total=len(cases), desc="loop", unit="run", disable=None) as bar:
        finished = [0]

        def done(result) -> None:  # type: ignore[no-untyped-def]
            finished[0] += 1
            bar.set_postfix_str(result.case.label, refresh=False)
            bar.update(1)
            if bar.disable:  # no terminal: a line per run instead of the bar
                print(f"hil loop: {finished[0]}/{len(cases)} {result.case.label} "
                      f"({result.wall_s:.0f} s)", file=sys.stderr, flush=True)

        extra = {}
        if any(c.controller.startswith("mpc") for c in cases):
            extra["mpc_config"] = mpc_config
        outcome = run_matrix(cases, options, on_result=done, ecu_config=ecu_config, **extra)
    report_resumed("hil loop", outcome.resumed, options.store, "runs")
    results = outcome.finished("hil loop")
    rows = rows_with_change(results)
    print(markdown_table(rows))
    paths = save(results, Path(args.out), command)
    from hil.harness.loop.compare import summary_lines

    for line in summary_lines(rows):
        print(line)
    for r in results:
        if r.case.faults:
            from hil.faults.monitor import format_outcomes

            print(f"{r.case.label}: ECU transitions "
                  + "; ".join(f"{t['to']}@{t['time_s']:.3f}s" for t in r.ecu["transitions"]))
            print(format_outcomes(r.fault_outcomes))
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return report_failures("hil loop", outcome.failures)


def _mpc_config(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    import dataclasses

    from hil.harness.loop.mpc import MpcConfig

    changes = {"horizon_s": None if args.mpc_horizon_ms is None else args.mpc_horizon_ms * 1e-3,
               "period_s": None if args.mpc_period_ms is None else args.mpc_period_ms * 1e-3,
               "tyre_weight": args.mpc_tyre_weight,
               "stop_weight": args.mpc_stop_weight,
               "per_corner": False if args.mpc_per_axle else None,
               "levels_a": () if args.mpc_skyhook_only else args.mpc_levels,
               "true_skyhook": args.mpc_true_skyhook or None}
    try:
        return dataclasses.replace(MpcConfig(), **{k: v for k, v in changes.items()
                                                   if v is not None})
    except ValueError as exc:
        raise HilError(f"hil loop: {exc}") from None


def _realtime(args: argparse.Namespace, cases, ecu_config) -> int:  # type: ignore[no-untyped-def]
    import json

    from hil.harness.loop.closed_loop import NODES, run_realtime
    from hil.harness.loop.compare import _runner
    from hil.jsonsafe import json_safe

    if len(cases) != 1:
        raise HilError(f"--realtime runs one case; this selection has {len(cases)} (give one "
                       "track, --controllers, --speeds, --loads and --lags each)")
    nodes = tuple(n.strip() for n in args.nodes.split(",") if n.strip())
    if not set(nodes) <= set(NODES) or "plant" not in nodes:
        raise HilError(f"--nodes: choose from {', '.join(NODES)}, the plant among them")
    interface, channel = resolve_bus(args, virtual_channel="")  # "": a fresh one per run
    case = cases[0]
    runner = _runner() if "daemon" in nodes else None
    print(f"hil loop: real time, {case.label}, nodes {','.join(nodes)} on {interface} "
          f"{args.channel or '(in-process)'}", file=sys.stderr)
    with node_session("hil.harness.loop", "hil loop", log_lines=False) as stop:
        result = run_realtime(case, nodes=nodes, interface=interface, channel=channel or None,
                              runner=runner, ecu_config=ecu_config, stop=stop)
    m = result.metrics
    print(f"track time {result.record.duration_s:.2f} s in {result.wall_s:.2f} s; plant "
          f"cycles {result.plant_cycles}, late {result.plant_late_cycles}")
    print(f"Wk RMS {m.wk_rms_mps2:.3f} m/s², VDV {m.vdv_mps175:.2f} m/s^1.75, peak "
          f"{m.peak_accel_mps2:.2f} m/s²")
    if result.ecu is not None:
        print("ECU cycles per mode: " + ", ".join(f"{k} {v}" for k, v in
                                                  sorted(result.ecu["mode_cycles"].items())))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "realtime.json").write_text(json.dumps(json_safe({
        "case": case.label, "wall_s": result.wall_s, "plant_cycles": result.plant_cycles,
        "plant_late_cycles": result.plant_late_cycles, "metrics": m.as_dict(),
        "ecu": result.ecu, "daemon": result.daemon}), indent=1) + "\n", encoding="utf-8")
    print(f"wrote {out / 'realtime.json'}")
    return 0
