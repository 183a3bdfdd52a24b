"""ONNX export (dynamic batch) of a trained network, checked against ONNX Runtime.

The inputs are ``maps`` (B, 3, S, T) for the PI-GCNN or ``raw`` (B, 3, L) for the
learned baselines, then ``speed_mps`` (B,) and ``energy`` (B, 3)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from hil.model.network import input_shape

INPUT_NAMES = ("maps", "speed_mps", "energy")
OUTPUT_NAME = "band_energy"
#: The PI-GCNN's physics gate g (B, 1), a second output (PredStatus.GateLevel).
GATE_NAME = "gate"


class _WithGate(nn.Module):
    """The network's output and its gate, for a graph with both outputs."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, maps: torch.Tensor, speed_mps: torch.Tensor, energy: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        return self.model.gated(maps, speed_mps, energy)


def input_names(model: nn.Module) -> tuple[str, str, str]:
    first = "raw" if model.config.input_kind == "raw" else "maps"
    return (first, *INPUT_NAMES[1:])


def example_inputs(model: nn.Module, n_scales: int, n_columns: int, batch: int = 2,
                   seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    c = model.config.level_features or model.config.in_channels
    return (torch.randn(batch, *input_shape(model.config, n_scales, n_columns), generator=g),
            torch.rand(batch, generator=g) * 33.0,
            torch.rand(batch, c, generator=g))


def export_onnx(model: nn.Module, path: str | Path, n_scales: int, n_columns: int) -> Path:
    path = Path(path)
    model.eval()
    gated = hasattr(model, "parts")
    outputs = [OUTPUT_NAME, GATE_NAME] if gated else [OUTPUT_NAME]
    torch.onnx.export(
        _WithGate(model).eval() if gated else model,  # eval: export restores the mode
        example_inputs(model, n_scales, n_columns),
        str(path),
        input_names=list(input_names(model)),
        output_names=outputs,
        dynamic_axes={name: {0: "batch"} for name in (*input_names(model), *outputs)},
        opset_version=17,
        dynamo=False,
    )
    return path


def onnx_matches_torch(model: nn.Module, path: str | Path, n_scales: int, n_columns: int,
                       batch: int = 16, seed: int = 1) -> float:
    """Largest absolute difference between ONNX Runtime and PyTorch on random inputs."""
    import onnxruntime as ort

    inputs = example_inputs(model, n_scales, n_columns, batch=batch, seed=seed)
    with torch.no_grad():
        expected = model(*inputs).numpy()
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    # A network that ignores an input (the baselines have no gate, so no ``energy``) has
    # it pruned from the graph: feed the inputs the graph declares.
    feeds = dict(zip(input_names(model), (t.numpy() for t in inputs), strict=True))
    declared = [i.name for i in session.get_inputs()]
    got = session.run([OUTPUT_NAME], {n: feeds[n] for n in declared})[0]
    return float(np.max(np.abs(got - expected)))
