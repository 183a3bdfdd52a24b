"""Small hand-built ONNX graphs with the daemon's inputs, for model-swap tests: a valid
constant model, and the bad ones an upload must refuse. Each comes with its model card
(the bundled card with this graph's hash)."""

from __future__ import annotations

import copy
import hashlib
import json
import pickle
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from hil.model.bundled import default_model_card
from hil.model.card import read_card


def bundled_window_s() -> float:
    """The bundled model's input window (its warm-up after a start or a gap), seconds."""
    from hil.model.features import FeatureConfig

    return FeatureConfig.from_dict(read_card(default_model_card())["features"]).window_s


def bundled_energy_width() -> int:
    """Width of the bundled graph's ``energy`` input: its band levels where it has the level
    path, else the gate's three map energies."""
    network = read_card(default_model_card())["network"]
    return int(network.get("level_features") or network["in_channels"])


def constant_model(value: float = 1.0, *, n_columns: int = 32, n_scales: int = 60,
                   gate: float = 0.5, energy_width: int | None = None) -> bytes:
    """Inputs as the bundled graph's (maps, speed_mps, energy); band_energy = ``value`` in
    every channel (log(1+E) space), gate = ``gate``, whatever the input."""
    width = bundled_energy_width() if energy_width is None else energy_width
    maps = helper.make_tensor_value_info("maps", TensorProto.FLOAT,
                                         ["batch", 3, n_scales, n_columns])
    speed = helper.make_tensor_value_info("speed_mps", TensorProto.FLOAT, ["batch"])
    energy = helper.make_tensor_value_info("energy", TensorProto.FLOAT, ["batch", width])
    out = helper.make_tensor_value_info("band_energy", TensorProto.FLOAT, ["batch", 12])
    gate_out = helper.make_tensor_value_info("gate", TensorProto.FLOAT, ["batch"])
    inits = [
        numpy_helper.from_array(np.array([1], dtype=np.int64), "axis1"),
        numpy_helper.from_array(np.zeros((1,), np.float32), "zero"),
        numpy_helper.from_array(np.full((1, 12), value, np.float32), "level"),
        numpy_helper.from_array(np.array([gate], np.float32), "gate_level"),
    ]
    nodes = [
        helper.make_node("ReduceSum", ["energy", "axis1"], ["e_sum"], keepdims=1),  # (b, 1)
        helper.make_node("Mul", ["e_sum", "zero"], ["b_zero"]),
        helper.make_node("Add", ["b_zero", "level"], ["band_energy"]),  # (b, 12)
        helper.make_node("Mul", ["speed_mps", "zero"], ["s_zero"]),  # (b,)
        helper.make_node("Add", ["s_zero", "gate_level"], ["gate"]),
    ]
    graph = helper.make_graph(nodes, "constant", [maps, speed, energy], [out, gate_out], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model.SerializeToString()


def card_for(onnx_bytes: bytes, **feature_changes: object) -> bytes:
    card = copy.deepcopy(read_card(default_model_card()))
    card["onnx"] = {"file": "model.onnx", "opset": 17,
                    "sha256": hashlib.sha256(onnx_bytes).hexdigest()}
    card["features"].update(feature_changes)
    return json.dumps(card).encode()


class FileMaker:
    """Unpickling this runs ``open(path, "w")``: a pickle that executes code, for the test
    that none is ever unpickled."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (open, (self.path, "w"))


def pickle_payload(path: str) -> bytes:
    return pickle.dumps(FileMaker(path), protocol=2)


def non_causal_copy(folder: Path, right_buffer_s: float = 0.5) -> Path:
    """The bundled model (card, weights, graph) copied into ``folder``, its card saying
    what ``hil train`` writes for the paper's buffered features: the card's path."""
    import shutil

    src = default_model_card()
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("model.pt", "model.onnx"):
        shutil.copyfile(src.parent / name, folder / name)
    card = copy.deepcopy(read_card(src))
    card["features"]["right_buffer_s"] = right_buffer_s
    card["causal"] = False
    (folder / "model.json").write_text(json.dumps(card), encoding="utf-8")
    return folder / "model.json"
