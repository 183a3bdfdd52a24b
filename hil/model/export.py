"""ONNX export (dynamic batch) of a trained PI-GCNN, checked against ONNX Runtime."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from hil.model.network import PIGCNN

INPUT_NAMES = ("maps", "speed_mps", "energy")
OUTPUT_NAME = "band_energy"


def example_inputs(model: PIGCNN, n_scales: int, n_columns: int, batch: int = 2,
                   seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    c = model.config.in_channels
    return (torch.randn(batch, c, n_scales, n_columns, generator=g),
            torch.rand(batch, generator=g) * 33.0,
            torch.rand(batch, c, generator=g))


def export_onnx(model: PIGCNN, path: str | Path, n_scales: int, n_columns: int) -> Path:
    path = Path(path)
    model.eval()
    torch.onnx.export(
        model,
        example_inputs(model, n_scales, n_columns),
        str(path),
        input_names=list(INPUT_NAMES),
        output_names=[OUTPUT_NAME],
        dynamic_axes={name: {0: "batch"} for name in (*INPUT_NAMES, OUTPUT_NAME)},
        opset_version=17,
        dynamo=False,
    )
    return path


def onnx_matches_torch(model: PIGCNN, path: str | Path, n_scales: int, n_columns: int,
                       batch: int = 16, seed: int = 1) -> float:
    """Largest absolute difference between ONNX Runtime and PyTorch on random inputs."""
    import onnxruntime as ort

    inputs = example_inputs(model, n_scales, n_columns, batch=batch, seed=seed)
    with torch.no_grad():
        expected = model(*inputs).numpy()
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run([OUTPUT_NAME], {n: t.numpy() for n, t in zip(INPUT_NAMES, inputs,
                                                                     strict=True)})[0]
    return float(np.max(np.abs(got - expected)))
