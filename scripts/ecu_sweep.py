#!/usr/bin/env python3
"""Choose the ECU's control parameters on the development roads (hil/harness/loop/sweep.py):
skyhook's coefficient, hybrid share and stop guard, then the event preview law with perfect
predictions; with --stage axle only the third stage (the axle law, on top of the first two
stages' winners as a sweep.json records them). Writes sweep.json and sweep.md; docs/ecu.md
holds the tables it made, configs/ecu-sweep.json the result.

    .venv/bin/python scripts/ecu_sweep.py --jobs 2 --out runs/ecu-sweep
    .venv/bin/python scripts/ecu_sweep.py --stage axle --from configs/ecu-sweep.json \
        --jobs 2 --out runs/ecu-sweep-axle
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--jobs", type=int, default=1, help="processes (default 1)")
    p.add_argument("--out", default="runs/ecu-sweep", help="output folder")
    p.add_argument("--stage", choices=("all", "axle"), default="all",
                   help="all: stages 1 and 2; axle: stage 3 on top of --from's winners")
    p.add_argument("--from", dest="source", default="configs/ecu-sweep.json",
                   help="with --stage axle: the sweep.json whose winners it builds on")
    args = p.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from tqdm import tqdm

    from hil.harness.loop import sweep

    n = len(sweep.dev_cases())
    if args.stage == "axle":
        import json

        earlier = json.loads(Path(args.source).read_text(encoding="utf-8"))
        with tqdm(total=n * (1 + len(sweep.grid(sweep.AXLE_GRID))), desc="sweep",
                  unit="run") as bar:
            result = sweep.with_axle(earlier, sweep.axle_sweep(earlier["chosen"], args.jobs,
                                                               bar.update))
    else:
        total = n * (1 + len(sweep.grid(sweep.SKYHOOK_GRID))
                     + len(sweep.grid(sweep.PREVIEW_GRID)))
        with tqdm(total=total, desc="sweep", unit="run") as bar:
            result = sweep.sweep(args.jobs, bar.update)
    paths = sweep.save(result, Path(args.out))
    print(sweep.markdown(result))
    print("chosen:", result["chosen"])
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
