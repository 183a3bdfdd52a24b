"""The bundled default model: it loads, matches its ONNX export, and still predicts what
it predicted when it was exported, on a fixed freshly simulated run. A change to the
simulator, the features or the weights that moves its output fails here."""

from __future__ import annotations

import json

import numpy as np

from hil.model.bundled import default_model_card
from hil.model.checkpoint import load_model
from hil.model.export import onnx_matches_torch
from hil.model.reference import reference_predictions
from hil.model.train import pearson_per_channel


def test_bundled_model_loads_and_its_onnx_agrees() -> None:
    card_path = default_model_card()
    model, card = load_model(card_path)  # checks the weights' SHA-256
    assert 50_000 < card["parameters"] < 150_000
    onnx = card_path.parent / card["onnx"]["file"]
    diff = onnx_matches_torch(model, onnx, card["features"]["cwt"]["n_scales"],
                              card["features"]["n_columns"])
    assert diff < 1e-4


def test_bundled_model_reproduces_its_reference_run() -> None:
    card_path = default_model_card()
    stored = json.loads((card_path.parent / "reference.json").read_text())
    fresh = reference_predictions(card_path)
    assert fresh["rows"] == stored["rows"]
    np.testing.assert_allclose(fresh["target"], stored["target"], atol=1e-5)
    np.testing.assert_allclose(fresh["prediction"], stored["prediction"], atol=1e-4)
    # And it is a predictor, not noise: heave energy follows the truth on this run.
    r = pearson_per_channel(np.array(fresh["prediction"]), np.array(fresh["target"]))
    assert np.nanmean(r[:4]) > 0.5, r[:4]
