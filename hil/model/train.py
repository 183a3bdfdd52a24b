"""Training: seeded, resumable, CPU by default, CUDA when present, DDP under torchrun.

``hil train CONFIG`` reads a TOML file (``configs/pigcnn.toml``; every field below is
a key there). Each epoch writes ``checkpoint.pt`` (model, optimiser, scheduler, RNG
state) into the run folder; ``--resume`` continues from it. The best epoch on the
validation loss is saved as ``model.pt`` (a plain state dict: it loads with
``torch.load(weights_only=True)``) plus ``model.json``, the model card.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from hil.errors import InputFileError
from hil.model.checkpoint import build_network
from hil.model.correlation import pearson_per_channel
from hil.model.data import Batch, FeatureStore, check_future, check_history
from hil.model.features import FeatureConfig, raw_history_samples
from hil.model.loss import LossConfig, LossTerms, level_loss, pigcnn_loss
from hil.model.network import NetworkConfig, parameter_count
from hil.spectral.cwt import CwtConfig
from hil.tomlfile import read_toml


@dataclass(frozen=True)
class OptimConfig:
    epochs: int = 100
    batch_size: int = 64
    lr: float = 1e-3
    lr_min: float = 1e-5
    weight_decay: float = 0.0


@dataclass(frozen=True)
class TrainConfig:
    dataset: str = "data/train"
    out: str = "runs/pigcnn"
    seed: int = 0
    #: Subsample the balanced training rows per epoch (None: all of them).
    train_samples_per_epoch: int | None = None
    val_samples: int | None = 20_000
    #: Road-gain augmentation (not in the seed): this share of each training batch gets
    #: a gain drawn log-uniformly from [augment_gain_min, 1] (see ``FeatureStore.batch``),
    #: so the network sees roads smoother than any in the dataset. 0 turns it off.
    augment_share: float = 0.0
    augment_gain_min: float = 0.05
    #: With the augmentation: put the sensor noise back at its fixed level after the
    #: gain (``FeatureStore.batch``), instead of scaling it with the road.
    augment_noise: bool = False
    #: The feature cache's dtype: "float16" (as the bundled model was trained) or
    #: "float32" (quiet maps are float16 subnormals).
    cache_dtype: str = "float16"
    #: A model card whose convolutional backbone (``backbone.*`` weights) this run starts
    #: from instead of a random one; the rest of the network starts fresh. None: random.
    init_backbone: str | None = None
    device: str = "auto"
    features: FeatureConfig = field(default_factory=FeatureConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)

    def __post_init__(self) -> None:
        if not 0.0 <= self.augment_share <= 1.0:
            raise ValueError(f"augment_share must be in [0, 1] (got {self.augment_share})")
        if not 0.0 < self.augment_gain_min <= 1.0:
            raise ValueError(f"augment_gain_min must be in (0, 1] (got {self.augment_gain_min})")

        if self.network.level_features != self.features.level_count:
            raise ValueError(
                f"network.level_features = {self.network.level_features} but the features "
                f"give {self.features.level_count} levels (features.level_inputs, "
                "level_windows_s, wheelbase_m)")

    def as_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self), default=str))


def _load_backbone(model: nn.Module, card_path: str) -> None:
    """Copy the ``backbone.*`` weights of the model at ``card_path`` into ``model``."""
    from hil.model.checkpoint import load_model

    donor, _ = load_model(card_path)
    theirs = {k: v for k, v in donor.state_dict().items() if k.startswith("backbone.")}
    ours = model.state_dict()
    bad = [k for k, v in theirs.items() if k not in ours or ours[k].shape != v.shape]
    if not theirs or bad:
        raise InputFileError(f"{card_path}: its backbone does not fit this network"
                             + (f" ({bad[0]})" if bad else " (it has none)"))
    model.load_state_dict(theirs, strict=False)


def load_train_config(path: str | Path) -> TrainConfig:
    """A TOML training config; unknown keys and bad values are one-line errors."""
    path = Path(path)
    data = read_toml(path, "training config")
    try:
        return _build(TrainConfig, data, path.stem)
    except (TypeError, ValueError) as exc:
        raise InputFileError(f"{path}: {exc}") from None


def _build(cls: type, data: dict[str, Any], label: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"[{label}] unknown key {unknown[0]!r} "
                         f"(allowed: {', '.join(sorted(fields))})")
    kwargs: dict[str, Any] = {}
    nested = {"features": FeatureConfig, "network": NetworkConfig, "loss": LossConfig,
              "optim": OptimConfig, "cwt": CwtConfig}
    for name, value in data.items():
        if name in nested and isinstance(value, dict):
            kwargs[name] = _build(nested[name], value, name)
        elif isinstance(getattr(cls(), name, None), tuple) and isinstance(value, list):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


# ----------------------------------------------------------------------------- distributed
@dataclass(frozen=True)
class Dist:
    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def _init_distributed(device: torch.device) -> Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    import torch.distributed as td

    backend = "nccl" if device.type == "cuda" else "gloo"
    td.init_process_group(backend=backend)
    return Dist(rank=td.get_rank(), world=td.get_world_size())


def pick_device(name: str) -> torch.device:
    if name == "auto":
        if torch.cuda.is_available():
            local = int(os.environ.get("LOCAL_RANK", "0"))
            return torch.device(f"cuda:{local}")
        return torch.device("cpu")
    return torch.device(name)


# ----------------------------------------------------------------------------- training
def _raw_spec(network: NetworkConfig) -> tuple[int, int] | None:
    return (network.raw_samples, network.raw_step) if network.input_kind == "raw" else None


def _tensors(batch: Batch, network: NetworkConfig, device: torch.device
             ) -> tuple[torch.Tensor, ...]:
    """(x, speed, gate energy, E_in, target) on ``device``; x as the network consumes it;
    on the level path the target is in log(E + floor)."""
    target = batch.target_log if network.level_features else batch.target
    return tuple(torch.from_numpy(a).to(device) for a in
                 (batch.model_input(network.input_kind), batch.speed_mps, batch.energy,
                  batch.input_energy, target))


def _loss(module: nn.Module, model: nn.Module, tensors: tuple[torch.Tensor, ...],
          config: TrainConfig) -> tuple[LossTerms, torch.Tensor]:
    """The loss terms and the prediction in log(1 + E) (detached on the level path)."""
    x, speed, energy, e_in, target = tensors
    if not config.network.level_features:
        pred = module(x, speed, energy)
        return pigcnn_loss(pred, target, e_in, config.loss), pred
    out_log, gate = module(x, speed, energy, log_space=True)
    terms = level_loss(out_log, gate, target, e_in, model.floor, config.loss)
    with torch.no_grad():
        pred = torch.log1p(model.floor * (torch.exp(out_log - model.log_floor) - 1.0))
    return terms, pred


def _gains(rng: np.random.Generator, n: int, config: TrainConfig) -> np.ndarray | None:
    if config.augment_share <= 0:
        return None
    log_g = rng.uniform(np.log(config.augment_gain_min), 0.0, size=n)
    return np.where(rng.random(n) < config.augment_share, np.exp(log_g), 1.0)


def evaluate(model: nn.Module, store: FeatureStore, rows: np.ndarray, config: TrainConfig,
             device: torch.device, batch_size: int = 512) -> dict[str, Any]:
    model.eval()
    preds, targets, losses = [], [], []
    with torch.no_grad():
        for i in range(0, len(rows), batch_size):
            b = store.batch(rows[i:i + batch_size], raw=_raw_spec(config.network))
            terms, pred = _loss(model, model, _tensors(b, config.network, device), config)
            losses.append(float(terms.total) * len(b.rows))
            preds.append(pred.cpu().numpy())
            targets.append(b.target)
    pred, target = np.concatenate(preds), np.concatenate(targets)
    r = pearson_per_channel(pred, target)
    return {"loss": sum(losses) / len(rows), "pearson_r": r.tolist(),
            "mean_r": float(np.nanmean(r))}


def train(config: TrainConfig, *, resume: bool = False, stop_after: int | None = None,
          progress: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Train (or, with ``resume``, continue) per ``config``. ``stop_after`` ends this call
    after that many epochs, leaving a checkpoint to resume: time-boxed sessions."""
    from hil.dataset.store import Dataset

    device = pick_device(config.device)
    dist = _init_distributed(device)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng([config.seed, dist.rank])
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)

    dataset = Dataset.open(config.dataset)
    train_rows = np.asarray(dataset.train_index)
    val_rows = np.asarray(dataset.val_index)
    needed = config.features.history_samples
    if config.network.input_kind == "raw":
        needed = raw_history_samples(config.network.raw_samples, config.network.raw_step)
    if config.features.level_inputs:
        # The levels reach further back than the maps: rows too early in their run to have
        # that history are left out, not refused (they would read the previous run).
        def early(rows: np.ndarray) -> np.ndarray:
            return rows - dataset.run_offsets[dataset.run_of(rows)] < needed

        train_rows, val_rows = train_rows[~early(train_rows)], val_rows[~early(val_rows)]
    for rows in (train_rows, val_rows):
        check_history(dataset, rows, needed)
        check_future(dataset, rows, config.features.future_samples)
    store = FeatureStore(dataset, config.features, cache_dtype=config.cache_dtype,
                         noise_seed=config.seed if config.augment_noise else None)
    if config.val_samples and len(val_rows) > config.val_samples:
        val_rows = np.sort(np.random.default_rng([config.seed, 77]).choice(
            val_rows, config.val_samples, replace=False))

    model = build_network(config.network).to(device)
    if config.init_backbone and not (resume and (out / "checkpoint.pt").is_file()):
        _load_backbone(model, config.init_backbone)
    module: nn.Module = model
    if dist.world > 1:
        module = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)
    opt = config.optim
    optimizer = torch.optim.Adam(model.parameters(), lr=opt.lr, weight_decay=opt.weight_decay)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=opt.epochs,
                                                           eta_min=opt.lr_min)
    start_epoch, best, history = 0, math.inf, []
    ckpt_path = out / "checkpoint.pt"
    if resume and ckpt_path.is_file():
        ckpt = torch.load(ckpt_path, map_location=device, weights_only=False)
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        torch.set_rng_state(ckpt["torch_rng"])
        rng.bit_generator.state = ckpt["numpy_rng"]
        start_epoch, best, history = ckpt["epoch"], ckpt["best"], ckpt["history"]

    per_epoch = config.train_samples_per_epoch or len(train_rows)
    steps = max(per_epoch // (opt.batch_size * dist.world), 1)
    last_epoch = opt.epochs if stop_after is None else min(opt.epochs, start_epoch + stop_after)
    for epoch in range(start_epoch, last_epoch):
        module.train()
        order = rng.permutation(len(train_rows))[: steps * opt.batch_size * dist.world]
        order = order.reshape(steps, dist.world, opt.batch_size)[:, dist.rank]
        started = time.perf_counter()
        totals = np.zeros(4)
        for step in range(steps):
            b = store.batch(train_rows[np.sort(order[step])], raw=_raw_spec(config.network),
                            gain=_gains(rng, opt.batch_size, config),
                            noise_rng=rng if config.augment_noise else None)
            terms, _ = _loss(module, model, _tensors(b, config.network, device), config)
            optimizer.zero_grad(set_to_none=True)
            terms.total.backward()
            optimizer.step()
            totals += [float(t.detach()) for t in
                       (terms.total, terms.data, terms.sparse, terms.phys)]
            if progress is not None and dist.main:
                progress({"epoch": epoch + 1, "step": step + 1, "steps": steps,
                          "loss": totals[0] / (step + 1)})
        scheduler.step()
        record: dict[str, Any] = {
            "epoch": epoch + 1,
            "train_loss": totals[0] / steps,
            "train_terms": {"data": totals[1] / steps, "sparse": totals[2] / steps,
                            "phys": totals[3] / steps},
            "epoch_s": round(time.perf_counter() - started, 1),
        }
        if dist.main:
            val = evaluate(model, store, val_rows, config, device)
            record.update(val_loss=val["loss"], val_mean_r=val["mean_r"],
                          val_pearson_r=val["pearson_r"])
            history.append(record)
            if val["loss"] < best:
                best = val["loss"]
                save_model(model, config, out, history, dataset.manifest)
            torch.save({"model": model.state_dict(), "optimizer": optimizer.state_dict(),
                        "scheduler": scheduler.state_dict(), "torch_rng": torch.get_rng_state(),
                        "numpy_rng": rng.bit_generator.state, "epoch": epoch + 1,
                        "best": best, "history": history, "config": config.as_dict()},
                       ckpt_path)
            if progress is not None:
                progress({"epoch_done": record})
    result: dict[str, Any] = {"history": history, "best_val_loss": best, "out": str(out),
                              "world_size": dist.world}
    if dist.world > 1:
        import torch.distributed as td

        # DDP keeps replicas identical by construction; check it, and say so in the card.
        mine = torch.tensor([float(p.detach().double().sum()) for p in model.parameters()],
                            dtype=torch.float64)
        gathered = [torch.zeros_like(mine) for _ in range(dist.world)]
        td.all_gather(gathered, mine)
        agree = all(torch.equal(g, gathered[0]) for g in gathered)
        result["replicas_agree"] = agree
        if dist.main:
            card_path = out / "model.json"
            if card_path.is_file():
                card = json.loads(card_path.read_text())
                card["distributed"] = {"world_size": dist.world, "replicas_agree": agree}
                card_path.write_text(json.dumps(card, indent=1, default=str) + "\n")
        td.destroy_process_group()
    return result


def save_model(model: nn.Module, config: TrainConfig, out: Path, history: list[dict],
               manifest: dict[str, Any]) -> Path:
    """``model.pt`` (state dict) and ``model.json`` (the model card)."""
    weights = out / "model.pt"
    torch.save(model.state_dict(), weights)
    digest = hashlib.sha256(weights.read_bytes()).hexdigest()
    card = {
        "name": config.network.kind,
        "weights": weights.name,
        "weights_sha256": digest,
        "parameters": parameter_count(model),
        "features": config.features.as_dict(),
        # A model on the paper's buffered features reads data after t: eval only.
        "causal": config.features.causal,
        **({} if config.features.causal
           else {"non_causal": config.features.non_causal_reason()}),
        "network": config.network.as_dict(),
        "loss": config.loss.as_dict(),
        "optim": dataclasses.asdict(config.optim),
        "seed": config.seed,
        "training_data": {
            "dataset": config.dataset,
            "plan": manifest.get("plan"),
            "kept_samples": manifest.get("kept_samples"),
            "train_samples_per_epoch": config.train_samples_per_epoch,
            "augmentation": {"share": config.augment_share,
                             "gain_min": config.augment_gain_min,
                             **({"fixed_noise": True} if config.augment_noise else {})},
            **({} if config.cache_dtype == "float16" else {"cache_dtype": config.cache_dtype}),
        },
        "epochs_trained": len(history),
        "best_epoch": min(history, key=lambda h: h["val_loss"])["epoch"] if history else None,
        "metrics": history[-1] if history else {},
        **({"level_path": "trained in log(E + sensor floor); served in log(1 + E)"}
           if config.network.level_features else {}),
        "output_space": "log(1 + E), E in heave m²/s⁴ and pitch/roll deg²/s², 12 channels "
        "mode-major (heave 0-3, 3-8, 8-15, 15-20 Hz, pitch ..., roll ...)",
    }
    (out / "model.json").write_text(json.dumps(card, indent=1, default=str) + "\n")
    return weights
