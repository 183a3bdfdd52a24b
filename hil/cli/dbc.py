"""``hil dbc``: the bus contract at a glance, its bus load, and its E2E test vectors."""

from __future__ import annotations

import argparse
import dataclasses
import json

from hil.canbus.busload import nominal_load
from hil.canbus.contract import load_contract
from hil.canbus.vectors import e2e_vectors
from hil.cli.options import positive_int


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "dbc", help="show the CAN contract: messages, rates, E2E data IDs, worst-case bus load",
        description="Load and validate the DBC, then print every message with its identifier, "
        "period, sender, E2E protection and worst-case (bit-stuffed) share of the bus. "
        "'cantools dump FILE' shows the bit layouts.",
    )
    p.add_argument("--dbc", default=None, metavar="FILE",
                   help="CAN database (default: the bundled dbc/pigcnn_bus.dbc)")
    p.add_argument("--bitrate", type=positive_int, default=None, metavar="BPS",
                   help="bit rate for the load figure (default: the DBC's Baudrate, 500000)")
    p.add_argument("--vectors", action="store_true",
                   help="print E2E profile 2 test vectors (one frame per message) instead")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    contract = load_contract(args.dbc)
    if args.vectors:
        vectors = e2e_vectors(contract)
        if args.json:
            print(json.dumps([v.as_dict() for v in vectors], indent=2))
        else:
            for v in vectors:
                print(f"{v.name:<16} counter {v.counter:>2}  data ID 0x{v.data_id:02X}  "
                      f"{v.frame_id:03X}#{v.data.hex().upper()}")
        return 0
    report = nominal_load(contract, args.bitrate)
    if args.json:
        print(json.dumps({
            "dbc": str(contract.path), "bitrate_bps": report.bitrate_bps,
            "load_pct": round(report.load_pct, 3),
            "messages": [
                {**dataclasses.asdict(row),
                 "sender": list(contract.message(row.name).senders),
                 "e2e": contract.message(row.name).e2e_profile}
                for row in report.rows
            ],
        }, indent=2))
        return 0
    print(f"{contract.path}  ({report.bitrate_bps // 1000} kbit/s classic CAN)")
    header = (f"{'message':<16} {'id':>5} {'dlc':>3} {'period':>8} {'sender':<11} {'e2e':<4} "
              f"{'bits*':>5} {'load':>7}")
    print(header)
    print("-" * len(header))
    for row in report.rows:
        spec = contract.message(row.name)
        print(f"{row.name:<16} 0x{row.frame_id:03X} {row.data_bytes:>3} "
              f"{row.cycle_time_ms:>6g}ms {','.join(spec.senders):<11} {spec.e2e_profile:<4} "
              f"{row.worst_case_bits:>5} {row.load_pct:>6.2f}%")
    print("-" * len(header))
    print(f"{'total':<16} {report.frames_per_s:>8.0f} frames/s {'':>18}"
          f"{report.bits_per_s:>8.0f} bit/s = {report.load_pct:.2f}%")
    print("* worst-case bit stuffing, interframe space included")
    return 0
