"""Offline evaluation on simulated tracks: the model against the seed's baselines.

Each (track, speed, mass) condition is simulated, the model predicts every ``stride``-th
valid sample from the IMU channels alone, and the future-energy target comes from the
body truth (docs/energy.md). The baselines (the seed's real-time baseline: the past
0.14 s; persistence: the past 0.5 s) are computed from the same causal CWT as the model's
features, so no predictor sees past "now". Pearson R is computed per channel and condition in the
model's output space, log(1 + E), then averaged over the conditions (the seed's
cross-condition averaging, section 3.2).

The seed's own protocol (:class:`PaperProtocol`, ``hil eval --protocol paper``) adds the
same baselines and a ridge on the paper's buffer-and-crop features (a right-hand buffer:
each map reads data up to t + buffer), each named with :data:`NON_CAUSAL`; models whose
card has the buffer are scored on it. Those predictors see the future: they reproduce the
paper's figures, they are no bar for a causal model, and the causal ceiling does not
bound them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from hil.drive import DriveEvent, DriveRecord
from hil.fanout import Task, files_fingerprint
from hil.model.features import (
    FeatureConfig,
    band_sums,
    feature_maps,
    input_modes,
    power_map,
    raw_windows,
    smoothed_modes,
    to_model_space,
)
from hil.model.train import pearson_per_channel
from hil.spectral.targets import TargetEnergy, current_band_power, future_band_energy

if TYPE_CHECKING:
    from hil.model.ceiling import CeilingConfig
    from hil.model.ridge import RidgeBaseline
    from hil.sim.scenario import Scenario

#: The mark of every predictor that reads data after t (the paper's right-hand buffer).
NON_CAUSAL = "NON-CAUSAL"
#: The seed's right-hand buffer (section 2.2.2).
PAPER_BUFFER_S = 0.5


def non_causal_name(name: str) -> str:
    """A predictor's name with the :data:`NON_CAUSAL` mark (once)."""
    return name if NON_CAUSAL in name else f"{name} [{NON_CAUSAL}]"


@dataclass(frozen=True)
class PaperProtocol:
    """The seed's buffer-and-crop protocol, scored beside the causal one: the baselines on
    features with ``right_buffer_s``, and the non-causal ridge saved at ``ridge_path``
    (fitted on development roads only, like the causal one)."""

    right_buffer_s: float = PAPER_BUFFER_S
    ridge_path: str | None = None

    def __post_init__(self) -> None:
        if self.right_buffer_s <= 0:
            raise ValueError("the paper protocol needs a right-hand buffer > 0 s")


#: Window of the seed's real-time baseline (section 4.1) and of persistence.
REALTIME_WINDOW_S = 0.14
PERSISTENCE_WINDOW_S = 0.5


@dataclass
class DrivePredictions:
    rows: np.ndarray  # evaluated sample indices
    target: np.ndarray  # (R, 12) model space: the truth's energy over the next 0.5 s
    predictions: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (R, 12)
    #: Time of each row, and the truth's instantaneous band power there (model space):
    #: the "realised" energy whose peak the phase lead is measured against.
    time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    realised: np.ndarray = field(default_factory=lambda: np.zeros((0, 12), np.float32))
    events: list[DriveEvent] = field(default_factory=list)
    #: Body truth: simulated centre-of-mass motion, or the IMU itself for a PVS drive.
    truth: str = "body"
    #: The causal ceiling (hil.model.ceiling), where the drive is a simulated run: the
    #: positions within ``rows`` it was computed at, and its (len, 3, 4) SI energies.
    ceiling_at: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    ceiling_si: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 4)))


@dataclass(frozen=True)
class DriveInputs:
    """What every predictor of one feature config reads from a drive, computed once."""

    features: FeatureConfig
    modes: np.ndarray  # (3, N) feature units
    power: np.ndarray  # (3, S, N) causal power map
    speed_mps: np.ndarray  # (N,) float32, mean wheel speed

    @classmethod
    def of(cls, record: DriveRecord, features: FeatureConfig) -> DriveInputs:
        modes = input_modes(record.imu_accel_mps2, record.imu_rate_radps, features)
        return cls(features, modes, power_map(modes, features),
                   record.wheel_speed_mps.mean(axis=1).astype(np.float32))


def predict(model: nn.Module, inputs: DriveInputs, rows: np.ndarray,
            batch_size: int = 1024) -> np.ndarray:
    """The model's (R, 12) model-space predictions at ``rows`` of a drive (any network of
    :func:`hil.model.checkpoint.build_network`: CWT maps or raw windows, by its config)."""
    net = model.config
    raw = net.input_kind == "raw"
    smoothed = smoothed_modes(inputs.modes, net.raw_step) if raw else None
    out = []
    model.eval()
    with torch.no_grad():
        for i in range(0, len(rows), batch_size):
            r = rows[i:i + batch_size]
            if smoothed is not None:
                x = raw_windows(smoothed, r, net.raw_samples, net.raw_step)
                energy = np.zeros((len(r), 3), np.float32)  # raw networks have no gate
            else:
                x, energy = feature_maps(inputs.power, r, inputs.features)
            pred = model(torch.from_numpy(x), torch.from_numpy(inputs.speed_mps[r]),
                         torch.from_numpy(energy))
            out.append(pred.numpy())
    return np.concatenate(out) if out else np.zeros((0, 12), np.float32)


def causal_band_energy(power: np.ndarray, window: int, config: FeatureConfig
                       ) -> np.ndarray:
    """Mean band power over the past ``window`` samples ending at each sample, from the
    causal power map (C, S, N): (N, 3, 4) in the model's output space. Like the model, it
    sees no sample after t (the columns carry the features' look-ahead delay)."""
    band_power = band_sums(power.astype(np.float64), config)  # (N, C, 4)
    csum = np.concatenate([np.zeros((1, *band_power.shape[1:])), np.cumsum(band_power, 0)])
    idx = np.arange(1, band_power.shape[0] + 1)
    lo = np.maximum(idx - window, 0)
    mean = (csum[idx] - csum[lo]) / (idx - lo)[:, None, None]
    return np.log1p(np.maximum(mean, 0.0)).astype(np.float32)


def evaluate_drive(record: DriveRecord, models: dict[str, tuple[nn.Module, FeatureConfig]],
                   stride: int = 5, ridge: RidgeBaseline | None = None,
                   ceiling: tuple[Scenario, CeilingConfig] | None = None,
                   paper: PaperProtocol | None = None) -> DrivePredictions:
    """Every predictor on a drive; ``ceiling``: the scenario the record was simulated from
    (with ``keep_state=True``) and how to compute its causal ceiling; ``paper``: also the
    non-causal predictors of the seed's protocol."""
    target = future_band_energy(record.modes(), sample_rate_hz=record.sample_rate_hz)
    first = max(f.history_samples for _, f in models.values()) if models else 0
    if ceiling is not None:
        first = max(first, ceiling[1].samples(ceiling[1].past_s))
    # A buffered map needs its buffer inside the record (the target's horizon already
    # asks for 0.5 s after t; a longer buffer asks for more).
    ahead = max([f.future_samples for _, f in models.values()]
                + ([round(paper.right_buffer_s * record.sample_rate_hz)] if paper else [0]))
    valid = target.valid.copy()
    valid[:first] = False
    if ahead:
        valid[len(valid) - ahead:] = False
    result = evaluate_rows(record, models, np.nonzero(valid)[0][::stride], target, ridge,
                           paper)
    if ceiling is not None:
        from hil.model.ceiling import ceiling_energy, ceiling_rows
        from hil.sim.run import prepare

        scenario, config = ceiling
        at = ceiling_rows(result.rows, stride, config)
        result.ceiling_at = at
        result.ceiling_si = ceiling_energy(prepare(scenario), record.extras["state"],
                                           record.modes(), result.rows[at], config)
    return result


def evaluate_rows(record: DriveRecord, models: Mapping[str, tuple[nn.Module, FeatureConfig]],
                  rows: np.ndarray, target: TargetEnergy | None = None,
                  ridge: RidgeBaseline | None = None, paper: PaperProtocol | None = None
                  ) -> DrivePredictions:
    """The target, the realised energy, every model and the baselines at ``rows``
    (``target``: the record's :func:`future_band_energy`, if already computed; the ridge
    where given and the drive says its wheelbase; ``paper``: the non-causal baselines and
    ridge too, each named :func:`non_causal_name`)."""
    fs = record.sample_rate_hz
    target = target or future_band_energy(record.modes(), sample_rate_hz=fs)
    realised = current_band_power(record.modes(), sample_rate_hz=fs)
    result = DrivePredictions(
        rows=rows,
        target=to_model_space(target.energy[rows]).reshape(len(rows), 12),
        time_s=np.asarray(record.time_s)[rows],
        realised=to_model_space(realised.energy[rows]).reshape(len(rows), 12),
        events=list(record.events),
        truth="body" if "truth_channels" in record.meta else "imu",
    )
    inputs: dict[FeatureConfig, DriveInputs] = {}  # one power map per feature config
    for name, (model, features) in models.items():
        if features not in inputs:
            inputs[features] = DriveInputs.of(record, features)
        result.predictions[name] = predict(model, inputs[features], rows)
    # The baselines look at the same causal power map the model does (the first model's
    # feature config, less any buffer), so none of them sees the future.
    first = next(iter(models.values()))[1] if models else FeatureConfig()
    features = first.causal_twin()
    _baselines(record, rows, result, inputs, features, "")
    if ridge is not None:
        _ridge(record, rows, result, inputs, ridge, "")
    if paper is not None:
        _baselines(record, rows, result, inputs, features.with_buffer(paper.right_buffer_s),
                   f" [{NON_CAUSAL}]")
        if paper.ridge_path is not None:
            _ridge(record, rows, result, inputs, ridge_from_file(paper.ridge_path),
                   f" [{NON_CAUSAL}]")
    return result


def _inputs(record: DriveRecord, inputs: dict[FeatureConfig, DriveInputs],
            features: FeatureConfig) -> DriveInputs:
    if features not in inputs:
        inputs[features] = DriveInputs.of(record, features)
    return inputs[features]


def _baselines(record: DriveRecord, rows: np.ndarray, result: DrivePredictions,
               inputs: dict[FeatureConfig, DriveInputs], features: FeatureConfig,
               suffix: str) -> None:
    """The real-time baseline and persistence on ``features``' power map."""
    base = _inputs(record, inputs, features)
    for name, window_s in (("real-time baseline", REALTIME_WINDOW_S),
                           ("persistence", PERSISTENCE_WINDOW_S)):
        energy = causal_band_energy(base.power, round(window_s * record.sample_rate_hz),
                                    features)
        result.predictions[name + suffix] = energy[rows].reshape(len(rows), 12)


def _ridge(record: DriveRecord, rows: np.ndarray, result: DrivePredictions,
           inputs: dict[FeatureConfig, DriveInputs], ridge: RidgeBaseline | None,
           suffix: str) -> None:
    """The ridge on its own features, where the drive says its wheelbase."""
    if ridge is None or "vehicle" not in record.meta:
        return
    from hil.model.ridge import RIDGE, wheelbase_of

    ri = _inputs(record, inputs, ridge.features)
    result.predictions[RIDGE + suffix] = ridge.predict_model_space(
        ri.power, ri.speed_mps, wheelbase_of(record), rows)


@dataclass
class Condition:
    track: str
    speed_kmh: float
    mass_kg: float


@dataclass
class ConditionResult:
    condition: Condition
    drive: DrivePredictions
    #: The track's road has no random profile: its obstacle-free stretches are flat.
    smooth_road: bool


def evaluate_conditions(
    conditions: Sequence[Condition],
    models: dict[str, tuple[nn.Module, FeatureConfig]],
    stride: int = 5,
    progress: Callable[[Condition], None] | None = None,
    duration_s: float | None = None,
    ridge: RidgeBaseline | None = None,
    ceiling: CeilingConfig | None = None,
    paper: PaperProtocol | None = None,
) -> list[ConditionResult]:
    """Simulate and predict every condition, one after another in this process;
    ``duration_s`` cuts each run short. (``hil eval`` fans them out instead:
    :func:`condition_task`.)"""
    out = []
    for cond in conditions:
        out.append(evaluate_condition(cond, condition_scenario(cond, duration_s), models,
                                      stride, ridge, ceiling, paper))
        if progress is not None:
            progress(cond)
    return out


def condition_scenario(cond: Condition, duration_s: float | None = None) -> Scenario:
    """The condition's track at its speed and mass (``duration_s``: cut short)."""
    from hil.sim.scenario import load_scenario

    return load_scenario(cond.track).with_overrides(
        speed_kmh=cond.speed_kmh, total_mass_kg=cond.mass_kg, duration_s=duration_s)


def evaluate_condition(cond: Condition, scenario: Scenario,
                       models: Mapping[str, tuple[nn.Module, FeatureConfig]], stride: int,
                       ridge: RidgeBaseline | None = None,
                       ceiling: CeilingConfig | None = None,
                       paper: PaperProtocol | None = None) -> ConditionResult:
    from hil.sim.run import simulate

    record = simulate(scenario, keep_state=ceiling is not None)
    drive = evaluate_drive(record, dict(models), stride=stride, ridge=ridge,
                           ceiling=None if ceiling is None else (scenario, ceiling),
                           paper=paper)
    return ConditionResult(cond, drive, smooth_road=scenario.road_class is None)


# ------------------------------------------------------------------ fanned out (hil eval)
#: The models a task scores, as (label, model card path) pairs: tasks carry these, never
#: the networks, and each process loads them once (:func:`models_from_cards`).
ModelCards = tuple[tuple[str, str], ...]

_WORKER_MODELS: dict[ModelCards, tuple[dict[str, tuple[nn.Module, FeatureConfig]],
                                       dict[str, dict[str, Any]]]] = {}


def models_from_cards(cards: ModelCards) -> tuple[dict[str, tuple[nn.Module, FeatureConfig]],
                                                  dict[str, dict[str, Any]]]:
    """label -> (network, feature config), and label -> card: loaded the first time these
    cards are asked for in this process, then kept (only the last set of cards)."""
    if cards not in _WORKER_MODELS:
        from hil.model.checkpoint import load_model

        models, read = {}, {}
        for label, card_path in cards:
            model, card = load_model(card_path)
            models[label] = (model, FeatureConfig.from_dict(card["features"]))
            read[label] = card
        _WORKER_MODELS.clear()
        _WORKER_MODELS[cards] = (models, read)
    return _WORKER_MODELS[cards]


def cards_identity(cards: ModelCards) -> tuple[tuple[str, str, str], ...]:
    """Each card's label, path and SHA-256 (the card holds its weights' SHA-256): what a
    task's identity says of its models, so that a retrained model is scored again."""
    import hashlib
    from pathlib import Path

    return tuple((label, path, hashlib.sha256(Path(path).read_bytes()).hexdigest())
                 for label, path in cards)


def ridge_from_file(path: str | None) -> RidgeBaseline | None:
    """The ridge baseline saved at ``path`` (None: none), read once per process."""
    if path is None:
        return None
    if path not in _WORKER_RIDGE:
        from hil.model.ridge import RidgeBaseline

        _WORKER_RIDGE.clear()
        _WORKER_RIDGE[path] = RidgeBaseline.load(path)
    return _WORKER_RIDGE[path]


_WORKER_RIDGE: dict[str, RidgeBaseline] = {}


def _file_identity(path: str | None) -> str | None:
    import hashlib
    from pathlib import Path

    return None if path is None else hashlib.sha256(Path(path).read_bytes()).hexdigest()


def score_condition(cond: Condition, scenario: Scenario, cards: ModelCards, stride: int,
                    ridge_path: str | None = None, ceiling: CeilingConfig | None = None,
                    paper: PaperProtocol | None = None) -> ConditionResult:
    """One condition, wherever it runs (a :mod:`hil.fanout` task)."""
    return evaluate_condition(cond, scenario, models_from_cards(cards)[0], stride,
                              ridge_from_file(ridge_path), ceiling, paper)


def score_pvs(folder: str, cards: ModelCards, stride: int, ridge_path: str | None = None,
              paper: PaperProtocol | None = None) -> DrivePredictions:
    """A PVS folder's drive, wherever it runs (a :mod:`hil.fanout` task)."""
    from hil.pvs.loader import load_pvs

    return evaluate_drive(load_pvs(folder), models_from_cards(cards)[0], stride=stride,
                          ridge=ridge_from_file(ridge_path), paper=paper)


def _paper_identity(paper: PaperProtocol | None) -> tuple | None:
    return None if paper is None else (paper, _file_identity(paper.ridge_path))


def condition_task(cond: Condition, cards: ModelCards, stride: int,
                   duration_s: float | None = None, ridge_path: str | None = None,
                   ceiling: CeilingConfig | None = None, paper: PaperProtocol | None = None
                   ) -> Task:
    scenario = condition_scenario(cond, duration_s)
    # A causal case keeps the identity it had before the paper protocol existed.
    extra = () if paper is None else (_paper_identity(paper),)
    return Task(f"{cond.track} {cond.speed_kmh:g} km/h {cond.mass_kg:g} kg", score_condition,
                (cond, scenario, cards, stride, ridge_path, ceiling, paper),
                identity=repr((cond, scenario, cards_identity(cards), stride,
                               _file_identity(ridge_path), ceiling, *extra)))


def pvs_task(folder: str, cards: ModelCards, stride: int, label: str | None = None,
             ridge_path: str | None = None, paper: PaperProtocol | None = None) -> Task:
    from pathlib import Path

    extra = () if paper is None else (_paper_identity(paper),)
    return Task(label or Path(folder).name, score_pvs,
                (str(folder), cards, stride, ridge_path, paper),
                identity=repr((str(folder), files_fingerprint(folder), cards_identity(cards),
                               stride, _file_identity(ridge_path), *extra)))


def pearson_by_condition(results: Sequence[ConditionResult]) -> dict[str, np.ndarray]:
    """Pearson R (conditions, 12) per predictor. A channel whose truth does not vary in a
    condition (roll on a bilateral track) is NaN there, not a correlation with noise."""
    per: dict[str, list[np.ndarray]] = {}
    for res in results:
        flat_truth = res.drive.target.std(axis=0) < 1e-6
        for name, pred in res.drive.predictions.items():
            r = pearson_per_channel(pred, res.drive.target)
            per.setdefault(name, []).append(np.where(flat_truth, np.nan, r))
    return {name: np.array(rs) for name, rs in per.items()}
