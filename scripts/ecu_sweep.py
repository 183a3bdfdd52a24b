#!/usr/bin/env python3
"""Choose the ECU's control parameters on the development roads (hil/harness/loop/sweep.py):
skyhook's coefficient, hybrid share and stop guard, then the event preview law with perfect
predictions. Writes sweep.json and sweep.md; docs/ecu.md holds the table it made.

    .venv/bin/python scripts/ecu_sweep.py --jobs 2 --out runs/ecu-sweep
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
    args = p.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from tqdm import tqdm

    from hil.harness.loop import sweep

    n = len(sweep.dev_cases())
    total = n * (1 + len(sweep.grid(sweep.SKYHOOK_GRID)) + len(sweep.grid(sweep.PREVIEW_GRID)))
    with tqdm(total=total, desc="sweep", unit="run") as bar:
        result = sweep.sweep(args.jobs, bar.update)
    paths = sweep.save(result, Path(args.out))
    print(sweep.markdown(result))
    print("chosen:", result["chosen"])
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
