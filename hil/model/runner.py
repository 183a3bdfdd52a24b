"""Inference for the daemon: one model card, ONNX Runtime on the CPU by default, PyTorch
as the fallback backend. ``predict`` takes the model inputs of one or more instants and
returns the 12 band energies in the output space (``features.from_model_space`` turns
them into SI units).

ONNX Runtime is asked for ``threads`` intra-op threads and one inter-op thread, and
sequential execution: a control cycle runs one small graph, where more threads only
add wake-up jitter. The ONNX file's SHA-256 is checked against the card on load.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import InputFileError
from hil.model.card import checked_file, read_card, refuse_non_causal
from hil.model.features import FeatureConfig
from hil.model.network_config import NetworkConfig

BACKENDS = ("onnxruntime", "torch")


class ModelRunner:
    def __init__(self, card_path: str | Path, backend: str = "onnxruntime",
                 threads: int = 1) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r} (choose from {', '.join(BACKENDS)})")
        if threads < 1:
            raise ValueError(f"threads must be at least 1 (got {threads})")
        self.card_path = Path(card_path)
        self.backend = backend
        self.threads = threads
        # Every serving path (hil run, the API's upload and swap, shadow, bench) builds a
        # runner: the one place a non-causal card is refused, before any weights load.
        refuse_non_causal(read_card(self.card_path), self.card_path, "the model runner")
        if backend == "torch":
            from hil.model.checkpoint import load_model

            self._model, self.card = load_model(self.card_path)
            self._session = None
        else:
            self.card = read_card(self.card_path)
            self._session = self._onnx_session()
            self._inputs = [i.name for i in self._session.get_inputs()]
            self._outputs = [o.name for o in self._session.get_outputs()]
        self.features = FeatureConfig.from_dict(self.card["features"])
        self.network = NetworkConfig.from_dict(self.card["network"])
        self.input_kind = self.network.input_kind
        #: Width of the ``energy`` input: the band levels of the level path, else the
        #: seed gate's one mean log power per channel.
        self.energy_width = self.network.level_features or self.network.in_channels

    def _onnx_session(self) -> Any:
        import onnxruntime as ort

        onnx = self.card.get("onnx")
        if not onnx:
            raise InputFileError(f"{self.card_path}: the card names no ONNX file (run hil "
                                 "export, or use the torch backend)")
        path = checked_file(self.card_path, onnx["file"], onnx["sha256"])
        options = ort.SessionOptions()
        options.intra_op_num_threads = self.threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

    def input_shapes(self) -> dict[str, tuple[int | str, ...]]:
        """The ONNX graph's inputs and their shapes (a symbolic axis is its name)."""
        if self._session is None:
            return {}
        return {i.name: tuple(i.shape) for i in self._session.get_inputs()}

    def predict(self, x: np.ndarray, speed_mps: np.ndarray, energy: np.ndarray) -> np.ndarray:
        """(B, 12) float32 from x (B, 3, S, T) maps or (B, 3, L) raw windows, speed (B,)
        and the gate's input energy (B, 3)."""
        inputs = _as_inputs(x, speed_mps, energy)
        if self._session is None:
            import torch

            with torch.no_grad():
                return self._model(*map(torch.from_numpy, inputs)).numpy()
        return self._session.run(["band_energy"], self._feeds(inputs))[0]

    @property
    def has_gate(self) -> bool:
        """Whether :meth:`predict_with_gate` gives the physics gate (a PI-GCNN whose ONNX
        graph has a ``gate`` output, or any PI-GCNN on the torch backend)."""
        if self._session is None:
            return hasattr(self._model, "parts")
        return "gate" in self._outputs

    def predict_with_gate(self, x: np.ndarray, speed_mps: np.ndarray, energy: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict` and the gate g (B,) in [0, 1]."""
        inputs = _as_inputs(x, speed_mps, energy)
        if self._session is None:
            import torch

            with torch.no_grad():
                y, g = self._model.gated(*map(torch.from_numpy, inputs))
            return y.numpy(), g.numpy().reshape(-1)
        y, g = self._session.run(["band_energy", "gate"], self._feeds(inputs))
        return y, g.reshape(-1)

    def _feeds(self, inputs: tuple[np.ndarray, np.ndarray, np.ndarray]) -> dict[str, np.ndarray]:
        """The graph's declared inputs (a baseline's graph has no ``energy``)."""
        x, speed, energy = inputs
        feeds = {"maps": x, "raw": x, "speed_mps": speed, "energy": energy}
        return {n: feeds[n] for n in self._inputs}


def _as_inputs(x: np.ndarray, speed_mps: np.ndarray, energy: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contiguous float32 (x, speed (B,), energy)."""
    return (np.ascontiguousarray(x, dtype=np.float32),
            np.ascontiguousarray(np.reshape(speed_mps, (-1,)), dtype=np.float32),
            np.ascontiguousarray(energy, dtype=np.float32))
