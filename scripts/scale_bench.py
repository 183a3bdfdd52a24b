#!/usr/bin/env python3
"""How the closed-loop matrix (hil loop, 40 runs) scales with Ray workers on this machine.

Three runs of the same matrix, each with --fresh (nothing taken from a store):

1. in this process (--jobs 1): no Ray at all, the single-process path;
2. a one-CPU Ray cluster (``ray start --head --num-cpus 1``) joined with --ray-address: the
   same work serially through Ray, so the difference to 1 is Ray's cost per task;
3. a local Ray with two workers (--jobs 2).

Each run's wall time is taken around the whole command (Python's start, Ray's start, the
report and plots included). Writes scale.json and scale.md under --out; docs/scale.md holds
the table it made.

    .venv/bin/python scripts/scale_bench.py --duration 20s --out runs/scale
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _loop(out: Path, extra: list[str], duration: str) -> dict:
    argv = [str(BIN / "hil"), "loop", "--duration", duration, "--fresh", "--out", str(out),
            *extra]
    start = time.perf_counter()
    # One compute thread in every path, as Ray gives its workers: otherwise the in-process
    # run's ONNX Runtime and BLAS threads contend for the cores, and it is slower per run.
    env = {**{k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"},
           "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.run(argv, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        sys.exit(f"scale_bench: {' '.join(argv)} failed:\n{proc.stderr[-2000:]}")
    rows = json.loads((out / "comparison.json").read_text())["rows"]
    return {"command": " ".join(["hil", *argv[1:]]), "wall_s": wall, "runs": len(rows),
            "run_wall_sum_s": sum(r["wall_s"] for r in rows),
            "run_wall_max_s": max(r["wall_s"] for r in rows),
            "rows": [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]}


def _one_cpu_cluster(out: Path, duration: str) -> dict:
    port = _free_port()
    log = (out / "head.log").open("w")
    head = subprocess.Popen([str(BIN / "ray"), "start", "--head", "--block", "--port", str(port),
                             "--num-cpus", "1", "--include-dashboard=false",
                             "--disable-usage-stats", "--node-ip-address", "127.0.0.1"],
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if time.monotonic() > deadline or head.poll() is not None:
                    sys.exit("scale_bench: the one-CPU Ray head did not start")
                time.sleep(0.5)
        time.sleep(2.0)  # its raylet registering
        return _loop(out / "ray-1", ["--ray-address", f"127.0.0.1:{port}"], duration)
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(timeout=15)
        except subprocess.TimeoutExpired:  # its drain RPC can hang once the GCS is gone
            os.killpg(head.pid, signal.SIGKILL)
            head.wait(timeout=15)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", default="20s",
                   help="how much of each track every run takes (default: 20s)")
    p.add_argument("--out", default="runs/scale", help="output folder (default: runs/scale)")
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print("scale_bench: 1/3 in this process", file=sys.stderr, flush=True)
    here = _loop(out / "in-process", ["--jobs", "1"], args.duration)
    print(f"  {here['wall_s']:.0f} s\nscale_bench: 2/3 a one-CPU Ray cluster", file=sys.stderr,
          flush=True)
    one = _one_cpu_cluster(out, args.duration)
    print(f"  {one['wall_s']:.0f} s\nscale_bench: 3/3 a local Ray, 2 workers", file=sys.stderr,
          flush=True)
    two = _loop(out / "ray-2", ["--jobs", "2"], args.duration)
    print(f"  {two['wall_s']:.0f} s", file=sys.stderr, flush=True)
    n = here["runs"]
    same = here["rows"] == one["rows"] == two["rows"]
    per_task_s = (one["wall_s"] - here["wall_s"]) / n
    mean_run_s = here["run_wall_sum_s"] / n
    result = {
        "duration": args.duration, "runs": n, "cpus": os.cpu_count(),
        "identical_rows": same,
        "in_process": here, "ray_one_cpu": one, "ray_two_workers": two,
        "speedup_two_vs_in_process": here["wall_s"] / two["wall_s"],
        "speedup_two_vs_one_ray_worker": one["wall_s"] / two["wall_s"],
        "ray_cost_per_task_s": per_task_s,
        "ray_cost_per_task_pct": 100.0 * per_task_s / mean_run_s,
        "mean_run_s": mean_run_s,
    }
    for key in ("in_process", "ray_one_cpu", "ray_two_workers"):
        del result[key]["rows"]
    (out / "scale.json").write_text(json.dumps(result, indent=1) + "\n")
    table = "\n".join([
        f"{n} runs, {args.duration} of each track, {os.cpu_count()} CPUs "
        f"(`.venv/bin/python scripts/scale_bench.py --duration {args.duration}`):", "",
        "| path | wall s | Σ run s | longest run s |", "|---|---|---|---|",
        *[f"| {name} | {r['wall_s']:.1f} | {r['run_wall_sum_s']:.1f} | "
          f"{r['run_wall_max_s']:.1f} |" for name, r in (
              ("in this process (--jobs 1)", here), ("Ray, one CPU (--ray-address)", one),
              ("local Ray, 2 workers (--jobs 2)", two))],
        "",
        f"- speed-up of 2 workers: {result['speedup_two_vs_in_process']:.2f}x against this "
        f"process, {result['speedup_two_vs_one_ray_worker']:.2f}x against one Ray worker",
        f"- Ray's cost per task: {per_task_s:+.2f} s, {result['ray_cost_per_task_pct']:+.1f} % "
        f"of the mean run ({mean_run_s:.1f} s)",
        f"- the three tables identical: {'yes' if same else 'NO'}",
        f"- estimate for N nodes of c cores: about {mean_run_s:.1f} s x ceil({n} / (N c)) "
        "+ Ray's start, while N c <= the runs (then the longest run bounds it: "
        f"{math.ceil(here['run_wall_max_s']):d} s here)",
    ]) + "\n"
    (out / "scale.md").write_text(table)
    print(table)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
