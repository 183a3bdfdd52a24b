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
        if config.level_features:
            self._build_level_path(config)

    def _build_level_path(self, config: NetworkConfig) -> None:
        """Regressor and gate of the level path (see ``NetworkConfig.level_features``)."""
        from hil.model.features import floor_feature_units

        n = config.level_features
        if n % 12:
            raise ValueError(f"level_features must be a multiple of 12 (got {n})")
        self.regressor = nn.Sequential(
            nn.Linear(config.widths[-1] + 1 + n, config.regressor_hidden),
            nn.ReLU(inplace=True),
            nn.Linear(config.regressor_hidden, N_OUTPUTS),
        )
        # The skip starts as persistence in log space: each output's headroom is that of
        # its own channel's level in the second window group (the past 0.5 s by default),
        # so training starts from a fair baseline and learns what to change.
        self.level_skip = nn.Linear(n, N_OUTPUTS)
        with torch.no_grad():
            self.level_skip.weight.zero_()
            self.level_skip.bias.zero_()
            group = 1 if n >= 24 else 0
            for c in range(N_OUTPUTS):
                self.level_skip.weight[c, 12 * group + c] = config.level_scale
        self.gate = nn.Sequential(
            nn.Linear(n + 1, config.gate_hidden),
            nn.ReLU(inplace=True),
            nn.Linear(config.gate_hidden, N_OUTPUTS),
        )
        nn.init.constant_(self.gate[-1].bias, config.level_gate_bias)
        eps = torch.tensor(floor_feature_units(), dtype=torch.float32)
        # Not in the state dict: a constant of the sensor, not a weight.
        self.register_buffer("floor", eps, persistent=False)
        self.register_buffer("log_floor", eps.log(), persistent=False)
        self.register_buffer("level_offset", eps.log().repeat(n // 12), persistent=False)

    def level_parts(self, maps: torch.Tensor, speed_mps: torch.Tensor, energy: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Level path: (per-band gate g (B, 12), headroom h (B, 12) >= 0 in log units);
        the output is log(E + floor) = log(floor) + g·h."""
        features = self.pool(self.backbone(maps)).flatten(1)
        speed = (speed_mps / self.config.speed_scale_mps).reshape(-1, 1)
        levels = (energy - self.level_offset) / self.config.level_scale
        u = self.regressor(torch.cat([features, speed, levels], dim=1)) + self.level_skip(levels)
        g = torch.sigmoid(self.gate(torch.cat([levels, speed], dim=1)))
        return g, nn.functional.softplus(u)

    def log_output(self, maps: torch.Tensor, speed_mps: torch.Tensor, energy: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """Level path: (log(E + floor) (B, 12), the per-band gate (B, 12))."""
        g, h = self.level_parts(maps, speed_mps, energy)
        return self.log_floor + g * h, g

    def gated(self, maps: torch.Tensor, speed_mps: torch.Tensor, energy: torch.Tensor
              ) -> tuple[torch.Tensor, torch.Tensor]:
        """(the output in log(1 + E) (B, 12), the gate (B, 1)); on the level path the gate
        is the mean of the per-band gates."""
        if not self.config.level_features:
            g, y = self.parts(maps, speed_mps, energy)
            return g * y, g
        g, h = self.level_parts(maps, speed_mps, energy)
        # E = floor·(exp(g·h) - 1) >= 0, so log(1 + E) needs no clamp.
        return torch.log1p(self.floor * (torch.exp(g * h) - 1.0)), g.mean(dim=1, keepdim=True)

    def parts(self, maps: torch.Tensor, speed_mps: torch.Tensor, energy: torch.Tensor
              ) -> tuple[torch.Tensor, torch.Tensor]:
        if self.config.level_features:  # g·y is still the output; g the mean band gate
            out, g = self.gated(maps, speed_mps, energy)
            return g, out / g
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

    def forward(self, maps: torch.Tensor, speed_mps: torch.Tensor, energy: torch.Tensor,
                log_space: bool = False) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """log(1 + E) (B, 12); ``log_space`` (level path, training): the
        :meth:`log_output` pair instead."""
        if log_space:
            return self.log_output(maps, speed_mps, energy)
        return self.gated(maps, speed_mps, energy)[0]


def input_shape(config: NetworkConfig, n_scales: int, n_columns: int) -> tuple[int, ...]:
    """Shape of one input ``x`` (no batch axis)."""
    if config.input_kind == "raw":
        return (config.in_channels, config.raw_samples)
    return (config.in_channels, n_scales, n_columns)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
