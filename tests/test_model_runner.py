"""The daemon's inference runner: ONNX Runtime and the PyTorch fallback give the same
energies as the evaluation path, on real feature maps of the bundled model."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from hil.errors import InputFileError
from hil.model.bundled import default_model_card
from hil.model.checkpoint import load_model
from hil.model.features import input_modes, model_inputs, power_map
from hil.model.incremental import IncrementalFeatures
from hil.model.runner import ModelRunner

pytestmark = pytest.mark.usefixtures("torch_one_thread")


@pytest.fixture(scope="module")
def drive():
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    return simulate(load_scenario("track_b").with_overrides(speed_kmh=60.0, duration_s=9.0))


def test_onnx_and_torch_agree_with_the_evaluation_path(drive) -> None:
    onnx, torch_runner = ModelRunner(default_model_card()), ModelRunner(
        default_model_card(), backend="torch")
    cfg = onnx.features
    power = power_map(input_modes(drive.imu_accel_mps2, drive.imu_rate_radps, cfg), cfg)
    rows = np.arange(cfg.history_samples, len(drive.time_s), 97)
    speed = drive.wheel_speed_mps[rows].mean(axis=1)
    maps, energy = model_inputs(power, rows, speed, cfg)
    a = onnx.predict(maps, speed, energy)
    b = torch_runner.predict(maps, speed, energy)
    assert a.shape == (len(rows), 12) and a.dtype == np.float32
    np.testing.assert_allclose(a, b, atol=1e-4)
    import torch

    model, _ = load_model(default_model_card())
    with torch.no_grad():
        want = model(torch.from_numpy(maps), torch.from_numpy(speed.astype(np.float32)),
                     torch.from_numpy(energy)).numpy()
    np.testing.assert_allclose(a, want, atol=1e-4)
    assert a[:, :4].max() > 1.0  # the bump at 100 m is in this run: heave energy is up


def test_the_incremental_features_feed_the_runner_like_the_offline_ones(drive) -> None:
    runner = ModelRunner(default_model_card())
    cfg = runner.features
    inc = IncrementalFeatures(cfg)
    n = 3000
    for i in range(0, n, 5):  # 10 ms cycles
        inc.push(drive.imu_accel_mps2[i:i + 5], drive.imu_rate_radps[i:i + 5])
    speed = np.array([drive.wheel_speed_mps[n - 1].mean()])
    maps_now, energy_now = inc.maps(float(speed[0]))
    live = runner.predict(maps_now, speed, energy_now)
    power = power_map(input_modes(drive.imu_accel_mps2[:n], drive.imu_rate_radps[:n], cfg), cfg)
    maps, energy = model_inputs(power, np.array([n - 1]), speed, cfg)
    np.testing.assert_allclose(live, runner.predict(maps, speed, energy), atol=1e-4)


def test_a_tampered_onnx_file_and_bad_options_are_refused(tmp_path) -> None:
    src = default_model_card().parent
    for name in ("model.json", "model.pt", "model.onnx"):
        shutil.copy(src / name, tmp_path / name)
    with (tmp_path / "model.onnx").open("ab") as fh:
        fh.write(b"\0")
    with pytest.raises(InputFileError, match="SHA-256"):
        ModelRunner(tmp_path / "model.json")
    with pytest.raises(ValueError, match="onnxruntime"):
        ModelRunner(default_model_card(), backend="tensorrt")
    with pytest.raises(ValueError, match="threads"):
        ModelRunner(default_model_card(), threads=0)
    with pytest.raises(InputFileError, match="no such"):
        ModelRunner(tmp_path / "missing.json")
