"""The seed's learned baselines (section 3.2.1), on the same contract as the PI-GCNN:
the IMU's heave, pitch-rate and roll-rate channels in, the 12 band energies of the next
0.5 s out, vehicle speed joined before the regressor. They see the raw time-domain
window instead of the CWT map, and have no gate.

The raw window is normalised by a BatchNorm on the input (a learned, global scale per
channel), not by an instance z-score: the absolute level is what they must predict from.
"""

from __future__ import annotations

import torch
from torch import nn

from hil.model.network_config import N_OUTPUTS, NetworkConfig


def _regressor(features: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(features + 1, hidden),
        nn.ReLU(inplace=True),
        nn.Linear(hidden, N_OUTPUTS),
        nn.Softplus(),
    )


class CNN1D(nn.Module):
    """Five 1-D conv layers (conv, BatchNorm, ReLU; stride 2 after the first), global
    average pooling, speed, regressor."""

    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        self.config = config
        k = config.cnn1d_kernel
        widths = (config.in_channels, *config.cnn1d_widths)
        layers: list[nn.Module] = [nn.BatchNorm1d(config.in_channels)]
        for i in range(len(config.cnn1d_widths)):
            layers += [
                nn.Conv1d(widths[i], widths[i + 1], k, stride=1 if i == 0 else 2,
                          padding=k // 2, bias=False),
                nn.BatchNorm1d(widths[i + 1]),
                nn.ReLU(inplace=True),
            ]
        self.backbone = nn.Sequential(*layers)
        self.regressor = _regressor(widths[-1], config.regressor_hidden)

    def forward(self, raw: torch.Tensor, speed_mps: torch.Tensor,
                energy: torch.Tensor | None = None) -> torch.Tensor:
        features = self.backbone(raw).mean(dim=-1)
        speed = (speed_mps / self.config.speed_scale_mps).reshape(-1, 1)
        return self.regressor(torch.cat([features, speed], dim=1))


class BiLSTM(nn.Module):
    """One bidirectional LSTM layer over the window; the last forward and the last
    backward hidden states (each direction's summary of the whole window), speed,
    regressor."""

    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        self.config = config
        self.norm = nn.BatchNorm1d(config.in_channels)
        self.lstm = nn.LSTM(config.in_channels, config.lstm_hidden, batch_first=True,
                            bidirectional=True)
        self.regressor = _regressor(2 * config.lstm_hidden, config.regressor_hidden)

    def forward(self, raw: torch.Tensor, speed_mps: torch.Tensor,
                energy: torch.Tensor | None = None) -> torch.Tensor:
        _, (h, _) = self.lstm(self.norm(raw).transpose(1, 2))  # h: (2, B, H)
        features = torch.cat([h[0], h[1]], dim=1)
        speed = (speed_mps / self.config.speed_scale_mps).reshape(-1, 1)
        return self.regressor(torch.cat([features, speed], dim=1))
