#!/usr/bin/env python3
"""The soak run: an hour (default) of the closed loop in real time, the daemon and the ECU as
processes, the API polled; resident memory, latency at the start and the end, missed
deadlines and error counts. Writes OUT/soak.json and prints the summary (docs/faults.md).

    .venv/bin/python scripts/soak.py [--duration 3600] [--out runs/soak]
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil.harness.soak import SoakConfig, format_report, run_soak


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=3600.0, help="seconds of track (real time)")
    p.add_argument("--sample-every", type=float, default=10.0, help="seconds between samples")
    p.add_argument("--out", default="runs/soak", help="output folder")
    args = p.parse_args()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):  # either ends it with the report so far
        signal.signal(sig, lambda *_: stop.set())
    report = run_soak(SoakConfig(duration_s=args.duration, sample_every_s=args.sample_every,
                                 out_dir=Path(args.out)),
                      status=lambda line: print(line, file=sys.stderr, flush=True), stop=stop)
    print(format_report(report))
    print(f"wrote {Path(args.out) / 'soak.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
