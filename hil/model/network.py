"""The PI-GCNN (seed section 2.3): three conv blocks, global average pooling, the scaled
vehicle speed before the regressor, and a parallel physics gate that starts closed.

Every network here (the PI-GCNN and the learned baselines of :mod:`hil.model.baselines`)
has the same call, ``forward(x, speed_mps, energy) -> (B, 12)``; ``x`` is the CWT map
(B, 3, S, T) or, for ``input_kind == "raw"``, the time-domain window (B, 3, L).
"""

from __future__ import annotations

import torch
from torch import nn

from hil.model.network_config import INPUT_KINDS, N_OUTPUTS, NetworkConfig

__all__ = ["INPUT_KINDS", "N_OUTPUTS", "PIGCNN", "NetworkConfig", "input_shape", "parameter_count"]


def _block(c_in: int, c_out: int, pool: bool) -> nn.Sequential:
    layers: list[nn.Module] = [
        nn.Conv2d(c_in, c_out, kernel_size=3, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    ]
    if pool:
        layers.append(nn.MaxPool2d(2))
    return nn.Sequential(*layers)


class PIGCNN(nn.Module):
    """``forward(maps (B, 3, S, T), speed_mps (B,), energy (B, 3)) -> (B, 12)``.

    Outputs are non-negative band energies in the model space of
    :func:`hil.model.features.to_model_space`; ``forward`` returns ``g·y`` and
    :meth:`parts` returns the gate and the ungated regression separately.
    """

    def __init__(self, config: NetworkConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or NetworkConfig()
        widths = (config.in_channels, *config.widths)
        self.backbone = nn.Sequential(*[
            _block(widths[i], widths[i + 1], pool=i < len(config.widths) - 1)
            for i in range(len(config.widths))
        ])
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.regressor = nn.Sequential(
            nn.Linear(config.widths[-1] + 1 + (config.in_channels if config.energy_to_regressor
                                                else 0), config.regressor_hidden),
            nn.ReLU(inplace=True),
            nn.Linear(config.regressor_hidden, N_OUTPUTS),
            nn.Softplus(),
        )
        self.gate = nn.Sequential(
            nn.Linear(config.in_channels, config.gate_hidden),
            nn.ReLU(inplace=True),
            nn.Linear(config.gate_hidden, 1),
        )
        nn.init.constant_(self.gate[-1].bias, config.gate_bias)

    def parts(self, maps: torch.Tensor, speed_mps: torch.Tensor, energy: torch.Tensor
              ) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.pool(self.backbone(maps)).flatten(1)
        speed = (speed_mps / self.config.speed_scale_mps).reshape(-1, 1)
        joined = [features, speed]
        if self.config.energy_to_regressor:
            joined.append(energy)
        y = self.regressor(torch.cat(joined, dim=1))
        if not self.config.use_gate:
            return torch.ones_like(y[:, :1]), y
        g = torch.sigmoid(self.gate(energy))
        return g, y

    def forward(self, maps: torch.Tensor, speed_mps: torch.Tensor, energy: torch.Tensor
                ) -> torch.Tensor:
        g, y = self.parts(maps, speed_mps, energy)
        return g * y


def input_shape(config: NetworkConfig, n_scales: int, n_columns: int) -> tuple[int, ...]:
    """Shape of one input ``x`` (no batch axis)."""
    if config.input_kind == "raw":
        return (config.in_channels, config.raw_samples)
    return (config.in_channels, n_scales, n_columns)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
