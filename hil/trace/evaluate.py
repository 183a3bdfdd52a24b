"""The evaluation of a recorded bench run: what the daemon predicted on the bus, scored
against the truth the recording itself carries, next to the offline models.

A recording (``hil record``) holds the sensor frames and the daemon's output. From it:

* :func:`decode_trace` decodes every frame through the contract's codec; a frame that does
  not decode (bad CRC, unknown id, error frame, ...) is counted by kind and left out.
* :func:`rebuild_drive` pairs ImuAccel and ImuRate into 500 Hz samples (same alive counter,
  stamps within 16 ms), places them on the 2 ms grid by alive counter (the time step only
  resolves counter wraps: a live bus delivers bursts), fills a missing sample linearly
  (longer runs too, but those are *gaps*: reported, and no row near one is scored), and
  interpolates the wheel speeds onto the IMU's sample times. As for a PVS drive,
  the truth is the IMU itself (heave = vertical specific force minus a centred moving mean).
* :func:`prediction_cycles` rebuilds the daemon's cycles: PredHeave, PredPitch, PredRoll and
  PredStatus with one alive counter, consecutive in time, at the status frame's time.
* :func:`evaluate_recording` scores each valid cycle at the newest IMU sample at or before
  its time: the recorded prediction ("daemon (recorded)"), the offline models and the
  baselines of :mod:`hil.model.evaluate` at the same rows, against the future 0.5 s band
  energy; and how closely the recording matches the offline run of the same model.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import numpy as np

from hil.canbus.bus_facts import (
    ACCEL_SIGNALS,
    BANDS,
    IMU_MESSAGES,
    INPUT_COUNTER_SIGNAL,
    MODEL_VERSION_SIGNAL,
    PRED_STATUS_MESSAGE,
    PRED_VALID_SIGNAL,
    PREDICTION_MESSAGES,
    RATE_SIGNALS,
    WHEEL_MESSAGE,
    WHEEL_SIGNALS,
    Reason,
    band_signal,
)
from hil.canbus.codec import Codec, Decoded, Rejected
from hil.canbus.contract import load_contract
from hil.canbus.e2e import COUNTER_MODULO
from hil.drive import DriveRecord
from hil.fanout import Task, files_fingerprint
from hil.trace.formats import TraceError, load_trace
from hil.units import DEG_PER_RAD

if TYPE_CHECKING:
    from torch import nn

    from hil.model.evaluate import DrivePredictions, ModelCards
    from hil.model.features import FeatureConfig
    from hil.spectral.targets import TargetEnergy

#: An ImuAccel and an ImuRate frame of one alive counter are one sample when their stamps
#: are this close: half the counter's wrap (16 ms), as a live bus delivers them with jitter.
PAIR_TOLERANCE_S = 16e-3
#: Missing samples in a row that are filled and still scored (the daemon fills one); a
#: longer run is a gap: filled to keep the grid, but no row whose window touches it counts.
MAX_FILL_SAMPLES = 1
#: Placed samples whose earliest arrival (relative to the grid) is the wraps' time reference.
EARLIEST_OF_SAMPLES = 16
#: Slack on "at or before" for the stamps' rounding in the log formats.
TIME_SLACK_S = 5e-6
DAEMON_LABEL = "daemon (recorded)"
BUNDLED_LABEL = "PI-GCNN (bundled)"


def channel_signals() -> list[tuple[str, str]]:
    """(message, signal) of the 12 dB channels in the model's order (mode x band)."""
    return [(m, band_signal(m, b)) for m in PREDICTION_MESSAGES for b in range(len(BANDS))]


class RecordingError(TraceError):
    """A recording that cannot be evaluated; the message names the file."""


# ------------------------------------------------------------------------------ decoding
@dataclass
class DecodedTrace:
    """A recording's frames through the codec, in time order."""

    name: str
    frames: int
    decoded: list[Decoded]
    rejected: Counter[str] = field(default_factory=Counter)  # by RejectKind value
    by_message: Counter[str] = field(default_factory=Counter)  # decoded frames per message

    def of(self, *names: str) -> list[Decoded]:
        return [d for d in self.decoded if d.name in names]


def decode_trace(frames: Iterable[can.Message], codec: Codec, name: str = "recording"
                 ) -> DecodedTrace:
    """Decode every frame (stable-sorted by timestamp); count the rejected by kind."""
    out = DecodedTrace(name, 0, [])
    for msg in sorted(frames, key=lambda m: float(m.timestamp)):
        out.frames += 1
        d = codec.decode(msg)
        if isinstance(d, Rejected):
            out.rejected[d.kind.value] += 1
        else:
            out.decoded.append(d)
            out.by_message[d.name] += 1
    return out


# ------------------------------------------------------------------------------ the drive
@dataclass
class RebuiltDrive:
    record: DriveRecord
    #: Each sample's time on the recording's clock (interpolated for the filled ones).
    sample_time_s: np.ndarray
    interpolated: int  # samples filled, gaps included
    #: Runs of more than MAX_FILL_SAMPLES missing samples: (time since the first sample, count).
    gaps: list[tuple[float, int]]
    gap_mask: np.ndarray  # (N,) bool: the samples of the gaps
    unpaired_frames: int  # IMU frames without a partner (their sample is filled)
    unusable_frames: int  # IMU frames with an SNA value
    repeated_samples: int  # samples no later than the previous one (dropped)
    counter_mismatches: int  # steps whose arrival times disagree with the counter (counter wins)
    #: The alive counter of grid sample 0 (sample g has (first_counter + g) % 16: the grid
    #: is placed by counter).
    first_counter: int = 0


def _pair_imu(frames: list[Decoded]) -> tuple[list[tuple[float, int, Decoded, Decoded]], int, int]:
    """(time, counter, accel, rate) per sample, unpaired and unusable frame counts."""
    samples: list[tuple[float, int, Decoded, Decoded]] = []
    pending: dict[str, Decoded] = {}
    unpaired = unusable = 0
    for d in frames:
        if d.not_available:
            unusable += 1
            continue
        other = IMU_MESSAGES[1] if d.name == IMU_MESSAGES[0] else IMU_MESSAGES[0]
        p = pending.pop(other, None)
        same = p is not None and p.counter == d.counter
        if p is not None and same and abs(p.timestamp - d.timestamp) <= PAIR_TOLERANCE_S:
            accel, rate = (d, p) if d.name == IMU_MESSAGES[0] else (p, d)
            samples.append((max(p.timestamp, d.timestamp), d.counter, accel, rate))
            continue
        unpaired += p is not None  # its partner is not coming: a newer frame is here
        if d.name in pending:
            unpaired += 1
        pending[d.name] = d
    return samples, unpaired + len(pending), unusable


def _grid_index(times: np.ndarray, counters: np.ndarray, period_s: float
                ) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Grid index of each sample by its alive counter, as the daemon aligns them; the time
    step only says how many whole counter wraps lie between two samples. A live recording
    delivers frames in bursts after a stall, so arrival times alone would misplace them.

    The wraps are counted against the earliest arrival, relative to the grid, of the last
    16 samples (a frame arrives after it was sent, never before): a sample is given the
    most wraps whose grid time is still not after its arrival, within two periods of
    jitter. So a stall of up to 28 ms (of a 32 ms wrap) before a sample is a late sample,
    not 16 lost ones; a sender's clock up to 80 % slow is followed (16 samples of its lag
    stay under 28 ms).
    Returns (indices, kept mask, repeated, mismatches: steps whose arrival times disagree
    with the counter by more than two samples, counted for the report)."""
    idx = np.zeros(len(times), dtype=np.int64)
    keep = np.ones(len(times), dtype=bool)
    repeated = mismatches = 0
    last = 0
    wrap_s = COUNTER_MODULO * period_s
    jitter_s = 2.0 * period_s
    earliest: deque[tuple[int, float]] = deque([(0, float(times[0]))])  # (place, offset)
    placed = 1
    for i in range(1, len(times)):
        n = (times[i] - times[last]) / period_s
        d = int(counters[i] - counters[last]) % COUNTER_MODULO
        if d == 0 and n < COUNTER_MODULO / 2:  # the same sample again
            keep[i] = False
            repeated += 1
            continue
        late_s = times[i] - earliest[0][1] - (idx[last] + d) * period_s  # if no wrap lost
        k = d + COUNTER_MODULO * max(0, math.floor((late_s + jitter_s) / wrap_s))
        if k < 1:
            k += COUNTER_MODULO
        if abs(k - n) > 2.0:
            mismatches += 1
        idx[i] = idx[last] + k
        last = i
        offset = float(times[i] - idx[i] * period_s)
        while earliest and earliest[-1][1] >= offset:
            earliest.pop()
        earliest.append((placed, offset))
        placed += 1
        while earliest[0][0] <= placed - 1 - EARLIEST_OF_SAMPLES:
            earliest.popleft()
    return idx, keep, repeated, mismatches


def rebuild_drive(trace: DecodedTrace, codec: Codec) -> RebuiltDrive:
    """The recording's IMU and wheel speeds as a DriveRecord on the IMU's 2 ms grid."""
    from scipy.ndimage import uniform_filter1d

    from hil.pvs.loader import GRAVITY_WINDOW_S

    period_s = codec.contract.message(IMU_MESSAGES[0]).cycle_time_s
    fs = 1.0 / period_s
    samples, unpaired, unusable = _pair_imu(trace.of(*IMU_MESSAGES))
    if not samples:
        raise RecordingError(f"{trace.name}: no IMU samples (no ImuAccel/ImuRate frame pair "
                             "decodes)")
    times = np.array([s[0] for s in samples])
    idx, keep, repeated, mismatches = _grid_index(
        times, np.array([s[1] for s in samples]), period_s)
    samples = [s for s, k in zip(samples, keep, strict=True) if k]
    times, idx = times[keep], idx[keep]
    n = int(idx[-1]) + 1
    grid = np.arange(n)
    accel_in = np.array([[s[2].values[k] for k in ACCEL_SIGNALS] for s in samples])
    rate_in = np.array([[s[3].values[k] for k in RATE_SIGNALS] for s in samples])
    accel = np.column_stack([np.interp(grid, idx, c) for c in accel_in.T])
    rate = np.column_stack([np.interp(grid, idx, c) for c in rate_in.T]) / DEG_PER_RAD
    sample_time = np.interp(grid, idx, times)

    gap_mask = np.zeros(n, dtype=bool)
    gaps = []
    for j in np.flatnonzero(np.diff(idx) - 1 > MAX_FILL_SAMPLES):
        a, b = int(idx[j]), int(idx[j + 1])
        gap_mask[a + 1:b] = True
        gaps.append((float(sample_time[a + 1] - sample_time[0]), b - a - 1))

    wheels = _wheel_speeds(trace, sample_time)
    window = 2 * round(GRAVITY_WINDOW_S * fs / 2) + 1
    gravity = uniform_filter1d(accel[:, 2], size=window, mode="nearest")
    t0 = float(sample_time[0])
    meta = {
        "source": "can_trace",
        "file": trace.name,
        "start_timestamp_s": t0,
        "imu_axes": "vehicle (ISO 8855), as the IMU frames carry them",
        "gravity": f"centred moving mean of the vertical specific force over {window / fs:g} s "
        "(edges held); heave = z minus it (as for a PVS drive)",
        "derived": {
            "samples": "ImuAccel and ImuRate frames of one alive counter, stamps within "
            f"{PAIR_TOLERANCE_S * 1e3:g} ms; placed on the {period_s * 1e3:g} ms grid by "
            "alive counter (the time step only resolves counter wraps); missing samples "
            "linearly interpolated",
            "wheel_speed_mps": "WheelSpeeds linearly interpolated onto the sample times "
            "(held at the ends); a wheel without a value takes the mean of the others",
            "heave_accel_mps2": "vertical specific force minus the gravity estimate",
        },
    }
    record = DriveRecord(
        sample_rate_hz=fs,
        time_s=grid / fs,
        imu_accel_mps2=accel,
        imu_rate_radps=rate,
        wheel_speed_mps=wheels,
        vehicle_speed_mps=wheels.mean(axis=1),
        heave_accel_mps2=accel[:, 2] - gravity,
        pitch_rate_radps=rate[:, 1].copy(),
        roll_rate_radps=rate[:, 0].copy(),
        extras={"timestamp_s": sample_time - t0,
                "interpolated": np.isin(grid, idx, invert=True).astype(np.uint8)},
        meta=meta,
    )
    return RebuiltDrive(record, sample_time, n - len(idx), gaps, gap_mask, unpaired,
                        unusable, repeated, mismatches, int(samples[0][1]))


def _wheel_speeds(trace: DecodedTrace, at_s: np.ndarray) -> np.ndarray:
    frames = trace.of(WHEEL_MESSAGE)
    out = np.full((len(at_s), len(WHEEL_SIGNALS)), np.nan)
    for w, sig in enumerate(WHEEL_SIGNALS):
        pts = [(d.timestamp, d.values[sig]) for d in frames if sig in d.values]
        if pts:
            t, v = np.array(pts).T
            out[:, w] = np.interp(at_s, t, v)
    if np.isnan(out).all():
        raise RecordingError(f"{trace.name}: no wheel speed (no WheelSpeeds frame with a value)")
    missing = np.isnan(out)
    out[missing] = np.broadcast_to(np.nanmean(out, axis=1, keepdims=True), out.shape)[missing]
    return out


# ------------------------------------------------------------------------------ the cycles
@dataclass
class PredictionCycles:
    """The daemon's cycles as recorded: one per complete PredHeave/Pitch/Roll/Status set."""

    time_s: np.ndarray  # (C,) the PredStatus frame's timestamp
    valid: np.ndarray  # (C,) PredValid = 1 and all 12 values present
    energy_db: np.ndarray  # (C, 12) NaN where SNA
    incomplete: int  # status frames without the three prediction frames of their counter
    reasons: Counter[str]  # cycles with each Reason bit set
    model_versions: Counter[int]  # PredStatus.ModelVersion of the valid cycles
    #: (C,) PredStatus.InputCounter: the newest IMU sample's alive counter the prediction
    #: used; -1 where the recording predates the signal.
    input_counter: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __len__(self) -> int:
        return len(self.time_s)


def prediction_cycles(trace: DecodedTrace) -> PredictionCycles:
    times, valid, rows, counters = [], [], [], []
    incomplete = 0
    reasons: Counter[str] = Counter()
    versions: Counter[int] = Counter()
    pending: dict[str, Decoded] = {}
    signals = channel_signals()
    for d in trace.of(*PREDICTION_MESSAGES, PRED_STATUS_MESSAGE):
        if d.name != PRED_STATUS_MESSAGE:
            pending[d.name] = d
            continue
        mine = {n: p for n, p in pending.items() if p.counter == d.counter}
        pending = {}  # a cycle's frames come right before its status
        if len(mine) < len(PREDICTION_MESSAGES):
            incomplete += 1
            continue
        values = [mine[m].values.get(s, math.nan) for m, s in signals]
        ok = d.values.get(PRED_VALID_SIGNAL) == 1 and not any(math.isnan(v) for v in values)
        times.append(d.timestamp)
        valid.append(ok)
        rows.append(values)
        counters.append(int(d.values.get(INPUT_COUNTER_SIGNAL, -1)))
        reasons.update(r.value for r in Reason if d.values.get(r) == 1)
        if ok and MODEL_VERSION_SIGNAL in d.values:
            versions[int(d.values[MODEL_VERSION_SIGNAL])] += 1
    return PredictionCycles(np.array(times, dtype=np.float64), np.array(valid, dtype=bool),
                            np.array(rows, dtype=np.float64).reshape(-1, 12), incomplete,
                            reasons, versions, np.array(counters, dtype=np.int64))


def db_range(codec: Codec) -> tuple[float, float]:
    """The prediction frames' dB range, from the DBC (the daemon clips to it)."""
    message, signal = channel_signals()[0]
    sig = codec.contract.cantools_message(message).get_signal_by_name(signal)
    return float(sig.minimum), float(sig.maximum)


def db_to_model_space(db: np.ndarray) -> np.ndarray:
    """(R, 12) dB of SI energy (the frames) -> the model's output space log(1 + E)."""
    from hil.model.features import to_model_space

    si = 10.0 ** (np.asarray(db, dtype=np.float64) / 10.0)
    return to_model_space(si.reshape(-1, 3, 4)).reshape(-1, 12).astype(np.float32)


def model_space_to_db(y: np.ndarray, codec: Codec) -> np.ndarray:
    """(R, 12) model space -> the dB the daemon would send (clipped to the frame's range)."""
    from hil.model.features import from_model_space

    lo, hi = db_range(codec)
    with np.errstate(divide="ignore"):
        db = 10.0 * np.log10(from_model_space(np.asarray(y, np.float64).reshape(-1, 3, 4)))
    return np.clip(np.nan_to_num(db, nan=lo, neginf=lo), lo, hi).reshape(-1, 12)


def card_model_version(card: Mapping[str, Any]) -> int:
    """PredStatus.ModelVersion a card gives (as service.daemon.model_version)."""
    digest = (card.get("onnx") or {}).get("sha256") or card["weights_sha256"]
    return int(digest[:2], 16)


def cycle_stride(sample_stride: int, codec: Codec | None = None) -> int:
    """A stride in IMU samples (``hil eval --stride``) as one in prediction cycles."""
    contract = (codec.contract if codec else load_contract())
    per_cycle = (contract.message(PRED_STATUS_MESSAGE).cycle_time_s
                 / contract.message(IMU_MESSAGES[0]).cycle_time_s)
    return max(1, round(sample_stride / per_cycle))


# ------------------------------------------------------------------------------ evaluation
@dataclass
class Agreement:
    """The recorded daemon against one offline model at the scored rows."""

    max_abs_db: float
    median_abs_db: float
    p99_abs_db: float
    pearson_r: list[float]  # per channel, model space (NaN: a channel that does not vary)
    min_pearson_r: float
    #: The card's ModelVersion is the one the valid cycles carry (None: no card given).
    model_version_matches: bool | None = None


@dataclass
class TraceInfo:
    source: str
    frames: int
    rejected: dict[str, int]
    decoded_by_message: dict[str, int]
    imu_samples: int
    duration_s: float
    interpolated_samples: int
    gaps: list[tuple[float, int]]
    unpaired_imu_frames: int
    cycles: int
    valid_cycles: int
    incomplete_cycles: int
    reasons: dict[str, int]
    model_versions: dict[int, int]
    scored_rows: int
    dropped: dict[str, int]  # valid cycles not scored, by why
    agreement: dict[str, Agreement]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        """One paragraph for a bench engineer."""
        rej = sum(self.rejected.values())
        rej_s = f"{rej} rejected" + (f" ({_counts(self.rejected)})" if rej else "")
        gaps = (f"{len(self.gaps)} gap(s) of {sum(g[1] for g in self.gaps)} samples, the "
                f"first at {self.gaps[0][0]:.3f} s" if self.gaps else "no gaps")
        reasons = f" (reason bits set: {_counts(self.reasons)})" if self.reasons else ""
        dropped = {k.replace("_", " "): v for k, v in self.dropped.items() if v}
        text = (f"{self.source}: {self.frames} frames read, {rej_s}; {self.imu_samples} IMU "
                f"samples ({self.duration_s:.2f} s), {self.interpolated_samples} interpolated, "
                f"{gaps}, {self.unpaired_imu_frames} unpaired IMU frame(s); {self.cycles} "
                f"prediction cycles, {self.valid_cycles} valid{reasons}"
                + (f", {self.incomplete_cycles} incomplete" if self.incomplete_cycles else "")
                + f"; {self.scored_rows} scored"
                + (f" (not scored: {_counts(dropped)})" if dropped else "") + ".")
        versions = ", ".join(f"0x{v:02X}" for v in self.model_versions) or "none"
        for label, a in self.agreement.items():
            match = {None: "", True: ", the card's", False: ", NOT the card's"}[
                a.model_version_matches]
            text += (f" Recorded daemon vs {label} offline on the same rows: |diff| max "
                     f"{a.max_abs_db:.3f} dB, median {a.median_abs_db:.3f} dB, Pearson R "
                     f"min {a.min_pearson_r:.4f} over the channels (ModelVersion {versions}"
                     f"{match}).")
        return text


def _counts(c: Mapping[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(c.items()))


def evaluate_recording(
    source: str | Path | Iterable[can.Message],
    models: Mapping[str, tuple[nn.Module, FeatureConfig]] | None = None,
    *,
    stride: int = 1,
    cards: Mapping[str, Mapping[str, Any]] | None = None,
    name: str | None = None,
    codec: Codec | None = None,
) -> tuple[DrivePredictions, TraceInfo]:
    """Score the daemon's recorded predictions, the offline ``models`` (default: the
    bundled one) and the baselines at every ``stride``-th scored valid cycle of a recording
    (a trace file or its frames). ``cards`` (label -> model card) lets the agreement say
    whether the recorded ModelVersion is the card's."""
    from hil.model.evaluate import evaluate_rows
    from hil.model.train import pearson_per_channel
    from hil.spectral.targets import future_band_energy

    if stride < 1:
        raise ValueError(f"stride must be at least 1, got {stride}")
    if isinstance(source, str | Path):
        name = name or str(source)
        frames: Iterable[can.Message] = load_trace(source)
    else:
        name, frames = name or "recording", source
    codec = codec or Codec(load_contract())
    if models is None:
        models, cards = _bundled()
    trace = decode_trace(frames, codec, name)
    if not trace.of(*IMU_MESSAGES):
        raise RecordingError(f"{name}: no IMU frames (ImuAccel/ImuRate) in the recording")
    cycles = prediction_cycles(trace)
    if not cycles.valid.any():
        raise RecordingError(f"{name}: no valid prediction cycle (PredHeave, PredPitch, "
                             f"PredRoll and PredStatus with PredValid = 1) in the recording; "
                             f"{len(cycles)} cycle(s) in all")
    drive = rebuild_drive(trace, codec)
    record = drive.record
    for label, (_, features) in models.items():
        if not math.isclose(features.sample_rate_hz, record.sample_rate_hz):
            raise RecordingError(f"{name}: model {label!r} runs at {features.sample_rate_hz:g} "
                                 f"Hz, the IMU frames at {record.sample_rate_hz:g} Hz")

    target = future_band_energy(record.modes(), sample_rate_hz=record.sample_rate_hz)
    rows, db, dropped = _scored_rows(drive, cycles, models, target)
    rows, db = rows[::stride], db[::stride]
    result = evaluate_rows(record, models, rows, target)
    recorded = db_to_model_space(db)
    result.predictions = {DAEMON_LABEL: recorded, **result.predictions}
    agreement = {}
    for label in models:
        offline = result.predictions[label]
        diff = np.abs(db - model_space_to_db(offline, codec))
        r = pearson_per_channel(recorded.astype(np.float64), offline.astype(np.float64))
        matches = None
        if cards and label in cards:  # every valid cycle carries the card's version
            matches = set(cycles.model_versions) == {card_model_version(cards[label])}
        agreement[label] = Agreement(
            max_abs_db=float(diff.max()) if diff.size else math.nan,
            median_abs_db=float(np.median(diff)) if diff.size else math.nan,
            p99_abs_db=float(np.percentile(diff, 99)) if diff.size else math.nan,
            pearson_r=[float(x) for x in r],
            min_pearson_r=float(np.nanmin(r)) if np.isfinite(r).any() else math.nan,
            model_version_matches=matches)
    info = TraceInfo(
        source=name, frames=trace.frames, rejected=dict(trace.rejected),
        decoded_by_message=dict(trace.by_message), imu_samples=record.n_samples,
        duration_s=record.duration_s, interpolated_samples=drive.interpolated,
        gaps=drive.gaps, unpaired_imu_frames=drive.unpaired_frames, cycles=len(cycles),
        valid_cycles=int(cycles.valid.sum()), incomplete_cycles=cycles.incomplete,
        reasons=dict(cycles.reasons), model_versions=dict(cycles.model_versions),
        scored_rows=len(rows), dropped=dropped, agreement=agreement)
    return result, info


def score_recording(path: str, cards: ModelCards, stride: int
                    ) -> tuple[DrivePredictions, TraceInfo]:
    """A trace file scored with the models ``cards`` name, wherever it runs (a
    :mod:`hil.fanout` task; the models are loaded once per process)."""
    from hil.model.evaluate import models_from_cards

    models, read = models_from_cards(cards)
    return evaluate_recording(path, models, stride=stride, cards=read)


def recording_task(path: str, cards: ModelCards, stride: int, label: str) -> Task:
    from hil.model.evaluate import cards_identity

    return Task(label, score_recording, (str(path), cards, stride),
                identity=repr((str(path), files_fingerprint(path), cards_identity(cards),
                               stride)))


def _scored_rows(drive: RebuiltDrive, cycles: PredictionCycles,
                 models: Mapping[str, tuple[nn.Module, FeatureConfig]], target: TargetEnergy
                 ) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Rows (newest IMU sample at or before each valid cycle) that can be scored, their
    recorded dB, and how many valid cycles were left out for which reason."""
    n = drive.record.n_samples
    history = max((f.history_samples for _, f in models.values()), default=0)
    times, db = cycles.time_s[cycles.valid], cycles.energy_db[cycles.valid]
    rows = np.searchsorted(drive.sample_time_s, times + TIME_SLACK_S, side="right") - 1
    if len(cycles.input_counter):
        # The newest sample stamped before the status frame may have arrived while the cycle
        # computed; InputCounter names the one it used: step back to it (at most 15).
        ic = cycles.input_counter[cycles.valid]
        known = ic >= 0
        back = (drive.first_counter + rows - ic) % COUNTER_MODULO
        rows = np.where(known & (rows >= 0), rows - back, rows)
    before = rows < 0
    early = ~before & (rows < history)
    no_target = ~before & ~early & ~target.valid[np.maximum(rows, 0)]
    # Nor a row whose model history or target window (with the CWT's reach on both sides)
    # touches a gap: the filled samples there are not data.
    coi = target.config.coi_samples()
    gap_csum = np.concatenate([[0], np.cumsum(drive.gap_mask)])
    lo = np.clip(np.minimum(rows - history + 1, rows + target.window_start - coi), 0, n)
    hi = np.clip(rows + target.window_start + target.window_samples + coi, 0, n)
    at_gap = ~before & ~early & ~no_target & (gap_csum[hi] - gap_csum[lo] > 0)
    keep = ~(before | early | no_target | at_gap)
    dropped = {"before_the_first_imu_sample": int(before.sum()),
               "before_the_model_history": int(early.sum()),
               "without_a_valid_target": int(no_target.sum()),
               "near_a_gap": int(at_gap.sum())}
    return rows[keep], db[keep], dropped


def _bundled() -> tuple[dict[str, tuple[nn.Module, FeatureConfig]], dict[str, Any]]:
    from hil.model.bundled import default_model_card
    from hil.model.checkpoint import load_model
    from hil.model.features import FeatureConfig

    model, card = load_model(default_model_card())
    return ({BUNDLED_LABEL: (model, FeatureConfig.from_dict(card["features"]))},
            {BUNDLED_LABEL: card})


__all__ = ["DAEMON_LABEL", "Agreement", "DecodedTrace", "PredictionCycles", "RebuiltDrive",
           "RecordingError", "TraceInfo", "card_model_version", "cycle_stride",
           "db_to_model_space", "decode_trace", "evaluate_recording", "model_space_to_db",
           "prediction_cycles", "rebuild_drive", "recording_task", "score_recording"]
