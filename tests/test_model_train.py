"""Training on a small dataset: artefacts, reproducibility, resume, DDP replicas."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from hil.errors import InputFileError
from hil.model.checkpoint import load_model
from hil.model.train import OptimConfig, TrainConfig, load_train_config, train

ROOT = Path(__file__).resolve().parent.parent


def tiny(dataset: Path, out: Path, epochs: int = 2) -> TrainConfig:
    return TrainConfig(dataset=str(dataset), out=str(out), seed=3,
                       train_samples_per_epoch=128, val_samples=128,
                       optim=OptimConfig(epochs=epochs, batch_size=32))


def weights(out: Path) -> dict[str, torch.Tensor]:
    return torch.load(out / "checkpoint.pt", weights_only=False)["model"]


def test_training_writes_a_model_card_and_loads_safely(small_dataset_path, tmp_path) -> None:
    result = train(tiny(small_dataset_path, tmp_path / "run"))
    out = tmp_path / "run"
    assert len(result["history"]) == 2
    assert all(np.isfinite(h["val_loss"]) for h in result["history"])
    card = json.loads((out / "model.json").read_text())
    assert 50_000 < card["parameters"] < 150_000
    assert card["features"]["lookahead_s"] == 0.04 and card["loss"]["gamma"] == 0.6
    assert len(card["metrics"]["val_pearson_r"]) == 12
    model, _ = load_model(out / "model.json")
    assert not model.training
    # A tampered weights file is refused.
    (out / "model.pt").write_bytes((out / "model.pt").read_bytes() + b"x")
    with pytest.raises(InputFileError, match="SHA-256"):
        load_model(out / "model.json")


def test_same_seed_same_weights_and_resume_continues_exactly(small_dataset_path, tmp_path
                                                             ) -> None:
    straight = tmp_path / "straight"
    train(tiny(small_dataset_path, straight, epochs=2))
    again = tmp_path / "again"
    train(tiny(small_dataset_path, again, epochs=2))
    split = tmp_path / "split"
    train(tiny(small_dataset_path, split, epochs=2), stop_after=1)  # interrupted
    assert torch.load(split / "checkpoint.pt", weights_only=False)["epoch"] == 1
    train(tiny(small_dataset_path, split, epochs=2), resume=True)
    a, b, c = weights(straight), weights(again), weights(split)
    for name in a:
        assert torch.equal(a[name], b[name]), name
        assert torch.equal(a[name], c[name]), name
    other = tmp_path / "other"
    train(dataclasses.replace(tiny(small_dataset_path, other, epochs=2), seed=4))
    assert not all(torch.equal(a[n], weights(other)[n]) for n in a)


def test_config_file_errors_name_the_file(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('dataset = "x"\n[optim]\nepochz = 3\n')
    with pytest.raises(InputFileError, match=r"bad\.toml.*epochz"):
        load_train_config(bad)
    with pytest.raises(InputFileError, match="no such"):
        load_train_config(tmp_path / "missing.toml")
    bad.write_text('augment_share = 1.5\n')
    with pytest.raises(InputFileError, match=r"bad\.toml.*augment_share"):
        load_train_config(bad)
    bad.write_text('[network]\nkind = "transformer"\n')
    with pytest.raises(InputFileError, match=r"bad\.toml.*cnn1d"):
        load_train_config(bad)
    config = load_train_config(ROOT / "configs/pigcnn.toml")
    assert config.optim.epochs == 100 and config.optim.batch_size == 64
    assert config.loss.lambda_sparse == 0.05 and config.loss.lambda_phys == 0.1


@pytest.mark.slow
def test_two_cpu_processes_under_torchrun_keep_identical_replicas(small_dataset_path,
                                                                  tmp_path) -> None:
    cfg = tmp_path / "ddp.toml"
    cfg.write_text(
        f'dataset = "{small_dataset_path}"\nout = "{tmp_path / "ddp"}"\nseed = 1\n'
        "train_samples_per_epoch = 256\nval_samples = 128\n[optim]\nepochs = 1\n"
        "batch_size = 32\n")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
         "-m", "hil", "train", str(cfg)],
        capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    card = json.loads((tmp_path / "ddp" / "model.json").read_text())
    assert card["distributed"] == {"world_size": 2, "replicas_agree": True}


def test_the_ablation_configs_differ_from_the_full_model_only_where_the_seed_says() -> None:
    full = load_train_config(ROOT / "configs/ablation-full.toml")
    assert full.network == load_train_config(ROOT / "configs/pigcnn.toml").network
    assert full.loss == load_train_config(ROOT / "configs/pigcnn.toml").loss
    variants = {name: load_train_config(ROOT / f"configs/ablation-{name}.toml")
                for name in ("m0", "m1", "m2")}
    expected = {  # (gate, sparsity, physics)
        "m0": (False, 0.0, 0.0),
        "m1": (False, 0.05, 0.1),
        "m2": (True, 0.0, 0.0),
    }
    for name, cfg in variants.items():
        got = (cfg.network.use_gate, cfg.loss.lambda_sparse, cfg.loss.lambda_phys)
        assert got == expected[name], name
        assert cfg.features == full.features and cfg.optim == full.optim, name
        assert cfg.train_samples_per_epoch == full.train_samples_per_epoch, name
    assert (full.network.use_gate, full.loss.lambda_sparse, full.loss.lambda_phys) == (
        True, 0.05, 0.1)
    # The learned baselines: same schedule and data, raw windows, Huber only.
    for kind in ("cnn1d", "bilstm"):
        cfg = load_train_config(ROOT / f"configs/baseline-{kind}.toml")
        assert cfg.network.kind == kind and cfg.network.input_kind == "raw"
        assert (cfg.loss.lambda_sparse, cfg.loss.lambda_phys) == (0.0, 0.0)
        assert cfg.optim == full.optim and cfg.features == full.features
        assert cfg.train_samples_per_epoch == full.train_samples_per_epoch


def test_a_window_longer_than_the_dataset_edges_is_refused(small_dataset_path, tmp_path
                                                           ) -> None:
    from hil.model.features import FeatureConfig

    config = dataclasses.replace(tiny(small_dataset_path, tmp_path / "long"),
                                 features=FeatureConfig(history_s=3.0))
    with pytest.raises(ValueError, match="samples of history"):
        train(config)


def test_a_card_of_buffered_features_says_non_causal_and_a_causal_one_causal(tmp_path) -> None:
    from hil.model.checkpoint import build_network
    from hil.model.features import FeatureConfig
    from hil.model.train import save_model

    for buffer_s, causal in ((0.0, True), (0.5, False)):
        config = dataclasses.replace(TrainConfig(), features=FeatureConfig(right_buffer_s=buffer_s))
        out = tmp_path / str(buffer_s)
        out.mkdir()
        save_model(build_network(config.network), config, out, [], {})
        card = json.loads((out / "model.json").read_text())
        assert card["causal"] is causal and card["features"]["right_buffer_s"] == buffer_s
        assert ("non_causal" in card) is not causal
        if not causal:
            assert "cannot run on a live bus" in card["non_causal"]


def test_the_paper_protocol_config_is_buffered_and_the_cpu_one_causal() -> None:
    paper = load_train_config(ROOT / "configs/paper-protocol.toml")
    assert paper.features.right_buffer_s == 0.5 and not paper.features.causal
    assert load_train_config(ROOT / "configs/pigcnn-cpu.toml").features.causal


def test_a_run_can_start_from_another_models_backbone(small_dataset_path, tmp_path) -> None:
    donor_out = tmp_path / "donor"
    train(tiny(small_dataset_path, donor_out, epochs=1))
    donor, _ = load_model(donor_out / "model.json")
    config = dataclasses.replace(tiny(small_dataset_path, tmp_path / "run", epochs=1),
                                 init_backbone=str(donor_out / "model.json"),
                                 optim=OptimConfig(epochs=1, batch_size=32, lr=0.0,
                                                   lr_min=0.0))
    train(config)
    got = weights(tmp_path / "run")
    for k, v in donor.state_dict().items():
        if k.startswith("backbone.") and v.dtype.is_floating_point and "running" not in k:
            assert torch.equal(got[k], v), k  # lr 0: the donor's weights, untouched
    bad = dataclasses.replace(config, network=dataclasses.replace(config.network,
                                                                  widths=(8, 16, 24)))
    with pytest.raises(InputFileError, match="backbone does not fit"):
        train(bad)
