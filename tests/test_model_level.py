"""The level path: band levels in, log(E + floor) out, a per-band gate that can close."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hil.model.features import (
    FeatureConfig,
    band_power_cumsum,
    floor_feature_units,
    level_features,
    power_map,
)
from hil.model.network import PIGCNN, NetworkConfig

LEVELS = FeatureConfig(level_inputs=True, wheelbase_m=5.0)


def _net(**kw: object) -> PIGCNN:
    torch.manual_seed(0)
    return PIGCNN(NetworkConfig(level_features=LEVELS.level_count, **kw)).eval()


def _inputs(batch: int = 3) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    levels = torch.log(torch.tensor(floor_feature_units(), dtype=torch.float32)).repeat(3)
    return (torch.randn(batch, 3, 60, 32, generator=g), torch.full((batch,), 8.0),
            levels + 5.0 * torch.rand(batch, LEVELS.level_count, generator=g))


def test_level_count_and_history_grow_only_with_the_level_path():
    plain = FeatureConfig()
    assert plain.level_count == 0 and plain.level_history_samples == 0
    assert LEVELS.level_count == 36
    assert FeatureConfig(level_inputs=True).level_count == 24
    assert LEVELS.history_samples > plain.history_samples
    # A card's JSON lists come back as the tuple the config hashes with.
    assert FeatureConfig.from_dict(
        {**LEVELS.as_dict(), "level_windows_s": [0.14, 0.5]}) == LEVELS


def test_levels_at_t_ignore_every_sample_after_t():
    rng = np.random.default_rng(0)
    modes = rng.normal(size=(3, 3000))
    speed = np.full(3000, 6.0)
    t = np.array([2400, 2600])
    base = level_features(band_power_cumsum(power_map(modes, LEVELS), LEVELS), t, speed[t],
                          LEVELS)
    later = modes.copy()
    later[:, 2601:] += 50.0 * rng.normal(size=(3, 3000 - 2601))
    moved = level_features(band_power_cumsum(power_map(later, LEVELS), LEVELS), t, speed[t],
                           LEVELS)
    np.testing.assert_array_equal(base[1], moved[1])


def test_the_wheelbase_term_sees_what_the_front_axle_met():
    """A burst L/v before t is far louder in the wheelbase term than in the 0.5 s level
    (which holds only the causal kernels' tail of it)."""
    fs = LEVELS.sample_rate_hz
    modes = np.zeros((3, 4000))
    modes[0, 2000:2050] = np.sin(np.arange(50) * 2 * np.pi * 5 / fs) * 5.0
    t = np.array([2000 + round(5.0 / 4.2 * fs)])  # 1.19 s later at 4.2 m/s (15 km/h)
    lv = level_features(band_power_cumsum(power_map(modes, LEVELS), LEVELS), t,
                        np.array([4.2]), LEVELS).reshape(3, 3, 4)
    floor = np.log(floor_feature_units().reshape(3, 4))
    assert lv[2, 0, 1] - floor[0, 1] > 8.0  # the wheelbase term: heave 3-8 Hz is up
    assert lv[2, 0, 1] - lv[1, 0, 1] > 4.0  # e^4 = 55 times the last 0.5 s


def test_a_closed_gate_says_exactly_the_floor():
    net = _net(level_gate_bias=-60.0)
    x, speed, levels = _inputs()
    with torch.no_grad():
        out_log, g = net(x, speed, levels, log_space=True)
        served = net(x, speed, levels)
    assert float(g.max()) < 1e-20
    torch.testing.assert_close(out_log, net.log_floor.expand_as(out_log))
    assert float(served.abs().max()) == 0.0  # log(1 + 0): nothing coming


def test_the_served_output_is_the_log_output_in_log1p():
    net = _net()
    x, speed, levels = _inputs()
    with torch.no_grad():
        out_log, _ = net(x, speed, levels, log_space=True)
        served = net(x, speed, levels)
        gated, gate = net.gated(x, speed, levels)
        g, y = net.parts(x, speed, levels)
    want = torch.log1p(torch.clamp(torch.exp(out_log) - net.floor, min=0.0))
    torch.testing.assert_close(served, want, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(gated, served)
    torch.testing.assert_close(g * y, served)
    assert gate.shape == (3, 1)


def test_the_level_network_keeps_no_constant_in_its_weights():
    assert not any(k in _net().state_dict() for k in ("floor", "log_floor", "level_offset"))


def test_the_level_model_exports_and_onnx_runtime_agrees(tmp_path):
    pytest.importorskip("onnxruntime")
    import onnxruntime as ort

    from hil.model.export import export_onnx

    net = _net()
    path = export_onnx(net, tmp_path / "m.onnx", 60, 32)
    x, speed, levels = _inputs(4)
    with torch.no_grad():
        want, gate = net.gated(x, speed, levels)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    y, g = sess.run(["band_energy", "gate"], {"maps": x.numpy(), "speed_mps": speed.numpy(),
                                               "energy": levels.numpy()})
    np.testing.assert_allclose(y, want.numpy(), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(g, gate.numpy(), rtol=1e-5, atol=1e-6)


def test_a_level_network_refuses_a_level_count_it_cannot_split_by_channel():
    with pytest.raises(ValueError, match="multiple of 12"):
        PIGCNN(NetworkConfig(level_features=30))


def test_the_daemons_incremental_levels_equal_the_offline_ones():
    """Pushed in random chunks (one longer than the level ring), at a varying speed, the
    incremental levels match :func:`level_features` of the offline map to 1e-5."""
    from hil.model.features import input_modes
    from hil.model.incremental import IncrementalFeatures
    from hil.units import GRAVITY_MPS2

    n = 5000
    rng = np.random.default_rng(3)
    t = np.arange(n) / 500.0
    accel = np.column_stack([0.3 * rng.normal(size=n), 0.3 * rng.normal(size=n),
                             GRAVITY_MPS2 + 0.8 * np.sin(2 * np.pi * 4 * t)
                             + 0.05 * rng.normal(size=n)])
    accel[2500:2600, 2] += 15.0 * np.hanning(100)
    rate = 0.01 * rng.normal(size=(n, 3))
    rate[3000:3800] = 0.0  # a dead-quiet stretch: levels near the floor
    speed = 4.0 + 20.0 * t / t[-1]
    csum = band_power_cumsum(power_map(input_modes(accel, rate, LEVELS), LEVELS), LEVELS)
    inc = IncrementalFeatures(LEVELS)
    i, checked = 0, 0
    while i < n:
        k = 1500 if i == 0 else int(rng.integers(1, 23))
        inc.push(accel[i:i + k], rate[i:i + k])
        i = min(i + k, n)
        if inc.ready:
            _, got = inc.maps(float(speed[i - 1]))
            want = level_features(csum, np.array([i - 1]), speed[i - 1:i], LEVELS)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
            checked += 1
    assert checked > 200


def test_fixed_level_noise_keeps_a_smoothed_road_at_the_sensor_floor(small_dataset_path):
    """Scaled by g = 0.01 the road's levels would fall 40 dB below the noise; with the
    noise put back they stay near the sensor floor, as a smooth road's would."""
    from hil.dataset.store import Dataset
    from hil.model.data import FeatureStore

    config = FeatureConfig(level_inputs=True)
    dataset = Dataset.open(small_dataset_path)
    store = FeatureStore(dataset, config, cache_dtype="float32", noise_seed=0)
    rows = dataset.train_index[dataset.train_index - dataset.run_offsets[
        dataset.run_of(dataset.train_index)] >= config.history_samples][:64]
    gain = np.full(len(rows), 0.01)
    plain = store.batch(rows, gain=gain)
    noisy = store.batch(rows, gain=gain, noise_rng=np.random.default_rng(0))
    floor = np.log(floor_feature_units())
    # Heave and pitch, 0.5 s level: the noise window reads within a factor 3 of the floor.
    lv = noisy.energy[:, 12:20] - floor[:8]
    assert np.all(np.abs(np.median(lv, axis=0)) < np.log(3.0))
    assert np.all(plain.energy[:, 12:20] < noisy.energy[:, 12:20])
    assert store.log_power.dtype == np.float32
    # The targets are the road's, scaled: noise is not energy to predict.
    np.testing.assert_allclose(plain.target_log, noisy.target_log)


def test_a_level_model_trains_and_its_card_round_trips_through_export(small_dataset_path,
                                                                      tmp_path):
    """Trained, exported and served: the card's features and network come back as they
    were, ONNX Runtime and PyTorch agree on the level inputs, and the config file form
    (lists for tuples) loads."""
    pytest.importorskip("onnxruntime")
    import json

    from hil.model.export import export_onnx
    from hil.model.runner import ModelRunner
    from hil.model.train import OptimConfig, TrainConfig, load_train_config, train

    config = TrainConfig(dataset=str(small_dataset_path), out=str(tmp_path / "run"), seed=3,
                         train_samples_per_epoch=128, val_samples=128, augment_share=0.5,
                         augment_noise=True, cache_dtype="float32", features=LEVELS,
                         network=NetworkConfig(level_features=LEVELS.level_count),
                         optim=OptimConfig(epochs=1, batch_size=32))
    result = train(config)
    assert np.isfinite(result["best_val_loss"])
    out = tmp_path / "run"
    card = json.loads((out / "model.json").read_text())
    assert FeatureConfig.from_dict(card["features"]) == LEVELS
    assert NetworkConfig.from_dict(card["network"]).level_features == 36
    torch_runner = ModelRunner(out / "model.json", backend="torch")
    onnx = export_onnx(torch_runner._model, out / "model.onnx", 60, 32)
    import hashlib

    card["onnx"] = {"file": onnx.name, "sha256": hashlib.sha256(onnx.read_bytes()).hexdigest()}
    (out / "model.json").write_text(json.dumps(card))
    ort_runner = ModelRunner(out / "model.json")
    x, speed, levels = _inputs(2)
    a, ga = ort_runner.predict_with_gate(x.numpy(), speed.numpy(), levels.numpy())
    b, gb = torch_runner.predict_with_gate(x.numpy(), speed.numpy(), levels.numpy())
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(ga, gb, rtol=1e-5, atol=1e-6)
    # What feeds a card a smoke input sizes its levels from the card: the API's swap check
    # (against a running level model) and hil bench inference.
    from hil.harness.bench import bench_inference
    from service.model_swap import validate_candidate

    assert ort_runner.energy_width == 36
    _, smoke_p99_s = validate_candidate(out / "model.json", ort_runner)
    assert 0 < smoke_p99_s < 1.0
    timed = bench_inference(calls=5, card=str(out / "model.json"))
    assert 0 < timed["hot_p50_s"] < 1.0 and timed["card"].endswith("model.json")
    toml = tmp_path / "level.toml"
    toml.write_text("[features]\nlevel_inputs = true\nlevel_windows_s = [0.14, 0.5]\n"
                    "wheelbase_m = 5.0\n[network]\nlevel_features = 36\n")
    assert load_train_config(toml).features == LEVELS


def test_a_network_whose_level_count_differs_from_the_features_is_refused():
    from hil.model.train import TrainConfig

    with pytest.raises(ValueError, match="level_features"):
        TrainConfig(features=LEVELS, network=NetworkConfig(level_features=24))
