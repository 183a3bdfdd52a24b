"""The sparse physics loss (seed section 2.4): Huber data term, L1 sparsity on the output,
and a one-sided spectral-consistency term that keeps the prediction above γ·E_in."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch.nn import functional as F


@dataclass(frozen=True)
class LossConfig:
    huber_delta: float = 1.0
    lambda_sparse: float = 0.05
    lambda_phys: float = 0.1
    gamma: float = 0.6

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class LossTerms:
    total: torch.Tensor
    data: torch.Tensor
    sparse: torch.Tensor
    phys: torch.Tensor


def pigcnn_loss(pred: torch.Tensor, target: torch.Tensor, input_energy: torch.Tensor,
                config: LossConfig) -> LossTerms:
    """All tensors (B, 12) in the model space. ``input_energy`` is E_in per channel."""
    data = F.huber_loss(pred, target, delta=config.huber_delta)
    sparse = pred.abs().mean()
    phys = F.relu(config.gamma * input_energy - pred).mean()
    total = data + config.lambda_sparse * sparse + config.lambda_phys * phys
    return LossTerms(total, data, sparse, phys)
