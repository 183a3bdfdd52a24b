"""The learned baselines (hil.model.baselines): size, causality of the raw window,
training and loading through the same path as the PI-GCNN, ONNX parity."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hil.dataset.store import Dataset
from hil.model.checkpoint import build_network, load_model
from hil.model.data import FeatureStore
from hil.model.export import export_onnx, onnx_matches_torch
from hil.model.features import (
    FeatureConfig,
    input_modes,
    raw_history_samples,
    raw_windows,
    smoothed_modes,
)
from hil.model.network import NetworkConfig, parameter_count
from hil.model.train import OptimConfig, TrainConfig, train

pytestmark = pytest.mark.usefixtures("torch_one_thread")
KINDS = ("cnn1d", "bilstm")


@pytest.mark.parametrize("kind", KINDS)
def test_about_a_tenth_of_a_million_parameters_like_the_pigcnn(kind) -> None:
    model = build_network(NetworkConfig(kind=kind))
    pigcnn = parameter_count(build_network(NetworkConfig()))
    assert 0.75 * pigcnn < parameter_count(model) < 1.5 * pigcnn
    assert parameter_count(model) * 4 < 1_000_000


def test_unknown_kind_is_refused_with_the_choices() -> None:
    with pytest.raises(ValueError, match="cnn1d"):
        NetworkConfig(kind="transformer")


def test_smoothed_modes_is_the_causal_boxcar() -> None:
    x = np.random.default_rng(0).normal(size=(3, 50))
    got = smoothed_modes(x, 4)
    assert got[:, 10] == pytest.approx(x[:, 7:11].mean(axis=1), rel=1e-5)
    assert got[:, 1] == pytest.approx(x[:, 0:2].mean(axis=1), rel=1e-5)  # record start


@pytest.mark.parametrize("kind", KINDS)
def test_changing_samples_after_t_never_changes_the_prediction_at_t(kind) -> None:
    cfg = NetworkConfig(kind=kind)
    torch.manual_seed(0)
    model = build_network(cfg).eval()
    rng = np.random.default_rng(1)
    x = rng.normal(size=(3, 2000))
    t = np.array([900, 1500])
    assert t.min() >= raw_history_samples(cfg.raw_samples, cfg.raw_step)
    y = x.copy()
    y[:, 901:] += rng.normal(scale=5.0, size=(3, 1099))  # everything after the first t
    windows = [raw_windows(smoothed_modes(s, cfg.raw_step), t, cfg.raw_samples, cfg.raw_step)
               for s in (x, y)]
    assert windows[0].shape == (2, 3, cfg.raw_samples)
    np.testing.assert_array_equal(windows[0][0], windows[1][0])
    assert not np.allclose(windows[0][1], windows[1][1])  # the later one does see it
    speed, energy = torch.full((2,), 15.0), torch.ones(2, 3)
    with torch.no_grad():
        a, b = (model(torch.from_numpy(w), speed, energy) for w in windows)
    torch.testing.assert_close(a[0], b[0], rtol=0, atol=0)


@pytest.mark.parametrize("kind", KINDS)
def test_trains_saves_and_loads_through_the_common_path(kind, small_dataset_path, tmp_path
                                                        ) -> None:
    out = tmp_path / kind
    config = TrainConfig(dataset=str(small_dataset_path), out=str(out), seed=3,
                         train_samples_per_epoch=256, val_samples=256,
                         network=NetworkConfig(kind=kind),
                         optim=OptimConfig(epochs=2, batch_size=32))
    result = train(config)
    assert all(np.isfinite(h["val_loss"]) for h in result["history"])
    card = json.loads((out / "model.json").read_text())
    assert card["name"] == kind and card["network"]["kind"] == kind
    model, _ = load_model(out / "model.json")
    assert type(model).__name__ == {"cnn1d": "CNN1D", "bilstm": "BiLSTM"}[kind]
    # The training batch's raw window is the direct feature path on the row's own run.
    ds = Dataset.open(small_dataset_path)
    store = FeatureStore(ds, FeatureConfig())
    rows = np.asarray(ds.val_index)[:8]
    batch = store.batch(rows, raw=(model.config.raw_samples, model.config.raw_step))
    run = int(ds.run_of(rows[:1])[0])
    sig = np.asarray(ds.signals[ds.run_slice(run)], dtype=np.float64)
    direct = raw_windows(smoothed_modes(input_modes(sig[:, 0:3], sig[:, 3:6], FeatureConfig()),
                                        model.config.raw_step),
                         rows[:1] - ds.run_offsets[run], model.config.raw_samples,
                         model.config.raw_step)
    np.testing.assert_allclose(batch.raw[:1], direct, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("kind", KINDS)
def test_onnx_runtime_agrees_with_torch(kind, tmp_path) -> None:
    torch.manual_seed(0)
    model = build_network(NetworkConfig(kind=kind)).eval()
    g = torch.Generator().manual_seed(2)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.1 * torch.randn(p.shape, generator=g))
    path = export_onnx(model, tmp_path / f"{kind}.onnx", 60, 32)
    assert onnx_matches_torch(model, path, 60, 32) < 1e-4
