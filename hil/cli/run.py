"""``hil run``: the real-time predictor daemon on a CAN bus."""

from __future__ import annotations

import argparse

from hil.cli.options import (
    add_scheduling_arguments,
    node_session,
    pin_from_args,
    positive_float,
    positive_int,
    positive_seconds,
    realtime_from_args,
)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run", help="the real-time PI-GCNN daemon: IMU and wheel-speed frames in, predicted "
        "vibration energy out, every cycle",
        description="Subscribe (with kernel filters) to the DBC's ImuAccel, ImuRate and "
        "WheelSpeeds frames, run the PI-GCNN on the incremental CWT of the latest window every "
        "cycle, and send PredHeave, PredPitch, PredRoll and PredStatus (alive counters, CRCs) "
        "plus PredHeartbeat. Faulty or stale input marks the prediction invalid with a reason "
        "bit; it resumes by itself after a healthy window. Runs until SIGINT/SIGTERM (or "
        "--duration), then sends a final invalid status, prints per-stage latency and the "
        "fault counts, and exits 0. Settings come from the defaults, then --config, then the "
        "flags; configs/daemon.toml lists every key.",
        epilog="Examples: hil run --iface vcan0 | hil run --interface virtual --duration 10s | "
        "hil run --config configs/daemon.toml --backend torch --json run.json",
    )
    p.add_argument("--config", metavar="FILE", help="TOML file with a [daemon] table")
    bus = p.add_argument_group("CAN bus")
    bus.add_argument("--interface", default=None, metavar="NAME",
                     help="python-can interface (default: socketcan; virtual = in-process)")
    bus.add_argument("--iface", "--channel", dest="channel", default=None, metavar="CHANNEL",
                     help="channel, e.g. vcan0 or can0 (default: vcan0)")
    bus.add_argument("--dbc", default=None, metavar="FILE",
                     help="CAN database (default: the bundled dbc/pigcnn_bus.dbc)")
    bus.add_argument("--no-kernel-filters", dest="kernel_filters", action="store_false",
                     default=None, help="receive every frame (unrelated ones are counted as "
                     "rejects) instead of only the input frames")
    model = p.add_argument_group("model")
    model.add_argument("--model", default=None, metavar="CARD",
                       help="model card (model.json; default: the bundled PI-GCNN)")
    model.add_argument("--backend", choices=("onnxruntime", "torch"), default=None,
                       help="inference backend (default: onnxruntime; torch is the fallback "
                       "and sets ReasonDegraded)")
    model.add_argument("--threads", type=positive_int, default=None,
                       help="inference threads (default: 1)")
    cyc = p.add_argument_group("cycle and input health")
    cyc.add_argument("--cycle-ms", type=positive_float, default=None,
                     help="control cycle period in ms (default: 10)")
    cyc.add_argument("--imu-gap-limit-ms", type=positive_float, default=None,
                     help="IMU silence that marks the prediction stale (default: 20)")
    cyc.add_argument("--wheel-timeout-ms", type=positive_float, default=None,
                     help="wheel-speed silence that marks it stale (default: 50)")
    api = p.add_argument_group("HTTP API and dashboard")
    api.add_argument("--api-port", type=int, default=None, metavar="PORT",
                     help="serve the API and the dashboard on this port (default: 8080; 0 = "
                     "no API)")
    api.add_argument("--api-host", default=None, metavar="ADDR",
                     help="address to listen on (default: 127.0.0.1; another one logs a "
                     "warning)")
    api.add_argument("--no-api", action="store_true", help="no HTTP API (same as --api-port 0)")
    out = p.add_argument_group("run and report")
    out.add_argument("--duration", dest="duration_s", type=positive_seconds, default=None,
                     help="stop after this long, e.g. 60s (default: until SIGINT/SIGTERM)")
    out.add_argument("--status-every", dest="status_every_s", type=positive_seconds,
                     default=None, help="one status line on stderr this often (default: 5s)")
    out.add_argument("--quiet", action="store_true", help="no status lines")
    out.add_argument("--json", metavar="FILE", help="also write the summary as JSON on exit")
    add_scheduling_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    from pathlib import Path

    from service.config import load_config
    from service.daemon import Daemon, open_runner
    from service.report import summary_dict

    keys = ("interface", "channel", "dbc", "kernel_filters", "model", "backend", "threads",
            "cycle_ms", "imu_gap_limit_ms", "wheel_timeout_ms", "duration_s", "status_every_s",
            "api_port", "api_host")
    overrides = {k: getattr(args, k) for k in keys}
    if args.quiet:
        overrides["status_every_s"] = 0.0
    if args.no_api:
        overrides["api_port"] = 0
    config = load_config(args.config).with_overrides(overrides)
    pin_from_args(args, "hil run")
    with node_session("hil.run", "hil run") as stop:
        runner = open_runner(config)
        daemon = Daemon(config, runner, model_dir=Path(config.api_model_dir))
        print(f"hil run: {config.interface} {config.channel}, model {runner.card_path} "
              f"({runner.backend}, {runner.threads} thread(s)), cycle {config.cycle_ms:g} ms",
              file=sys.stderr)
        api = start_api(daemon, config)
        realtime_from_args(args, "hil run")  # after the API's threads: they stay normal
        try:
            daemon.run(stop)
        finally:
            if api is not None:
                api.stop()
    print(daemon.summary())
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(summary_dict(daemon), fh, indent=1)
            fh.write("\n")
    return 0


def start_api(daemon, config):  # type: ignore[no-untyped-def]
    """The HTTP API beside the daemon (None with api_port 0)."""
    if not config.api_port:
        return None
    from service.api.server import ApiServer

    api = ApiServer(daemon, config.api_host, config.api_port, config.api_token,
                    stream_hz=config.api_stream_hz, nice=config.api_nice)
    api.start()
    return api
