"""``hil train``: train a PI-GCNN from a TOML config."""

from __future__ import annotations

import argparse
import json


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train", help="train the PI-GCNN on a built dataset (seeded, resumable)",
        description="Train from a TOML config (configs/pigcnn.toml is the seed's full "
        "schedule; configs/pigcnn-level.toml the bundled model's, on the data of hil dataset "
        "--out data/train-quiet --steady-keep 0.2 --quiet-runs 24). Writes checkpoint.pt every "
        "epoch and model.pt + model.json (the model card) for the best validation loss into "
        "the config's out folder. CPU by default, CUDA when present; for several processes "
        "or GPUs run it under torchrun (DistributedDataParallel, gloo on CPU).",
        epilog="Examples: hil dataset --out data/train && hil train configs/pigcnn-cpu.toml | "
        "hil train configs/pigcnn.toml --epochs 1 --samples 512 --val-samples 512 --out "
        "runs/check",
    )
    p.add_argument("config", metavar="CONFIG", help="training config (TOML)")
    p.add_argument("--resume", action="store_true",
                   help="continue from the out folder's checkpoint.pt")
    p.add_argument("--epochs", type=int, default=None, help="override optim.epochs")
    p.add_argument("--stop-after", type=int, default=None, metavar="N",
                   help="stop after N epochs of this call (resume later with --resume)")
    p.add_argument("--out", default=None, metavar="DIR", help="override the output folder")
    p.add_argument("--dataset", default=None, metavar="DIR", help="override the dataset")
    p.add_argument("--samples", type=int, default=None, metavar="N",
                   help="override train_samples_per_epoch (e.g. 512 with --epochs 1: a "
                   "minute's check that a config trains end to end)")
    p.add_argument("--val-samples", type=int, default=None, metavar="N",
                   help="override val_samples")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from tqdm import tqdm

    from hil.errors import HilError
    from hil.model.train import load_train_config, train

    config = load_train_config(args.config)
    if args.out:
        config = dataclasses.replace(config, out=args.out)
    if args.dataset:
        config = dataclasses.replace(config, dataset=args.dataset)
    for name, value, field in (("--samples", args.samples, "train_samples_per_epoch"),
                               ("--val-samples", args.val_samples, "val_samples")):
        if value is not None:
            if value < 1:
                raise HilError(f"{name} must be at least 1, got {value}")
            config = dataclasses.replace(config, **{field: value})
    if args.epochs:
        config = dataclasses.replace(config, optim=dataclasses.replace(config.optim,
                                                                      epochs=args.epochs))
    bar = None

    def progress(info: dict) -> None:
        nonlocal bar
        if "epoch_done" in info:
            if bar is not None:
                bar.close()
                bar = None
            rec = info["epoch_done"]
            print(f"epoch {rec['epoch']:>3}  train {rec['train_loss']:.4f}  "
                  f"val {rec['val_loss']:.4f}  mean R {rec['val_mean_r']:.3f}  "
                  f"({rec['epoch_s']} s)", flush=True)
            return
        if bar is None:
            bar = tqdm(total=info["steps"], desc=f"epoch {info['epoch']}", unit="step",
                       disable=None, leave=False)
        bar.update(info["step"] - bar.n)
        bar.set_postfix(loss=f"{info['loss']:.4f}")

    result = train(config, resume=args.resume, stop_after=args.stop_after, progress=progress)
    print(json.dumps({"out": result["out"], "best_val_loss": result["best_val_loss"]}))
    return 0
