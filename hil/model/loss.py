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
    #: Level path only (a network with ``level_features``): the data term in
    #: log(E + floor), the sparsity on the headroom above the floor, the physics term
    #: on energies (log(γ·E_in + floor)), and a gate term: binary cross-entropy of each
    #: band's gate against "the truth is above ``gate_open_floors`` × the floor", so
    #: the gate learns to close where nothing is coming.
    lambda_gate: float = 0.1
    gate_open_floors: float = 10.0
    #: Level path only: weight of a second Huber data term in log(1 + E), the space the
    #: models without the level path train in. log(E + floor) spends the loss on the
    #: quiet end (a few floors apart are whole log units); log(1 + E) on the loud
    #: rows' fluctuations. 0: the log(E + floor) term alone.
    lambda_log1p: float = 0.0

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


def level_loss(out_log: torch.Tensor, gate: torch.Tensor, target_log: torch.Tensor,
               input_energy: torch.Tensor, floor: torch.Tensor, config: LossConfig
               ) -> LossTerms:
    """The level path's loss. ``out_log``, ``target_log`` (B, 12) in log(E + floor),
    ``gate`` (B, 12), ``input_energy`` (B, 12) E_in in log(1 + E), ``floor`` (12,), all
    energies in feature units²."""
    log_floor = floor.log()
    data = F.huber_loss(out_log, target_log, delta=config.huber_delta)
    sparse = (out_log - log_floor).mean()
    e_in = torch.expm1(input_energy.clamp(min=0.0))
    phys = F.relu(torch.log(config.gamma * e_in + floor) - out_log).mean()
    is_open = (target_log > torch.log(floor * (1.0 + config.gate_open_floors))).float()
    gate_term = F.binary_cross_entropy(gate.clamp(1e-6, 1 - 1e-6), is_open)
    total = (data + config.lambda_sparse * sparse + config.lambda_phys * phys
             + config.lambda_gate * gate_term)
    if config.lambda_log1p:
        def log1p_energy(log_e_plus_floor: torch.Tensor) -> torch.Tensor:
            return torch.log1p((log_e_plus_floor.exp() - floor).clamp(min=0.0))

        total = total + config.lambda_log1p * F.huber_loss(
            log1p_energy(out_log), log1p_energy(target_log), delta=config.huber_delta)
    return LossTerms(total, data, sparse, phys)
