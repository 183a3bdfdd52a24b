"""The networks' configuration, apart from the networks so that reading a model card (the
daemon's runner) does not import PyTorch."""

from __future__ import annotations

from dataclasses import asdict, dataclass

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
    #: The level path (0: off, the seed's scalar gate on the maps' mean log powers): the
    #: ``energy`` input is this many band levels log(P + floor)
    #: (:attr:`hil.model.features.FeatureConfig.level_count`), joined to the regressor
    #: (with a linear skip to the outputs) and fed, with speed, to a per-band gate. The
    #: output is log(E + floor) = log(floor) + g·h, h >= 0 the regressed headroom above
    #: the floor: a closed band (g -> 0) says exactly the floor. ``forward`` returns it
    #: in the shared output space log(1 + E), like every other model.
    level_features: int = 0
    #: The per-band gate's initial output bias (sigmoid(2) = 0.88: starts open).
    level_gate_bias: float = 2.0
    #: Levels enter the network as (level - log floor) / this.
    level_scale: float = 5.0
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
        if self.level_features < 0 or (self.level_features and self.kind != "pigcnn"):
            raise ValueError("level_features is a PI-GCNN option, and >= 0")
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
