"""``hil tune``: a Ray Tune search over the damper ECU's control parameters, on the
development roads only."""

from __future__ import annotations

import argparse
import shlex
import sys
import textwrap
from pathlib import Path

from hil.cli.options import default_jobs, positive_float, positive_int, positive_seconds


def _stages(text: str) -> tuple[str, ...]:
    from hil.harness.loop.tune import STAGES

    names = tuple(v.strip() for v in text.split(",") if v.strip())
    if not names or any(n not in STAGES for n in names):
        raise argparse.ArgumentTypeError(f"stages are {', '.join(STAGES)}; got {text!r}")
    return names


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "tune", help="search the ECU's control parameters with Ray Tune on the development "
        "roads; writes the best as an ECU TOML",
        description=textwrap.fill(
            "Search the damper ECU's control parameters with Ray Tune (random search in "
            "continuous ranges, the shipped defaults as the first trial), in the lockstep "
            "closed loop over the development cases (dev_rough and dev_proving at 25 and "
            "50 km/h, 4500 kg, 30 ms coil lag; never Track A or B or their seeds). Stage "
            "skyhook: the skyhook coefficient, hybrid share and stop guard, the bar preview "
            "must beat, scored against the shipped skyhook. Stage preview: the event law's "
            "thresholds, hold, current floor, softening and guard on top of stage 1's "
            "skyhook, fed by the oracle (perfect predictions) or the model. Objective: the "
            "mean Wk-RMS change over the cases, where the worst-corner tyre load may rise "
            "by 2 %% and the stop hits may not rise (a trial breaking either scores 100 "
            "more). A trial is one run per case. Writes tune.json, tune.md and ecu.toml "
            "(the found [ecu.control] keys, for hil ecu --config and hil loop "
            "--ecu-config). docs/scale.md has the method and a measured search.", width=88,
            break_on_hyphens=False),
        epilog="Examples:\n  hil tune --trials 12 --out runs/tune\n"
        "  hil tune --stages preview --predictor model --minutes 30\n"
        "  hil tune --ray-address 10.0.0.5:6379 --trials 200\n"
        "  hil loop --ecu-config runs/tune/ecu.toml",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--stages", type=_stages, default=("skyhook", "preview"),
                   metavar="STAGE,...", help="skyhook, preview or both (default: both, in "
                   "that order)")
    p.add_argument("--trials", type=positive_int, default=12, metavar="N",
                   help="trials per stage, each one run per development case (4 runs; "
                   "default: %(default)s)")
    p.add_argument("--minutes", type=positive_float, default=None, metavar="M",
                   help="stop a stage's search after M minutes, whatever --trials says")
    p.add_argument("--predictor", choices=("oracle", "model"), default="oracle",
                   help="what feeds the preview stage: the true future energies of the "
                   "skyhook run (oracle) or the bundled model through the daemon (default: "
                   "%(default)s)")
    p.add_argument("--seed", type=int, default=0, help="the search's random seed "
                   "(default: %(default)s)")
    p.add_argument("--duration", dest="duration_s", type=positive_seconds, default=None,
                   help="only this much of each development road (quick looks; default: "
                   "the whole road)")
    p.add_argument("--out", default="runs/tune", metavar="DIR",
                   help="tune.json, tune.md, ecu.toml and Tune's own records (DIR/ray) "
                   "(default: %(default)s)")
    g = p.add_argument_group("Ray")
    g.add_argument("--jobs", type=positive_int, default=None, metavar="N",
                   help="trials at once on a local Ray (default: $HIL_JOBS, else one per CPU)")
    g.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="join the Ray cluster at HOST:PORT (or auto); "
                   "default: $RAY_ADDRESS, else a local Ray")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import os

    from tqdm import tqdm

    from hil.errors import HilError
    from hil.fanout import FanoutOptions, check_address, connect
    from hil.harness.loop import tune

    if args.duration_s is not None and args.duration_s <= 1.0:
        raise HilError(f"--duration {args.duration_s:g}s: the ride metrics skip the first "
                       "second; give more than 1 s")
    address = args.ray_address or os.environ.get("RAY_ADDRESS")
    if address:
        check_address(address)
    cases = tune.development_cases(args.duration_s)
    options = FanoutOptions(jobs=args.jobs or default_jobs(), ray_address=address)
    command = "hil tune " + " ".join(shlex.quote(a) for a in sys.argv[2:]) \
        if sys.argv[1:2] == ["tune"] else "hil tune"
    stages = [s for s in tune.STAGES if s in args.stages]
    print(f"hil tune: stages {', '.join(stages)}, {args.trials} trials each over "
          f"{len(cases)} development cases ({args.trials * len(cases)} runs a stage) "
          f"{options.describe()}", file=sys.stderr)
    import ray

    started = connect(options)
    try:
        with tqdm(total=args.trials * len(stages), desc="tune", unit="trial",
                  disable=None, file=sys.stderr) as bar:
            def trial(metrics: dict) -> None:
                bar.update(1)
                if "wk_change_pct" in metrics:
                    bar.set_postfix_str(f"Wk {metrics['wk_change_pct']:+.2f} %", refresh=False)
                if bar.disable:  # no terminal: a line per trial instead of the bar
                    wk = metrics.get("wk_change_pct")
                    print(f"hil tune: trial {bar.n}/{bar.total} done"
                          + ("" if wk is None else f", Wk {wk:+.2f} %"), file=sys.stderr,
                          flush=True)

            result = tune.tune_ecu(stages=stages, trials=args.trials, minutes=args.minutes,
                                   predictor=args.predictor, seed=args.seed,
                                   duration_s=args.duration_s, out=Path(args.out),
                                   on_trial=trial)
    finally:
        if started:
            ray.shutdown()
    paths = tune.save(result, Path(args.out), command)
    print(tune.markdown(result))
    print(f"hil tune: {result.wall_s:.0f} s; wrote " + ", ".join(str(p) for p in paths.values()))
    return 0
