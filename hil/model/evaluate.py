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

A drive is scored in blocks of samples (:data:`BLOCK_SAMPLES`): the truth's CWT, the causal
power map, the model inputs and the baselines of one block at a time, each from a piece of
the drive wide enough for every transform's reach, so that only the per-row results grow
with the drive (the whole-drive maps of a PVS-9-length drive are gigabytes). A model card
with an ONNX graph runs in ONNX Runtime in batches (:func:`models_from_cards`), about four
times PyTorch eager's throughput here; :func:`evaluate_rows_reference` is the whole-drive
computation the blocks are tested against.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np

from hil.drive import DriveEvent, DriveRecord
from hil.fanout import Task, files_fingerprint
from hil.model.correlation import pearson_per_channel
from hil.model.features import (
    FeatureConfig,
    band_power_cumsum,
    band_sums,
    input_modes,
    longest_kernel,
    model_inputs,
    power_map,
    raw_history_samples,
    raw_windows,
    smoothed_modes,
    to_model_space,
)
from hil.model.network_config import NetworkConfig
from hil.model.runner import ModelRunner
from hil.spectral.cwt import CwtConfig, signal_band_power
from hil.spectral.targets import (
    TargetEnergy,
    current_band_power,
    future_band_energy,
    window_samples,
    window_sums,
    window_validity,
)

if TYPE_CHECKING:
    from torch import nn

    from hil.model.ceiling import CeilingConfig
    from hil.model.ridge import RidgeBaseline
    from hil.sim.scenario import Scenario

#: A network offline: a PyTorch module (a checkpoint) or a card's ONNX graph in ONNX Runtime
#: (:class:`ModelRunner`). Without torch imported, the ONNX path costs 200 MB less memory.
Network: TypeAlias = "nn.Module | ModelRunner"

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
#: The truth's future window (:func:`hil.spectral.targets.future_band_energy`'s default).
TARGET_HORIZON_S = 0.5
#: Samples scored at once (30 s at 500 Hz): with the CWT's reach on both sides (16 s at the
#: lowest scale), a block's transforms hold about 40 MB whatever the drive's length.
BLOCK_SAMPLES = 15_000
#: Maps per ONNX Runtime call. Its memory arena keeps the biggest call's activations: 25 MB
#: at 32 maps, 97 MB at 128 (measured, RSS), for 25 % more throughput on this loaded
#: 2-core machine (1,576 against 2,104 maps/s); a 1,024-map PyTorch batch took 550 MB.
RUNNER_BATCH = 32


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


def predict(model: Network, inputs: DriveInputs, rows: np.ndarray,
            batch_size: int = 1024) -> np.ndarray:
    """The model's (R, 12) model-space predictions at ``rows`` of a drive (any network of
    :func:`hil.model.checkpoint.build_network`: CWT maps or raw windows, by its config;
    a :class:`ModelRunner` in batches of at most :data:`RUNNER_BATCH`)."""
    runner = isinstance(model, ModelRunner)
    net = _net_config(model)
    raw = net.input_kind == "raw"
    smoothed = smoothed_modes(inputs.modes, net.raw_step) if raw else None
    csum = None if raw or not inputs.features.level_inputs else band_power_cumsum(
        inputs.power, inputs.features)
    if runner:
        run = model.predict
        batch_size = min(batch_size, RUNNER_BATCH)
    else:
        run = _torch_predict(model)
    out = []
    for i in range(0, len(rows), batch_size):
        r = rows[i:i + batch_size]
        if smoothed is not None:
            x = raw_windows(smoothed, r, net.raw_samples, net.raw_step)
            energy = np.zeros((len(r), 3), np.float32)  # raw networks have no gate
        else:
            x, energy = model_inputs(inputs.power, r, inputs.speed_mps[r], inputs.features,
                                     csum)
        out.append(run(x, inputs.speed_mps[r], energy))
    return np.concatenate(out) if out else np.zeros((0, 12), np.float32)


def _torch_predict(model: nn.Module) -> Callable[[np.ndarray, np.ndarray, np.ndarray],
                                                 np.ndarray]:
    import torch

    model.eval()

    def run(x: np.ndarray, speed: np.ndarray, energy: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model(torch.from_numpy(x), torch.from_numpy(speed),
                         torch.from_numpy(energy)).numpy()
    return run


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


def evaluate_drive(record: DriveRecord, models: dict[str, tuple[Network, FeatureConfig]],
                   stride: int = 5, ridge: RidgeBaseline | None = None,
                   ceiling: tuple[Scenario, CeilingConfig] | None = None,
                   paper: PaperProtocol | None = None,
                   progress: Callable[[int], None] | None = None) -> DrivePredictions:
    """Every predictor at every ``stride``-th sample whose target is valid and whose
    predictors have their history (and buffer), scored in blocks (:func:`evaluate_rows`);
    ``ceiling``: the scenario the record was simulated from (with ``keep_state=True``) and
    how to compute its causal ceiling; ``paper``: also the non-causal predictors of the
    seed's protocol."""
    first = max(f.history_samples for _, f in models.values()) if models else 0
    if ceiling is not None:
        first = max(first, ceiling[1].samples(ceiling[1].past_s))
    # A buffered map needs its buffer inside the record (the target's horizon already
    # asks for 0.5 s after t; a longer buffer asks for more).
    ahead = max([f.future_samples for _, f in models.values()]
                + ([round(paper.right_buffer_s * record.sample_rate_hz)] if paper else [0]))
    valid = target_validity(record)
    valid[:first] = False
    if ahead:
        valid[len(valid) - ahead:] = False
    result = evaluate_rows(record, models, np.nonzero(valid)[0][::stride], ridge=ridge,
                           paper=paper, progress=progress)
    if ceiling is not None:
        from hil.model.ceiling import ceiling_energy, ceiling_rows
        from hil.sim.run import prepare

        scenario, config = ceiling
        at = ceiling_rows(result.rows, stride, config)
        result.ceiling_at = at
        result.ceiling_si = ceiling_energy(prepare(scenario), record.extras["state"],
                                           record.modes(), result.rows[at], config)
    return result


def target_validity(record: DriveRecord) -> np.ndarray:
    """(N,) bool: the samples whose future-energy target is valid (its window inside the
    record and outside the CWT's cone of influence), without computing it."""
    fs = record.sample_rate_hz
    return window_validity(record.n_samples, start=1, length=window_samples(
        TARGET_HORIZON_S, fs), config=CwtConfig(sample_rate_hz=fs))


@dataclass(frozen=True)
class _Baselines:
    """The real-time baseline and persistence on one power map, their names ending in
    ``suffix``."""

    features: FeatureConfig
    suffix: str


#: One entry of a drive's predictor plan: the two baselines on a power map, or a named ridge.
_Planned: TypeAlias = "_Baselines | tuple[str, RidgeBaseline]"


def _predictor_plan(record: DriveRecord, models: Mapping[str, tuple[Network, FeatureConfig]],
                    ridge: RidgeBaseline | None, paper: PaperProtocol | None
                    ) -> list[_Planned]:
    """The baselines and ridges a drive is scored with, in the order they are reported:
    the causal ones, then the paper's. The baselines look at the same causal power map the
    model does (the first model's feature config, less any buffer), so none of them sees
    the future; the paper's add the buffer. A ridge needs the drive's wheelbase."""
    first = next(iter(models.values()))[1] if models else FeatureConfig()
    features = first.causal_twin()
    marked = f" [{NON_CAUSAL}]"
    has_wheelbase = "vehicle" in record.meta
    from hil.model.ridge import RIDGE

    plan: list[_Planned] = [_Baselines(features, "")]
    if has_wheelbase and ridge is not None:
        plan.append((RIDGE, ridge))
    if paper is not None:
        plan.append(_Baselines(features.with_buffer(paper.right_buffer_s), marked))
        paper_ridge = ridge_from_file(paper.ridge_path)
        if has_wheelbase and paper_ridge is not None:
            plan.append((RIDGE + marked, paper_ridge))
    return plan


def _plan_names(item: _Planned, windows: Mapping[str, int]) -> list[str]:
    return ([w + item.suffix for w in windows] if isinstance(item, _Baselines)
            else [item[0]])


def _baseline_windows(fs: float) -> dict[str, int]:
    return {name: round(w * fs) for name, w in (("real-time baseline", REALTIME_WINDOW_S),
                                                ("persistence", PERSISTENCE_WINDOW_S))}


def evaluate_rows(record: DriveRecord, models: Mapping[str, tuple[Network, FeatureConfig]],
                  rows: np.ndarray, *, ridge: RidgeBaseline | None = None,
                  paper: PaperProtocol | None = None, block_samples: int = BLOCK_SAMPLES,
                  progress: Callable[[int], None] | None = None) -> DrivePredictions:
    """The target, the realised energy, every model and the baselines at ``rows`` (sample
    indices of the record; the ridge where given and the drive says its wheelbase;
    ``paper``: the non-causal baselines and ridge too, each named :func:`non_causal_name`),
    a block of :data:`BLOCK_SAMPLES` at a time: each block's transforms run on a piece of
    the drive that reaches as far as they read (back for history and the ridge's wheelbase
    term, ahead for a buffer), so the values are the whole drive's
    (:func:`evaluate_rows_reference`) to float rounding, and the memory is one block's.
    ``progress`` is told the rows each block scored."""
    fs = record.sample_rate_hz
    n = record.n_samples
    rows = np.asarray(rows, dtype=np.int64)
    if rows.size and (rows.min() < 0 or rows.max() >= n):
        raise ValueError(f"rows must lie in 0..{n - 1}, got {rows.min()}..{rows.max()}")
    if block_samples < 1:
        raise ValueError(f"block_samples must be at least 1, got {block_samples}")
    cwt = CwtConfig(sample_rate_hz=fs)
    horizon = window_samples(TARGET_HORIZON_S, fs)
    truth = record.modes()
    if not np.isfinite(truth).all():
        raise ValueError("modes contain NaN or inf")
    truth -= truth.mean(axis=1, keepdims=True)  # as modes_band_power, over the whole record
    reach = cwt.reach_samples()

    plan = _predictor_plan(record, models, ridge, paper)
    baselines = [item for item in plan if isinstance(item, _Baselines)]
    ridges = [item for item in plan if not isinstance(item, _Baselines)]
    configs = list(dict.fromkeys([f for _, f in models.values()]
                                 + [b.features for b in baselines]
                                 + [r.features for _, r in ridges]))
    modes = {f: input_modes(record.imu_accel_mps2, record.imu_rate_radps, f) for f in configs}
    speed = record.wheel_speed_mps.mean(axis=1).astype(np.float32)
    windows = _baseline_windows(fs)
    raw_nets = [n for n in (_net_config(m) for m, _ in models.values())
                if n.input_kind == "raw"]
    back = max([f.history_samples for f in configs]
               + [max(windows.values()) + longest_kernel(b.features) for b in baselines]
               + [raw_history_samples(n.raw_samples, n.raw_step) + n.raw_step
                  for n in raw_nets]) + 1
    ahead = max(f.future_samples for f in configs)
    wheelbase_m = 0.0
    if ridges:
        from hil.model.ridge import RECENT_WINDOWS_S, ridge_lag_samples, wheelbase_of

        wheelbase_m = wheelbase_of(record)
        ridge_past = round(max(RECENT_WINDOWS_S) * fs) + max(
            r.features.history_samples for _, r in ridges) + 1

    names = [*models, *(name for item in plan for name in _plan_names(item, windows))]
    out = {name: np.zeros((len(rows), 12), np.float32) for name in names}
    target = np.zeros((len(rows), 12))
    realised = np.zeros((len(rows), 12))
    order = np.argsort(rows, kind="stable")
    starts = np.searchsorted(rows[order], np.arange(0, n + block_samples, block_samples))
    for k in range(len(starts) - 1):
        at = order[starts[k]:starts[k + 1]]
        if not at.size:
            continue
        r = rows[at]
        a, b = k * block_samples, min(n, (k + 1) * block_samples)
        # The truth: its CWT (centred, non-causal) over the block and the future window.
        lo, hi = max(0, a - reach), min(n, b + horizon + reach)
        # Eight scales a call: PyWavelets holds a call's coefficients, (8, 3, L) complex128,
        # 18 MB for a block here (16: 35 MB); and each call samples the wavelet again, 22 ms
        # (4 a call cost 0.33 s a block in that, measured).
        power = signal_band_power(truth[:, lo:hi], cwt, scales_per_chunk=8)  # (3, 4, L)
        first = r + 1
        inside = first + horizon <= n
        energy = np.full((3, 4, len(r)), np.nan)
        sums = window_sums(power, horizon)
        energy[..., inside] = sums[..., first[inside] - lo] / horizon
        target[at] = to_model_space(np.moveaxis(energy, -1, 0).astype(np.float32)
                                    ).reshape(len(r), 12)
        realised[at] = to_model_space(np.moveaxis(power[..., r - lo], -1, 0).astype(
            np.float32)).reshape(len(r), 12)
        del power, sums
        # The predictors: the power maps of the block, the history before it (as far back
        # as the slowest row's wheelbase term reads) and any buffer after it.
        need = back
        if ridges:
            need = max(need, int(ridge_lag_samples(speed[r], wheelbase_m, fs).max())
                       + ridge_past)
        s0, e = max(0, a - need), min(n, b + ahead)
        inputs = {f: DriveInputs(f, modes[f][:, s0:e], power_map(modes[f][:, s0:e], f),
                                 speed[s0:e]) for f in configs}
        for name, (model, features) in models.items():
            out[name][at] = predict(model, inputs[features], r - s0)
        for base in baselines:
            for name, window in windows.items():
                out[name + base.suffix][at] = _causal_energy_at(
                    inputs[base.features].power, r - s0, window, base.features
                ).reshape(len(r), 12)
        for name, fitted in ridges:
            ri = inputs[fitted.features]
            out[name][at] = fitted.predict_model_space(ri.power, ri.speed_mps, wheelbase_m,
                                                       r - s0)
        del inputs
        if progress is not None:
            progress(len(r))
    result = DrivePredictions(
        rows=rows, target=target, time_s=np.asarray(record.time_s)[rows], realised=realised,
        events=list(record.events),
        truth="body" if "truth_channels" in record.meta else "imu")
    result.predictions = {name: out[name] for name in names}
    return result


def _net_config(model: Network) -> NetworkConfig:
    return model.network if isinstance(model, ModelRunner) else model.config


def _causal_energy_at(power: np.ndarray, rows: np.ndarray, window: int,
                      config: FeatureConfig) -> np.ndarray:
    """:func:`causal_band_energy` at ``rows`` only, (R, 3, 4): the mean band power of the
    past ``window`` columns up to each row (fewer at the map's start), model space."""
    band_power = band_sums(power.astype(np.float64), config)  # (N, C, 4)
    csum = np.concatenate([np.zeros((1, *band_power.shape[1:])), np.cumsum(band_power, 0)])
    end = rows + 1
    lo = np.maximum(end - window, 0)
    mean = (csum[end] - csum[lo]) / (end - lo)[:, None, None]
    return np.log1p(np.maximum(mean, 0.0)).astype(np.float32)


def evaluate_rows_reference(record: DriveRecord,
                            models: Mapping[str, tuple[Network, FeatureConfig]],
                            rows: np.ndarray, target: TargetEnergy | None = None,
                            ridge: RidgeBaseline | None = None,
                            paper: PaperProtocol | None = None) -> DrivePredictions:
    """:func:`evaluate_rows` from whole-drive maps (the truth's CWT and the power maps of
    every sample, (3, S, N) each): the plain computation the blocks are tested against.
    Its memory grows with the drive (gigabytes for PVS 9's 915 s): short drives only."""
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
        result.predictions[name] = predict(model, _inputs(record, inputs, features), rows)
    for item in _predictor_plan(record, models, ridge, paper):
        if isinstance(item, _Baselines):
            base = _inputs(record, inputs, item.features)
            for name, window in _baseline_windows(fs).items():
                energy = causal_band_energy(base.power, window, item.features)
                result.predictions[name + item.suffix] = energy[rows].reshape(len(rows), 12)
        else:
            from hil.model.ridge import wheelbase_of

            name, fitted = item
            ri = _inputs(record, inputs, fitted.features)
            result.predictions[name] = fitted.predict_model_space(
                ri.power, ri.speed_mps, wheelbase_of(record), rows)
    return result


def _inputs(record: DriveRecord, inputs: dict[FeatureConfig, DriveInputs],
            features: FeatureConfig) -> DriveInputs:
    if features not in inputs:
        inputs[features] = DriveInputs.of(record, features)
    return inputs[features]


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
    models: dict[str, tuple[Network, FeatureConfig]],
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
                       models: Mapping[str, tuple[Network, FeatureConfig]], stride: int,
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

_WORKER_MODELS: dict[tuple[ModelCards, str], tuple[dict[str, tuple[Network, FeatureConfig]],
                                       dict[str, dict[str, Any]]]] = {}


def models_from_cards(cards: ModelCards, backend: str = "onnxruntime"
                      ) -> tuple[dict[str, tuple[Network, FeatureConfig]],
                                 dict[str, dict[str, Any]]]:
    """label -> (network, feature config), and label -> card: loaded the first time these
    cards are asked for in this process, then kept (only the last set of cards). A card
    with an ONNX graph runs in ONNX Runtime on every core of this process (``backend``
    "torch": its PyTorch weights, as one without)."""
    key = (cards, backend)
    if key not in _WORKER_MODELS:
        from hil.model.card import read_card

        models: dict[str, tuple[Network, FeatureConfig]] = {}
        read: dict[str, dict[str, Any]] = {}
        for label, card_path in cards:
            card = read_card(card_path)
            # A NON-CAUSAL card (the paper's protocol) is scored in PyTorch: the runner
            # serves the bus and refuses it.
            if backend == "onnxruntime" and card.get("onnx") and card.get("causal", True):
                runner = ModelRunner(card_path, "onnxruntime", threads=_cores())
                models[label], read[label] = (runner, runner.features), runner.card
                continue
            from hil.model.checkpoint import load_model

            model, card = load_model(card_path)
            models[label] = (model, FeatureConfig.from_dict(card["features"]))
            read[label] = card
        _WORKER_MODELS.clear()
        _WORKER_MODELS[key] = (models, read)
    return _WORKER_MODELS[key]


def _cores() -> int:
    """The cores this process may run on (its affinity, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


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
