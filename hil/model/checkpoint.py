"""A network from its card: the weights load with ``weights_only=True``, so no code in the
file runs. The one way to turn ``model.json`` and ``model.pt`` back into a network (the
runner's PyTorch path, export, evaluation), without the training code."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from hil.errors import InputFileError
from hil.model.baselines import CNN1D, BiLSTM
from hil.model.card import checked_file, read_card
from hil.model.network import PIGCNN
from hil.model.network_config import NetworkConfig


def build_network(config: NetworkConfig) -> nn.Module:
    """The network ``config.kind`` names."""
    if config.kind == "pigcnn":
        return PIGCNN(config)
    return {"cnn1d": CNN1D, "bilstm": BiLSTM}[config.kind](config)


def load_model(card_path: str | Path, device: str = "cpu") -> tuple[nn.Module, dict[str, Any]]:
    """A model from its card; the weights load with ``weights_only=True`` (no code runs)."""
    card = read_card(card_path)
    try:
        network = NetworkConfig.from_dict(card["network"])
        weights = checked_file(card_path, card["weights"], card["weights_sha256"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputFileError(f"{card_path}: not a model card ({exc!r})") from None
    model = build_network(network)
    model.load_state_dict(torch.load(weights, map_location=device, weights_only=True))
    model.eval()
    return model, card
