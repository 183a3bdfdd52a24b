"""``hil eval``: the model against the baselines on Track A/B, a PVS folder or a recorded
bench run."""

from __future__ import annotations

import argparse
import json
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING

from hil.cli.options import (
    add_fanout_arguments,
    fanout_from_args,
    positive_int,
    positive_seconds,
    report_failures,
    report_resumed,
)

if TYPE_CHECKING:
    from hil.model.features import FeatureConfig

#: Where ``hil eval`` keeps each finished case.
RESULTS_DIR = "runs/eval/cases"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "eval", help="score models against the baselines on Track A/B or a PVS folder",
        description=textwrap.fill(
            "Simulate each track at every speed and mass of its [evaluation] grid "
        "(the seed's out-of-distribution boundary: 15-120 km/h, 3000-9000 kg), predict from "
        "the IMU channels, and print the seed's tables: Pearson R per channel (3 modes x 4 "
        "bands) in the output space log(1+E), averaged over the conditions; the phase lead "
        "of each predictor's energy peak on the shocks of the --lead-speed-kmh runs; and, on "
        "smooth-road tracks, the silent baseline (predicted energy and false-trigger rate on "
        "flat stretches). Always compared: the real-time baseline (CWT energy of the past "
        "0.14 s) and persistence (the past 0.5 s), from the first model's causal CWT. With "
        "--pvs, a recorded PVS folder is scored instead (its own IMU motion is the truth and "
        "its speed-bump labels are the shocks). With --trace, a recording of a bench run (hil "
        "record) is scored: the daemon's recorded prediction frames next to the offline "
        "models on the same IMU data, and how closely they agree. Each simulated condition, "
        "PVS folder and trace file is a case of its own: they fan out over --jobs (below) "
        "and are kept as they finish.", width=88,
        break_on_hyphens=False),
        epilog="Examples:\n  hil eval --model runs/pigcnn-level/model.json --plots eval-plots\n"
        "  hil eval --model full=runs/ablation-full/model.json "
        "--model M0=runs/ablation-m0/model.json\n  hil eval --pvs 'data/PVS 9'\n"
        "  hil eval --trace bench.blf --json bench-eval.json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--model", action="append", default=[], metavar="[LABEL=]CARD",
                   help="model card (model.json), optionally labelled; repeat to compare "
                   "several (default: the bundled model). The label defaults to the card's "
                   "folder name")
    p.add_argument("--tracks", nargs="+", default=None, metavar="TRACK",
                   help="scenarios to score (default: track_a track_b, none with --pvs or "
                   "--trace)")
    p.add_argument("--pvs", action="append", default=[], metavar="FOLDER",
                   help="score a PVS folder (hil pvs layout); repeatable")
    p.add_argument("--trace", action="append", default=[], metavar="FILE",
                   help="score a recorded bench run (a CAN log: .blf .asc .log .mf4 .trc "
                   ".csv): the daemon's prediction frames, the models and the baselines at "
                   "each valid cycle (--stride counts IMU samples: 5 = every cycle); "
                   "repeatable")
    p.add_argument("--speeds", nargs="+", type=float, default=None, metavar="KMH",
                   help="override the tracks' speed grid")
    p.add_argument("--masses", nargs="+", type=float, default=None, metavar="KG",
                   help="override the tracks' mass grid")
    p.add_argument("--lead-speed-kmh", type=float, default=30.0,
                   help="speed of the runs whose shocks give the phase lead (added to the "
                   "grid if missing; default: %(default)s)")
    p.add_argument("--duration-s", type=positive_seconds, default=None,
                   help="cut each simulated run to this long (quick looks)")
    p.add_argument("--stride", type=positive_int, default=5,
                   help="evaluate every N-th valid sample (default: %(default)s, 100 Hz)")
    p.add_argument("--no-ceiling", dest="ceiling", action="store_false",
                   help="skip the causal ceiling (the plant re-run from the true state at "
                   "each scored time on the road the front axle has passed; docs/model.md)")
    p.add_argument("--ceiling-stride-s", type=positive_seconds, default=0.05,
                   help="time between the ceiling's rows; every predictor's stated-space "
                   "scores use those rows (default: %(default)s)")
    p.add_argument("--ridge", metavar="FILE", default=None,
                   help="the ridge baseline to score (default: the bundled one, fitted on "
                   "development roads)")
    p.add_argument("--fit-ridge", metavar="FILE", default=None,
                   help="fit the ridge baseline on the development roads first (dev_rough, "
                   "dev_proving at 15-120 km/h, 3000-9000 kg; about 2 min), write it to "
                   "FILE and score it")
    p.add_argument("--no-ridge", dest="use_ridge", action="store_false",
                   help="leave the ridge baseline out")
    p.add_argument("--protocol", choices=("causal", "paper"), default="causal",
                   help="causal: every predictor sees nothing after t (a model whose card "
                   "has a right-hand buffer is refused). paper: also the seed's NON-CAUSAL "
                   "buffer-and-crop (docs/model.md \"Reproducing the paper\"): the baselines "
                   "and a ridge on maps that read --buffer-s past t, and models whose card "
                   "has the buffer; every table is titled NON-CAUSAL (default: %(default)s)")
    p.add_argument("--buffer-s", type=positive_seconds, default=0.5,
                   help="the paper protocol's right-hand buffer (default: %(default)s, the "
                   "seed's)")
    p.add_argument("--paper-ridge", metavar="FILE", default=None,
                   help="with --protocol paper: the NON-CAUSAL ridge to score (default: the "
                   "bundled one, fitted on development roads with a 0.5 s buffer)")
    p.add_argument("--fit-paper-ridge", metavar="FILE", default=None,
                   help="with --protocol paper: fit the NON-CAUSAL ridge on the development "
                   "roads first (as --fit-ridge), write it to FILE and score it")
    p.add_argument("--plots", metavar="DIR", help="write the figures (PNG) into DIR")
    p.add_argument("--json", metavar="FILE", help="also write every table as JSON")
    add_fanout_arguments(p, results_default=RESULTS_DIR, what="case")
    p.set_defaults(func=run)


def _label(spec: str) -> tuple[str, str]:
    if "=" in spec and not Path(spec).is_file():
        label, card = spec.split("=", 1)
        return label, card
    path = Path(spec)
    return (path.parent.name or spec), spec


def run(args: argparse.Namespace) -> int:
    import sys

    import numpy as np
    from tqdm import tqdm

    from hil.fanout import fan_out
    from hil.jsonsafe import json_safe
    from hil.model.bundled import default_model_card
    from hil.model.ceiling import CeilingConfig
    from hil.model.evaluate import (
        Condition,
        ConditionResult,
        PaperProtocol,
        condition_task,
        models_from_cards,
        pvs_task,
    )
    from hil.model.plots import plot_prediction_run, plot_r_per_channel
    from hil.model.report import track_report
    from hil.sim.scenario import load_scenario
    from hil.trace.evaluate import cycle_stride, recording_task

    specs = args.model or [f"PI-GCNN (bundled)={default_model_card()}"]
    # Absolute paths: a Ray worker runs elsewhere (another folder, another node).
    cards = tuple((label, str(Path(path).resolve())) for label, path in map(_label, specs))
    # Loaded here first: a bad card is one line before any work, and the tasks run in this
    # process reuse them. The tasks themselves carry only the cards' paths.
    cards = _protocol_labels(args, cards, models_from_cards(cards)[0])
    options = fanout_from_args(args, RESULTS_DIR)
    _check_inputs(args.pvs, args.trace)
    plots = Path(args.plots) if args.plots else None
    if plots:
        plots.mkdir(parents=True, exist_ok=True)
    tracks = args.tracks if args.tracks is not None else (
        [] if args.pvs or args.trace else ["track_a", "track_b"])
    ridge_path = _ridge_path(args, models_from_cards(cards)[0]) if args.use_ridge else None
    ceiling = CeilingConfig(stride_s=args.ceiling_stride_s) if args.ceiling else None
    paper = None
    if args.protocol == "paper":
        paper = PaperProtocol(args.buffer_s, _paper_ridge_path(args, models_from_cards(cards)[0])
                              if args.use_ridge else None)
    # Every simulated condition, PVS folder and trace file is one task; the report is
    # made from their results in this order, as one after another would make it.
    tasks: list = []
    sections: list[tuple] = []
    names: set[str] = set()
    for track in tracks:
        sc = load_scenario(track)
        speeds = args.speeds or list(sc.eval_speeds_kmh) or [sc.speed.range_kmh()[0]]
        masses = args.masses or list(sc.eval_total_mass_kg) or [sc.total_mass_kg or 5500.0]
        grid = [Condition(track, v, m) for v in speeds for m in masses]
        extra = [] if any(abs(v - args.lead_speed_kmh) < 1e-6 for v in speeds) else [
            Condition(track, args.lead_speed_kmh, sc.total_mass_kg or 5500.0)]
        print(f"{track}: {len(grid)} conditions ({speeds} km/h x {masses} kg)"
              + (f" + {args.lead_speed_kmh:g} km/h for the phase lead" if extra else ""),
              flush=True)
        first = len(tasks)
        tasks += [condition_task(c, cards, args.stride, args.duration_s, ridge_path, ceiling,
                                 paper) for c in grid + extra]
        sections.append(("track", track, range(first, len(tasks)), len(grid)))
        names.add(track)
    for folder in args.pvs:
        name = Path(folder).name
        sections.append(("pvs", name, len(tasks)))
        tasks.append(pvs_task(str(Path(folder).resolve()), cards, args.stride, name,
                              ridge_path, paper))
        names.add(name)
    for path in args.trace:
        name = Path(path).name if Path(path).name not in names else str(path)
        sections.append(("trace", name, len(tasks)))
        tasks.append(recording_task(str(Path(path).resolve()), cards, cycle_stride(args.stride),
                                    name))
        names.add(name)

    if len(tasks) > 1:
        print(f"hil eval: {len(tasks)} cases {options.describe(len(tasks))}", file=sys.stderr)
    with tqdm(total=len(tasks), desc="eval", unit="case", disable=None,
              file=sys.stderr) as bar:
        finished = [0]

        def done(i: int, value, resumed: bool) -> None:  # type: ignore[no-untyped-def]
            finished[0] += 1
            bar.set_postfix_str(tasks[i].label, refresh=False)
            bar.update(1)
            if bar.disable:  # no terminal: a line per case instead of the bar
                print(f"hil eval: {finished[0]}/{len(tasks)} {tasks[i].label}"
                      + (" (kept)" if resumed else ""), file=sys.stderr, flush=True)

        outcome = fan_out(tasks, options, done)
    report_resumed("hil eval", outcome.resumed, options.store)
    values = outcome.values
    report: dict = {}
    for kind, name, *where in sections:
        if kind == "track":
            span, n_grid = where
            results = [values[i] for i in span]
            if any(r is None for r in results):
                continue  # a condition failed: no table for the track
            lead_runs = [r for r in results
                         if abs(r.condition.speed_kmh - args.lead_speed_kmh) < 1e-6]
            rep, timings = track_report(results[:n_grid], [r.drive for r in lead_runs],
                                        args.lead_speed_kmh)
            report[name] = _labelled(rep, paper)
            _print_track(name, rep)
            if plots:
                _track_plots(plots, name, lead_runs, timings, args.lead_speed_kmh)
            continue
        value = values[where[0]]
        if value is None:
            continue
        if kind == "pvs":
            drive = value
            res = ConditionResult(Condition(name, float("nan"), float("nan")), drive,
                                  smooth_road=False)
            rep, _ = track_report([res], [drive], None)
            rep["phase_lead"]["shocks"] = "the folder's speed-bump labels"
            report[name] = _labelled(rep, paper)
            _print_track(f"{name} (PVS; the truth is its own IMU motion)", rep)
            if plots:
                plot_prediction_run(drive, plots / f"{_slug(name)}-prediction.png",
                                    f"{name}: next-0.5 s energy, truth (IMU) vs predictors")
            continue
        drive, info = value
        res = ConditionResult(Condition(name, float("nan"), float("nan")), drive,
                              smooth_road=False)
        rep, _ = track_report([res], [drive], None)
        rep["phase_lead"]["shocks"] = "none (a recording has no obstacle labels)"
        rep["recording"] = info.as_dict()
        report[name] = rep
        print("\n" + textwrap.fill(info.summary(), width=100), flush=True)
        _print_track(f"{name} (recorded bench run; the truth is its own IMU motion)", rep)
        if plots:
            plot_prediction_run(drive, plots / f"{_slug(name)}-prediction.png",
                                f"{name}: next-0.5 s energy, truth (IMU) vs the recorded "
                                "daemon and the predictors")
    if plots and report:
        plot_r_per_channel({t: {n: np.array(v, dtype=float) for n, v in rep["pearson_r"].items()}
                            for t, rep in report.items()}, plots / "pearson-r.png")
        print(f"plots written to {plots}/")
    if args.json:
        Path(args.json).write_text(json.dumps(json_safe(report), indent=1) + "\n")
    return report_failures("hil eval", outcome.failures)


def _protocol_labels(args: argparse.Namespace, cards: tuple, models: dict) -> tuple:
    """The cards, a non-causal one labelled NON-CAUSAL under the paper protocol and
    refused under the causal one (one line, before any work)."""
    from hil.errors import HilError, InputFileError
    from hil.model.evaluate import non_causal_name

    if args.protocol == "paper" and args.trace:
        raise HilError("hil eval: --protocol paper scores simulated tracks and PVS folders; "
                         "a recorded bench run's daemon predictions are causal (drop --trace)")
    if args.protocol == "causal" and (args.paper_ridge or args.fit_paper_ridge):
        raise HilError("hil eval: --paper-ridge and --fit-paper-ridge need --protocol paper")
    out = []
    for label, path in cards:
        features = models[label][1]
        if not features.causal:
            if args.protocol == "causal":
                raise InputFileError(f"{path}: a NON-CAUSAL model ({features.right_buffer_s:g} "
                                     "s right-hand buffer); score it with --protocol paper")
            label = non_causal_name(label)
        out.append((label, path))
    return tuple(out)


def _paper_ridge_path(args: argparse.Namespace, models: dict) -> str:
    """The NON-CAUSAL ridge file: fitted now (--fit-paper-ridge; development roads only),
    given (--paper-ridge) or bundled; its buffer must be the protocol's."""
    from hil.model.bundled import default_paper_ridge

    features = next(iter(models.values()))[1].with_buffer(args.buffer_s)
    return _ridge_file(args.fit_paper_ridge, args.paper_ridge, default_paper_ridge(),
                       features, "NON-CAUSAL ridge", "--fit-paper-ridge")


def _ridge_path(args: argparse.Namespace, models: dict) -> str:
    """The ridge file to score: fitted now (--fit-ridge), given (--ridge) or bundled."""
    from hil.model.bundled import default_ridge

    features = next(iter(models.values()))[1].causal_twin()
    return _ridge_file(args.fit_ridge, args.ridge, default_ridge(), features,
                       "ridge baseline", "--fit-ridge")


def _ridge_file(fit: str | None, given: str | None, bundled: Path, features: FeatureConfig,
                what: str, fit_option: str) -> str:
    """Fit a ridge on the development roads into ``fit``, or check the ``given`` (else the
    bundled) file: it must read, and its buffer must be that of ``features``."""
    from hil.errors import InputFileError
    from hil.model.ridge import RidgeBaseline, development_scenarios, fit_ridge

    if fit:
        print(f"hil eval: fitting the {what} on the development roads", flush=True)
        fit_ridge(development_scenarios(), features).save(fit)
        print(f"hil eval: {what} written to {fit}", flush=True)
        return str(Path(fit).resolve())
    path = Path(given) if given else Path(bundled)
    if not path.is_file():
        raise InputFileError(f"{path}: no such ridge baseline file")
    buffer_s = RidgeBaseline.load(path).features.right_buffer_s  # a bad file: one line now
    if abs(buffer_s - features.right_buffer_s) > 1e-9:
        raise InputFileError(f"{path}: its features have a {buffer_s:g} s right-hand buffer, "
                             f"the protocol {features.right_buffer_s:g} s (fit one: "
                             f"{fit_option})")
    return str(path.resolve())


#: Printed under every stated-space table of the paper protocol.
CEILING_NOTE = ("Note: the causal ceiling bounds causal predictors only; a NON-CAUSAL "
                "predictor reads up to the buffer past t, so its 'of ceiling' may exceed "
                "100 % and is no measure of what is possible on a live bus.")


def _labelled(rep: dict, paper) -> dict:  # type: ignore[no-untyped-def]
    """The report with its protocol: which predictors are NON-CAUSAL, and why."""
    from hil.model.evaluate import NON_CAUSAL

    if paper is None:
        rep["protocol"] = {"name": "causal", "causal": True}
        return rep
    names = list(rep["pearson_r"])
    rep["protocol"] = {
        "name": "paper", "causal": False, "label": protocol_title(paper),
        "right_buffer_s": paper.right_buffer_s,
        "non_causal_predictors": [n for n in names if NON_CAUSAL in n],
        "causal_predictors": [n for n in names if NON_CAUSAL not in n],
        "ceiling_note": CEILING_NOTE,
    }
    return rep


def protocol_title(paper) -> str:  # type: ignore[no-untyped-def]
    return (f"NON-CAUSAL (the paper's buffer-and-crop: maps read {paper.right_buffer_s:g} s "
            "past t; [NON-CAUSAL] rows beside the causal ones)")


def _check_inputs(folders: list[str], traces: list[str]) -> None:
    """A missing PVS folder or trace file is one line before any case runs."""
    from hil.errors import InputFileError
    from hil.trace.formats import TraceError, trace_format

    for folder in folders:
        if not Path(folder).is_dir():
            raise InputFileError(f"{folder}: no such folder (point at a 'PVS n' folder)")
    for path in traces:
        trace_format(path)  # a suffix no reader knows
        if not Path(path).is_file():
            raise TraceError(f"{path}: no such file")


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "-" for c in name).strip("-").lower()


def _print_track(title: str, rep: dict) -> None:
    from hil.model.report import flat_table, lead_table, r_table, scores_table, speed_table

    protocol = rep.get("protocol") or {}
    if not protocol.get("causal", True):
        title = f"{protocol['label']} {title}"
    note = "" if protocol.get("causal", True) else "\n" + textwrap.fill(CEILING_NOTE, 100)

    print(f"\n{title}: Pearson R per channel in log(1 + E), the models' output space (mean "
          "over conditions, every evaluated row)\n")
    print(r_table(rep["pearson_r"]))
    scores = rep["scores"]
    rows = ("on the causal ceiling's rows" if scores["ceiling"] else "every evaluated row")
    for key in ("log_floor", "linear"):
        space = scores[key]
        print(f"\n{title}: Pearson R in {space['space']} (mean over conditions, {rows}); "
              "of ceiling = mean R / the causal ceiling's\n")
        print(scores_table(space) + note)
    print(f"\n{title}: mean R in {scores['log_floor']['space']} by speed (fraction of the "
          "ceiling)\n")
    print(speed_table(scores["log_floor"]) + note)
    lead = rep["phase_lead"]
    where = f"at {lead['speed_kmh']:g} km/h" if lead.get("speed_kmh") else "at the labels"
    print(f"\n{title}: phase lead of the energy peak on shocks {where} "
          "(+: the prediction peaks before the realised energy)\n")
    print(lead_table(lead))
    print(f"\n{title}: silent baseline on flat road (mean E in SI units², false-trigger "
          "rate)\n")
    print(flat_table(rep["flat_road"]))
    print(flush=True)


def _track_plots(plots: Path, track: str, lead_runs: list, timings: dict,
                 lead_speed_kmh: float) -> None:
    from hil.model.plots import plot_lead_distribution, plot_prediction_run, plot_shock
    from hil.model.shock_timing import shock_timings

    if not lead_runs:
        return
    show = lead_runs[len(lead_runs) // 2]
    c = show.condition
    plot_prediction_run(show.drive, plots / f"{track}-prediction.png",
                        f"{track}, {c.speed_kmh:g} km/h, {c.mass_kg:g} kg: next-0.5 s energy")
    own = shock_timings(show.drive, 1)
    if own:
        plot_shock(show.drive, own[0], plots / f"{track}-shock.png",
                   f"{track}, {c.speed_kmh:g} km/h, {c.mass_kg:g} kg: "
                   f"the first {own[0].shock.kind}")
    plot_lead_distribution(timings, plots / f"{track}-lead.png",
                           f"{track}: phase lead at {lead_speed_kmh:g} km/h")
