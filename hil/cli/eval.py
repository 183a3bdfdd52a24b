"""``hil eval``: Pearson R of the model and the baselines on the test tracks."""

from __future__ import annotations

import argparse
import json

from hil.cli.options import positive_int


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "eval", help="score a model against the baselines on Track A/B (out of distribution)",
        description="Simulate each track at every speed and mass of its [evaluation] grid "
        "(the seed's out-of-distribution boundary: 15-120 km/h, 3000-9000 kg), predict from "
        "the IMU channels, and print Pearson R per channel (3 modes x 4 bands) in the "
        "model's output space log(1+E), averaged over the conditions, for the model, the "
        "real-time baseline (CWT energy of the past 0.14 s) and persistence (the past "
        "0.5 s as the forecast); the baselines use the model's causal CWT.",
        epilog="Example: hil eval --model runs/pigcnn-cpu/model.json --tracks track_a track_b",
    )
    p.add_argument("--model", action="append", default=[], metavar="CARD",
                   help="model card (model.json); repeat to compare several "
                   "(default: the bundled model)")
    p.add_argument("--tracks", nargs="+", default=["track_a", "track_b"], metavar="TRACK")
    p.add_argument("--speeds", nargs="+", type=float, default=None, metavar="KMH",
                   help="override the tracks' speed grid")
    p.add_argument("--masses", nargs="+", type=float, default=None, metavar="KG",
                   help="override the tracks' mass grid")
    p.add_argument("--stride", type=positive_int, default=5,
                   help="evaluate every N-th valid sample (default: %(default)s, 100 Hz)")
    p.add_argument("--json", metavar="FILE", help="also write the per-condition R values")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from hil.model.bundled import default_model_card
    from hil.model.evaluate import Condition, evaluate_conditions
    from hil.model.features import FeatureConfig
    from hil.model.train import load_model
    from hil.sim.scenario import load_scenario
    from hil.spectral.bands import BAND_NAMES

    cards = args.model or [str(default_model_card())]
    models = {}
    for card_path in cards:
        model, card = load_model(card_path)
        models[card.get("label") or card_path] = (model,
                                                  FeatureConfig.from_dict(card["features"]))
    tables = {}
    for track in args.tracks:
        sc = load_scenario(track)
        speeds = args.speeds or list(sc.eval_speeds_kmh) or [sc.speed.range_kmh()[0]]
        masses = args.masses or list(sc.eval_total_mass_kg) or [sc.total_mass_kg or 5500.0]
        conditions = [Condition(track, v, m) for v in speeds for m in masses]
        print(f"{track}: {len(conditions)} conditions ({speeds} km/h x {masses} kg)",
              flush=True)
        r = evaluate_conditions(conditions, models, stride=args.stride,
                                progress=lambda c: print(f"  done {c.speed_kmh:g} km/h "
                                                         f"{c.mass_kg:g} kg", flush=True))
        tables[track] = {name: np.nanmean(v, axis=0) for name, v in r.items()}
        _print_table(track, tables[track], BAND_NAMES)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({t: {n: v.tolist() for n, v in tab.items()} for t, tab in tables.items()},
                      fh, indent=1)
    return 0


def _print_table(track: str, table: dict, band_names) -> None:  # type: ignore[no-untyped-def]
    head = " | ".join(f"{m[0].upper()} {b}" for m in ("heave", "pitch", "roll")
                      for b in band_names)
    print(f"\n{track}: Pearson R (mean over conditions)\n| model | {head} | mean |")
    print("|---" * 14 + "|")
    for name, r in table.items():
        cells = " | ".join(f"{x:.3f}" for x in r)
        print(f"| {name} | {cells} | {float(r.mean()):.3f} |")
    print()
