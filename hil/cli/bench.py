"""``hil bench``: the daemon's benchmarks (numbers for the docs, not tests)."""

from __future__ import annotations

import argparse

from hil.cli.options import (
    add_bus_arguments,
    add_fanout_arguments,
    fanout_from_args,
    non_negative_int,
    positive_float,
    positive_seconds,
    report_failures,
    report_resumed,
    resolve_bus,
)

#: Where ``hil bench faults`` keeps each finished case.
FAULTS_RESULTS = "runs/bench-faults/cases"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "bench", help="benchmarks: incremental CWT, inference, daemon latency, ingest, jitter",
        description="cwt: the incremental CWT per cycle against pywt.cwt(method='fft') of the "
        "same window. inference: the bundled model back to back and once per 10 ms. daemon: "
        "the daemon in real time on a virtual bus with the DBC's nominal traffic, the process "
        "pinned to one CPU core (the traffic generator shares it): per-stage latency and "
        "missed deadlines. ingest: the same with the bus filled to --ingest-fps frames/s and "
        "the kernel filters off, frames sent vs received. jitter: a 1 ms sleep loop alone, "
        "the platform's own stalls (the floor under missed deadlines). replay: a simulated "
        "drive's sensor traffic replayed onto a bus (--interface virtual, or --iface vcan0) "
        "and received in the same process: the error of each frame's arrival against the "
        "trace's timestamps, with a plain sleep and with the default busy-wait. swap: 'daemon' "
        "with the HTTP API on loopback and a client swapping the model every --swap-every "
        "(upload, rollback, ...) while polling like the dashboard: the swap cycles' duration "
        "and the misses among them against all. suite: all of it in one run, each figure "
        "against its anchor (the seed's GPU timings and model size, pywt's CWT, PyTorch "
        "eager), written as JSON (--json, default runs/bench/suite.json) and as the Markdown "
        "page --markdown (default docs/benchmarks.md); about 6 minutes with the defaults "
        "(--duration for each daemon run, --drive for the offline drive). faults: each fault "
        "of a fixed list (dropouts, half rate, stuck, saturated, late, repeated, frozen "
        "counters, corrupt CRCs, a bus-load burst, the predictions' own faults) injected at "
        "1 s into a 5 s closed-loop run in lockstep (Track A, 60 km/h, 5500 kg, preview): when "
        "the daemon flagged it, when the ECU fell back and to what, when both came back "
        "(--only NAME for the cases whose name has it; each case a task of --jobs, kept in "
        "--results-dir so that a rerun resumes; about 2 minutes in one process; "
        "docs/faults.md). "
        "restart: a drive's sensor traffic in real time on a host-local udp_multicast bus, "
        "hil ecu and hil run as processes; once the ECU is in preview the daemon gets "
        "SIGKILL and is started again: its start-up time, the time to valid predictions, "
        "what the ECU did in the gap (--duration: the drive, default 60s). ecu: the damper "
        "ECU's cycle compute (its inputs taken, its controller stepped) in a lockstep closed "
        "loop on Track B with skyhook, --duration of track (at most the whole track). loop: the "
        "whole loop in real time as hil demo runs it (the plant in this process, hil run and "
        "hil ecu as processes; no API, comparison or phase lead) for --duration of track: the "
        "CPU cores each node used (CPU seconds per second, from /proc) and their total, the "
        "daemon's valid cycles and the plant's late ones. offline: a --drive long simulated "
        "drive scored as hil eval scores a condition (--backend: the card's ONNX graph in "
        "batches, or torch), simulation timed apart. trace: a --drive long bench recording "
        "(the daemon over a PVS-layout drive in lockstep) made, then hil eval --trace of it "
        "as a child: wall time and its peak resident memory.",
        epilog="Examples: hil bench cwt | hil bench daemon --duration 600s --json d.json | "
        "hil bench ingest --duration 60s | hil bench replay --duration 60s --iface vcan0 | "
        "hil bench suite | hil bench faults --only stuck | hil bench ecu --duration 20s | "
        "hil bench loop --duration 30s | hil bench offline | hil bench trace --trace-file "
        "runs/pvs9-bench.blf",
    )
    p.add_argument("case", choices=("cwt", "inference", "daemon", "ingest", "jitter", "replay",
                                   "swap", "suite", "faults", "restart", "ecu", "loop",
                                   "offline", "trace"))
    p.add_argument("--duration", type=positive_seconds, default=60.0,
                   help="daemon/ingest run time (default: 60s; the target is stated for 600s)")
    p.add_argument("--cpu", type=non_negative_int, default=0,
                   help="CPU core to pin the process to (default: 0)")
    p.add_argument("--ingest-fps", type=positive_float, default=4000.0,
                   help="total frames/s on the bus for 'ingest' (default: 4000)")
    p.add_argument("--backend", choices=("onnxruntime", "torch"), default="onnxruntime")
    p.add_argument("--model", metavar="CARD", default=None,
                   help="'inference': the model card to time (default: the bundled model)")
    p.add_argument("--swap-every", type=positive_seconds, default=1.0,
                   help="'swap': one model swap this often (default: 1s)")
    p.add_argument("--flood", action="store_true",
                   help="'swap': swap while the bus is filled to --ingest-fps frames/s with "
                   "unrelated frames and the kernel filters are off, as 'ingest' does")
    p.add_argument("--api-nice", type=int, default=10, choices=range(20), metavar="0-19",
                   help="'swap': how much lower (OS nice) the API's threads run than the cycle "
                   "(default: 10, as hil run; 0: equal)")
    p.add_argument("--drive", type=positive_seconds, default=915.0,
                   help="'suite', 'offline', 'trace': the offline drive's length (default: "
                   "915s, PVS 9's)")
    p.add_argument("--trace-file", metavar="FILE", default=None,
                   help="'trace': score this bench recording, made there first if missing "
                   "(default: made in a temporary folder)")
    p.add_argument("--device", default="auto", metavar="DEVICE",
                   help="'suite': the torch device of its accelerator section: auto (CUDA "
                   "when present, else none), none, or a device such as cuda:1 (cpu runs the "
                   "section's code on the CPU)")
    p.add_argument("--markdown", metavar="FILE", default="docs/benchmarks.md",
                   help="'suite': the Markdown page to write (default: docs/benchmarks.md)")
    p.add_argument("--only", metavar="NAME", default=None,
                   help="'faults': only the cases whose name contains NAME (e.g. stuck)")
    p.add_argument("--json", metavar="FILE", help="also write the result as JSON")
    add_bus_arguments(p, default_interface="virtual")
    add_fanout_arguments(p, results_default=FAULTS_RESULTS, what="fault case",
                         only_for="faults")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from hil.harness import bench

    if args.case == "suite":
        return _suite(args)
    if args.case == "faults":
        return _faults(args)
    if args.case == "restart":
        from hil.harness.restart import format_restart, run_restart

        result = run_restart(drive_s=args.duration)
        print(format_restart(result))
        if args.json:
            with open(args.json, "w", encoding="utf-8") as fh:
                json.dump(result, fh, indent=1)
                fh.write("\n")
        return 0
    if args.case == "replay":
        from hil.trace.timing import bench_replay, format_replay

        interface, channel = resolve_bus(args, virtual_channel="hil-bench-replay")
        result = bench_replay(args.duration, interface, channel)
        print(format_replay(result))
    elif args.case == "cwt":
        bench.pin_to_cpu(args.cpu)
        result = bench.bench_cwt()
        print(bench.format_cwt(result))
    elif args.case == "inference":
        bench.pin_to_cpu(args.cpu)
        result = bench.bench_inference(backend=args.backend, card=args.model)
        print(bench.format_inference(result))
    elif args.case == "jitter":
        result = bench.bench_jitter(args.duration, cpu=args.cpu)
        print(bench.format_jitter(result))
    elif args.case == "ecu":
        result = bench.bench_ecu(args.duration, cpu=args.cpu)
        print(bench.format_ecu(result))
    elif args.case == "offline":
        from hil.harness.bench_trace import bench_offline, format_offline

        result = bench_offline(args.drive, backend=args.backend)
        print(format_offline(result))
    elif args.case == "trace":
        from hil.harness.bench_trace import bench_trace, format_trace

        result = bench_trace(args.drive, args.trace_file)
        print(format_trace(result))
    elif args.case == "loop":
        # The nodes as processes: on a fresh host-local group unless a bus is named.
        interface, channel = ("udp_multicast", None) if args.channel is None \
            and args.interface == "virtual" else resolve_bus(args, "unused")
        result = bench.bench_loop(args.duration, interface, channel)
        print(bench.format_loop(result))
    else:
        result = bench.bench_daemon(
            args.duration, cpu=args.cpu, backend=args.backend,
            ingest_fps=args.ingest_fps if args.case == "ingest" or args.flood else None,
            swap_every_s=args.swap_every if args.case == "swap" else None,
            api_nice=args.api_nice)
        print(bench.format_daemon(result))
        if args.case == "swap":
            print(bench.format_swaps(result["swaps"]))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=1)
            fh.write("\n")
    return 0


def _suite(args: argparse.Namespace) -> int:
    import json
    import shlex
    import sys
    from pathlib import Path

    from hil.harness.bench_suite import SuiteConfig, markdown, page, run_suite
    from hil.jsonsafe import json_safe

    config = SuiteConfig(daemon_s=args.duration, drive_s=args.drive, device=args.device)
    command = "hil bench suite" + "".join(
        f" {shlex.quote(a)}" for a in sys.argv[3:]) if sys.argv[1:3] == ["bench", "suite"] \
        else "hil bench suite"
    result = run_suite(config, progress=lambda line: print(f"hil bench suite: {line}",
                                                           file=sys.stderr, flush=True))
    table = markdown(result, command)
    print(table)
    out_json = Path(args.json or "runs/bench/suite.json")
    out_json.parent.mkdir(parents=True, exist_ok=True)
    out_json.write_text(json.dumps(json_safe(result), indent=1) + "\n", encoding="utf-8")
    md = Path(args.markdown)
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text(page(table), encoding="utf-8")
    print(f"wrote {out_json} and {md}", file=sys.stderr)
    return 0


def _faults(args: argparse.Namespace) -> int:
    import json
    import sys

    from tqdm import tqdm

    from hil.errors import HilError
    from hil.harness.fault_table import CASES, markdown, run_table, selected

    total = len(selected(args.only))
    if not total:
        raise HilError(f"no fault case has {args.only!r} in its name (cases: "
                       + "; ".join(name for name, _ in CASES) + ")")
    options = fanout_from_args(args, FAULTS_RESULTS)
    print(f"hil bench faults: {total} cases {options.describe(total)}", file=sys.stderr)
    with tqdm(total=total, desc="faults", unit="case", disable=None, file=sys.stderr) as bar:
        def step(row) -> None:  # type: ignore[no-untyped-def]
            bar.set_postfix_str(row.name, refresh=False)
            bar.update(1)

        outcome = run_table(only=args.only, options=options, progress=step)
    report_resumed("hil bench faults", outcome.resumed, options.store)
    rows = outcome.finished("hil bench faults")
    print(markdown(rows))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump([r.as_dict() for r in rows], fh, indent=1)
            fh.write("\n")
    return report_failures("hil bench faults", outcome.failures)
