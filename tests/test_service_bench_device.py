"""The suite's accelerator section (hil/harness/bench_device.py). No GPU here: it runs with the
CPU as its torch device, which checks its arithmetic and its accounting, not a GPU's speed."""

from __future__ import annotations

import pytest

from hil.harness.bench_device import bench_device
from hil.model.bundled import default_model_card
from hil.model.card import read_card
from hil.model.features import FeatureConfig


@pytest.fixture(scope="module")
def on_cpu() -> dict:
    return bench_device("cpu", calls=5, batch=4)


def test_the_device_cwt_is_the_daemons_operator_to_float32_precision(on_cpu):
    cfg = FeatureConfig.from_dict(read_card(default_model_card())["features"])
    cwt = on_cpu["cwt"]
    assert cwt["columns"] == cfg.n_columns
    assert cwt["max_rel_diff_vs_cpu"] < 1e-5  # float32 against float64, nothing worse
    assert 0 < cwt["per_window"]["p50_s"] <= cwt["per_window"]["p99_s"]


def test_the_device_model_gives_the_cpu_runners_prediction(on_cpu):
    inf = on_cpu["inference"]
    assert inf["max_rel_diff_vs_cpu"] < 1e-5
    assert 0 < inf["torch_eager"]["p50_s"] <= inf["torch_eager"]["p99_s"]
    assert inf["batch"] == 4 and inf["batch_windows_per_s"]["torch_eager"] > 0
    # ONNX Runtime is timed on a device only through its CUDA provider: said, not faked.
    assert inf["onnxruntime"]["available"] is False
    assert "CPUExecutionProvider" in inf["onnxruntime"]["note"]
    assert on_cpu["name"].startswith("cpu (torch ")
