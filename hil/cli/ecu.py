"""``hil ecu``: the simulated MR-damper ECU on a CAN bus."""

from __future__ import annotations

import argparse

from hil.cli.options import (
    add_scheduling_arguments,
    node_session,
    pin_from_args,
    positive_float,
    positive_seconds,
    realtime_from_args,
)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "ecu", help="the simulated MR-damper ECU: IMU, travel and predictions in, four damper "
        "currents out every 5 ms",
        description="Listen to ImuAccel, ImuRate, WheelSpeeds, SuspensionTravel and the "
        "predictor's PredHeave/PredPitch/PredRoll/PredStatus (CRC and alive counters checked), "
        "and every control cycle send DamperCmd (four coil currents) and, every 20 ms and at "
        "every mode change, DamperStatus. Modes: passive (fixed current), skyhook (semi-active, "
        "from the IMU's body velocity and the travel sensors' damper velocity) and preview "
        "(skyhook plus a feed-forward from the predicted band energies). A stale, corrupt or "
        "invalid prediction drops preview to skyhook in the cycle that sees it; preview resumes "
        "after a healthy 0.5 s. A lost IMU or travel sensor goes to a fixed medium current "
        "(fail-safe). Every transition is logged. docs/ecu.md describes the laws; "
        "configs/ecu.toml lists every key.",
        epilog="Examples: hil ecu --iface vcan0 | hil ecu --iface vcan0 --mode skyhook | "
        "hil ecu --interface virtual --duration 5s --json ecu.json",
    )
    p.add_argument("--config", metavar="FILE", help="TOML file with an [ecu] table")
    bus = p.add_argument_group("CAN bus")
    bus.add_argument("--interface", default=None, metavar="NAME",
                     help="python-can interface (default: socketcan; virtual = in-process)")
    bus.add_argument("--iface", "--channel", dest="channel", default=None, metavar="CHANNEL",
                     help="channel, e.g. vcan0 or can0 (default: vcan0)")
    bus.add_argument("--dbc", default=None, metavar="FILE",
                     help="CAN database (default: the bundled dbc/pigcnn_bus.dbc)")
    bus.add_argument("--no-kernel-filters", dest="kernel_filters", action="store_false",
                     default=None, help="receive every frame instead of only those it reads")
    ctl = p.add_argument_group("control")
    ctl.add_argument("--mode", choices=("passive", "skyhook", "preview"), default=None,
                     help="the mode to run when the inputs allow it (default: preview)")
    ctl.add_argument("--cycle-ms", type=positive_float, default=None,
                     help="control cycle period in ms (default: 5)")
    ctl.add_argument("--vehicle", default=None, metavar="NAME|FILE",
                     help="the vehicle whose geometry places the corners and the IMU "
                     "(default: lcf_van)")
    ctl.add_argument("--prediction-timeout-ms", type=positive_float, default=None,
                     help="no valid prediction for this long: skyhook (default: 50)")
    out = p.add_argument_group("run and report")
    out.add_argument("--duration", dest="duration_s", type=positive_seconds, default=None,
                     help="stop after this long, e.g. 60s (default: until SIGINT/SIGTERM)")
    out.add_argument("--status-every", dest="status_every_s", type=positive_seconds,
                     default=None, help="one status line on stderr this often (default: 5s)")
    out.add_argument("--quiet", action="store_true", help="no status or transition lines")
    out.add_argument("--json", metavar="FILE", help="also write the summary as JSON on exit")
    add_scheduling_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from sim_ecu.config import load_config
    from sim_ecu.node import EcuNode

    keys = ("interface", "channel", "dbc", "kernel_filters", "mode", "cycle_ms", "vehicle",
            "duration_s", "status_every_s")
    overrides = {k: getattr(args, k) for k in keys}
    if args.prediction_timeout_ms is not None:
        overrides["modes.prediction_timeout_s"] = args.prediction_timeout_ms * 1e-3
    if args.quiet:
        overrides["status_every_s"] = 0.0
    config = load_config(args.config).with_overrides(overrides)
    pin_from_args(args, "hil ecu")
    with node_session("hil.ecu", "hil ecu", log_lines=not args.quiet) as stop:
        node = EcuNode(config)
        print(f"hil ecu: {config.interface} {config.channel}, mode {config.mode}, cycle "
              f"{config.cycle_ms:g} ms, vehicle {config.vehicle}", file=sys.stderr)
        realtime_from_args(args, "hil ecu")
        node.run(stop)
    print(node.summary())
    if args.json:
        from hil.jsonsafe import json_safe

        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(json_safe(node.summary_dict()), fh, indent=1)
            fh.write("\n")
    return 0
