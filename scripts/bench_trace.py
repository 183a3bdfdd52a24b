"""A bench recording of any length for ``hil eval --trace``'s figures (docs/traces.md).

A PVS-layout drive (``write_pvs_folder``, synthetic) as sensor frames, the daemon run over
them in lockstep on a :class:`ReplayBus` (a :class:`ManualClock`: as fast as it computes),
and the sensor frames plus everything the daemon sent, merged by timestamp, written as one
CAN log. PVS 9 is 915 s long:

    PYTHONPATH=. .venv/bin/python scripts/bench_trace.py --duration-s 915 --out pvs9-bench.blf
"""

from __future__ import annotations

import argparse
import heapq
import tempfile
import time
from pathlib import Path

import can


def main() -> int:
    from hil.canbus.codec import Codec
    from hil.canbus.contract import load_contract
    from hil.canbus.drive_frames import sensor_frames
    from hil.canbus.factory import kernel_filters
    from hil.canbus.replay import ReplayBus
    from hil.clock import ManualClock
    from hil.pvs.layout import write_pvs_folder
    from hil.pvs.loader import load_pvs
    from hil.trace.formats import write_trace
    from service.config import DaemonConfig
    from service.daemon import INPUT_MESSAGES, Daemon, open_runner

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration-s", type=float, default=915.0)
    p.add_argument("--seed", type=int, default=9)
    p.add_argument("--out", required=True)
    args = p.parse_args()
    contract = load_contract()
    codec = Codec(contract)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "PVS 9"
        write_pvs_folder(folder, duration_s=args.duration_s, seed=args.seed)
        record = load_pvs(folder)
    start_s = float(record.meta.get("start_unix_s", 0.0))
    sensors = [_plain(m) for m in sensor_frames(record, codec, start_s=start_s)]
    del record
    cfg = DaemonConfig(interface="virtual", duration_s=args.duration_s + 0.1,
                       status_every_s=0)
    clock = ManualClock(sensors[0].timestamp - 0.005)
    bus = ReplayBus(sensors, clock, can_filters=kernel_filters(contract, INPUT_MESSAGES))
    daemon = Daemon(cfg, open_runner(DaemonConfig(interface="virtual")), open_bus=lambda: bus,
                    clock=clock, wall=clock.now, history=16)
    daemon.run()
    sent = [_plain(m) for m in bus.sent]
    n = write_trace(args.out, heapq.merge(sensors, sent, key=lambda m: m.timestamp))
    print(f"{args.out}: {n} frames ({len(sent)} from the daemon), {args.duration_s:g} s of "
          f"drive, made in {time.perf_counter() - t0:.0f} s")
    return 0


def _plain(msg: can.Message) -> can.Message:
    """A copy as a recorder stores it (ReplayBus's channel text has spaces)."""
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, data=bytes(msg.data), dlc=msg.dlc,
                       is_error_frame=msg.is_error_frame)


if __name__ == "__main__":
    raise SystemExit(main())
