"""The PI-GCNN (seed section 2.3): three conv blocks, global average pooling, the scaled
vehicle speed before the regressor, and a parallel physics gate that starts closed.

Every network here (the PI-GCNN and the learned baselines of :mod:`hil.model.baselines`)
has the same call, ``forward(x, speed_mps, energy) -> (B, 12)``; ``x`` is the CWT map
(B, 3, S, T) or, for ``input_kind == "raw"``, the time-domain window (B, 3, L).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

N_OUTPUTS = 12  # 3 modes × 4 bands, mode-major (heave 0-3 Hz, heave 3-8 Hz, ...)


#: Network kinds and the input each consumes.
INPUT_KINDS = {"pigcnn": "cwt", "cnn1d": "raw", "bilstm": "raw"}


@dataclass(frozen=True)
class NetworkConfig:
    #: "pigcnn", or one of the learned baselines "cnn1d" and "bilstm".
    kind: str = "pigcnn"
    in_channels: int = 3
    widths: tuple[int, ...] = (32, 64, 96)
    regressor_hidden: int = 128
    gate_hidden: int = 16
    #: Initial bias of the gate's output unit: sigmoid(-4) = 0.018, the gate starts closed.
    gate_bias: float = -4.0
    use_gate: bool = True
    #: Not in the seed: also join the gate's input energy (the maps' levels, which the
    #: instance z-score removes) to the regressor's input.
    energy_to_regressor: bool = False
    #: Vehicle speed is divided by this before it joins the features.
    speed_scale_mps: float = 30.0
    #: Baselines only: the raw window is ``raw_samples`` points, one per ``raw_step``
    #: samples (each the mean of those samples), ending at "now": 160 x 4 = 1.28 s at 125 Hz.
    raw_samples: int = 160
    raw_step: int = 4
    cnn1d_widths: tuple[int, ...] = (32, 48, 64, 96, 96)
    cnn1d_kernel: int = 5
    lstm_hidden: int = 96

    def __post_init__(self) -> None:
        if self.kind not in INPUT_KINDS:
            raise ValueError(f"unknown network kind {self.kind!r} "
                             f"(choose from {', '.join(INPUT_KINDS)})")
        if self.raw_samples < 8 or self.raw_step < 1:
            raise ValueError("need raw_samples >= 8 and raw_step >= 1")

    @property
    def input_kind(self) -> str:
        return INPUT_KINDS[self.kind]

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> NetworkConfig:
        """The inverse of :meth:`as_dict` (a model card's ``network``; JSON lists back to
        tuples). Cards written before ``kind`` existed are PI-GCNNs."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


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

    def __init__(self, config: NetworkConfig = NetworkConfig()) -> None:
        super().__init__()
        self.config = config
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


def build_network(config: NetworkConfig) -> nn.Module:
    """The network ``config.kind`` names."""
    if config.kind == "pigcnn":
        return PIGCNN(config)
    from hil.model.baselines import CNN1D, BiLSTM

    return {"cnn1d": CNN1D, "bilstm": BiLSTM}[config.kind](config)


def input_shape(config: NetworkConfig, n_scales: int, n_columns: int) -> tuple[int, ...]:
    """Shape of one input ``x`` (no batch axis)."""
    if config.input_kind == "raw":
        return (config.in_channels, config.raw_samples)
    return (config.in_channels, n_scales, n_columns)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
