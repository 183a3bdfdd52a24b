"""``hil dataset``: build the simulated training set (or describe a built one)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hil.cli.options import (
    add_fanout_arguments,
    fanout_from_args,
    positive_float,
    positive_int,
    report_failures,
    report_resumed,
)
from hil.dataset.plan import DatasetPlan


class _Workers(argparse.Action):
    """--workers N: the old name of --jobs N (hidden from --help)."""

    def __call__(self, parser, namespace, values, option_string=None):  # type: ignore[no-untyped-def]
        print("hil dataset: --workers is now --jobs (the runs fan out through hil.fanout)",
              file=sys.stderr)
        setattr(namespace, self.dest, values)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "dataset", help="build the training set from simulated runs (seed section 3.1.2-3)",
        description="Simulate the planned runs (ISO 8608 class C/D random roads, symmetric "
        "bumps, single-sided bumps; 30-100 km/h and normal payload unless told), compute "
        "every sample's future 0.5 s band-energy target, keep all transient samples and a "
        "share of the steady ones, and split 80/20 by whole run. The result is a directory of "
        "memory-mappable .npy arrays and a manifest.json (layout in docs/dataset.md).",
        epilog="Examples: hil dataset --out data/train   |   hil dataset --info data/train",
    )
    p.add_argument("--out", "-o", metavar="DIR", help="dataset directory to create")
    p.add_argument("--info", metavar="DIR", help="print the figures of a built dataset and exit")
    p.add_argument("--runs", type=positive_int, default=96,
                   help="number of simulated runs (default: %(default)s, as in the seed)")
    p.add_argument("--duration-s", type=positive_float, default=45.0, metavar="S",
                   help="length of each run (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="plan seed (default: %(default)s)")
    p.add_argument("--steady-keep", type=positive_float, default=0.10, metavar="SHARE",
                   help="share of steady-state samples kept (default: %(default)s)")
    p.add_argument("--quiet-runs", type=int, default=0, metavar="N",
                   help="extra runs on smooth and class A roads without obstacles, after "
                   "the others (default: %(default)s, as in the seed)")
    p.add_argument("--speed-kmh", type=positive_float, nargs=2, metavar=("LO", "HI"),
                   default=DatasetPlan.speed_kmh,
                   help="range each run's speeds are drawn from (default: 30 100, as "
                   "in the seed; a model scored at 15 or 120 km/h should see them)")
    p.add_argument("--mass-kg", type=positive_float, nargs=2, metavar=("LO", "HI"),
                   default=DatasetPlan.total_mass_kg,
                   help="range of the runs' total masses (default: 4500 6500, the "
                   "seed's normal payload; the van is built for 3000-9000 kg)")
    p.add_argument("--force", action="store_true", help="replace an existing dataset")
    p.add_argument("--json", action="store_true", help="print the manifest summary as JSON")
    add_fanout_arguments(p, results_default="OUT.cases beside OUT; its files are removed "
                         "once the dataset is built", what="run")
    p.add_argument("--workers", dest="jobs", type=positive_int, action=_Workers,
                   help=argparse.SUPPRESS)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.errors import HilError

    if args.info:
        from hil.dataset.store import Dataset

        manifest = Dataset.open(args.info).manifest
        _print(manifest, args.json)
        return 0
    if not args.out:
        raise HilError("give --out DIR to build, or --info DIR to describe a dataset")
    try:
        plan = DatasetPlan(runs=args.runs, run_duration_s=args.duration_s, seed=args.seed,
                           steady_keep=args.steady_keep, quiet_runs=args.quiet_runs,
                           speed_kmh=tuple(args.speed_kmh),
                           total_mass_kg=tuple(args.mass_kg))
    except ValueError as exc:
        raise HilError(str(exc)) from None
    from tqdm import tqdm

    from hil.dataset.build import BuildFailed, build_dataset, check_out_dir

    out = Path(args.out)
    check_out_dir(out, args.force)
    options = fanout_from_args(args, str(out.with_name(out.name + ".cases")))
    print(f"hil dataset: {plan.runs} runs {options.describe(plan.runs)}", file=sys.stderr)
    resumed = [0]
    with tqdm(total=plan.runs, desc="dataset", unit="run", disable=None) as bar:
        def done(summary: dict, from_store: bool) -> None:
            resumed[0] += from_store
            bar.update(1)

        try:
            manifest = build_dataset(out, plan, options=options, force=args.force,
                                     progress=done)
        except BuildFailed as exc:
            bar.close()
            report_failures("hil dataset", exc.failures)
            print(f"hil dataset: no dataset written; the {exc.finished} finished runs are "
                  f"kept in {exc.store} for the next try" if exc.store and exc.finished else
                  "hil dataset: no dataset written", file=sys.stderr)
            return 1
    report_resumed("hil dataset", resumed[0], options.store, "runs")
    _print(manifest, args.json)
    return 0


def _print(manifest: dict, as_json: bool) -> None:
    summary = {k: v for k, v in manifest.items() if k not in ("runs", "plan")}
    summary["runs"] = len(manifest["runs"])
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    rows = manifest["rows"]
    print(f"runs                 {summary['runs']}  (train {manifest['splits']['train']['runs']}, "
          f"val {manifest['splits']['val']['runs']})")
    print(f"rows (500 Hz)        {rows}  ({rows / 500 / 60:.1f} min of driving)")
    print(f"valid rows           {manifest['valid_rows']}")
    for split in ("train", "val"):
        c = manifest["splits"][split]
        print(f"{split + ' samples':<20} {c['samples']}  "
              f"({c['transient'] / max(c['samples'], 1):.1%} transient)")
    print(f"kept, transient      {manifest['kept_samples']}, "
          f"{manifest['kept_transient_share']:.1%}")
    print(f"size                 {manifest['size_bytes'] / 1e6:.1f} MB")
    print(f"build time           {manifest['build_time_s']} s")
