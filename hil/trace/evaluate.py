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

import heapq
import math
from array import array
from collections import Counter, deque
from collections.abc import Callable, Iterable, Mapping, Sequence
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
from hil.trace.formats import TraceError, read_trace
from hil.units import DEG_PER_RAD

if TYPE_CHECKING:
    from hil.model.evaluate import DrivePredictions, ModelCards, Network
    from hil.model.features import FeatureConfig

#: Told what a long evaluation has done: ("frames", frames read) or ("rows", rows scored;
#: a negative count first gives the total).
Progress = Callable[[str, int], None]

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


# ------------------------------------------------------------------------------ streaming
#: Frames are put in time order through a buffer this long (a recording is in arrival
#: order; a merged multi-channel log may interleave by a little): a frame older than one
#: already passed on is counted (REORDER_REJECT) and left out.
REORDER_S = 1.0
REORDER_REJECT = "out_of_order"
#: Frames read between two progress reports.
PROGRESS_FRAMES = 50_000


class _Rows:
    """A growing (n, width) float64 table in one flat buffer: 8 bytes a value, not a Python
    object each (a PVS-9-length drive's 457,500 samples are 29 MB here)."""

    def __init__(self, width: int) -> None:
        self.width = width
        self._data = array("d")

    def add(self, values: Iterable[float]) -> None:
        self._data.extend(values)

    def __len__(self) -> int:
        return len(self._data) // self.width

    def table(self) -> np.ndarray:
        """The rows so far, a view (no copy: a long drive's IMU table is tens of MB); the
        buffer cannot grow while a view of it lives."""
        return np.frombuffer(self._data, dtype=np.float64).reshape(-1, self.width)


class TraceDigest:
    """What the scores need of a recording, kept as its decoded frames stream past in time
    order (:meth:`add`): the IMU samples (ImuAccel and ImuRate paired), the wheel speeds,
    the daemon's cycles and the counts; never the frames (a PVS-9-length recording is
    1.4 M of them, gigabytes as objects)."""

    def __init__(self, name: str = "recording") -> None:
        self.name = name
        self.frames = 0
        self.rejected: Counter[str] = Counter()
        self.by_message: Counter[str] = Counter()
        self.imu_frames = 0
        # IMU: (time, counter, accel x y z, rate x y z) per sample.
        self._imu = _Rows(2 + len(ACCEL_SIGNALS) + len(RATE_SIGNALS))
        self._imu_pending: dict[str, Decoded] = {}
        self._unpaired = 0
        self.unusable_frames = 0
        self._wheels = _Rows(1 + len(WHEEL_SIGNALS))  # time, then NaN where absent
        # Cycles: (time, valid, InputCounter, 12 dB values).
        self._cycles = _Rows(3 + len(channel_signals()))
        self._pred_pending: dict[str, Decoded] = {}
        self.incomplete_cycles = 0
        self.reasons: Counter[str] = Counter()
        self.model_versions: Counter[int] = Counter()
        self._signals = channel_signals()

    def reject(self, kind: str) -> None:
        self.frames += 1
        self.rejected[kind] += 1

    def add(self, d: Decoded) -> None:
        self.frames += 1
        self.by_message[d.name] += 1
        if d.name in IMU_MESSAGES:
            self.imu_frames += 1
            self._add_imu(d)
        elif d.name == WHEEL_MESSAGE:
            self._wheels.add([d.timestamp, *(d.values.get(s, math.nan)
                                             for s in WHEEL_SIGNALS)])
        elif d.name in PREDICTION_MESSAGES:
            self._pred_pending[d.name] = d
        elif d.name == PRED_STATUS_MESSAGE:
            self._add_status(d)

    def _add_imu(self, d: Decoded) -> None:
        if d.not_available:
            self.unusable_frames += 1
            return
        pending = self._imu_pending
        other = IMU_MESSAGES[1] if d.name == IMU_MESSAGES[0] else IMU_MESSAGES[0]
        p = pending.pop(other, None)
        same = p is not None and p.counter == d.counter
        if p is not None and same and abs(p.timestamp - d.timestamp) <= PAIR_TOLERANCE_S:
            accel, rate = (d, p) if d.name == IMU_MESSAGES[0] else (p, d)
            self._imu.add([max(p.timestamp, d.timestamp), d.counter,
                           *(accel.values[k] for k in ACCEL_SIGNALS),
                           *(rate.values[k] for k in RATE_SIGNALS)])
            return
        self._unpaired += p is not None  # its partner is not coming: a newer frame is here
        if d.name in pending:
            self._unpaired += 1
        pending[d.name] = d

    def _add_status(self, d: Decoded) -> None:
        mine = {n: p for n, p in self._pred_pending.items() if p.counter == d.counter}
        self._pred_pending = {}  # a cycle's frames come right before its status
        if len(mine) < len(PREDICTION_MESSAGES):
            self.incomplete_cycles += 1
            return
        values = [mine[m].values.get(s, math.nan) for m, s in self._signals]
        ok = d.values.get(PRED_VALID_SIGNAL) == 1 and not any(math.isnan(v) for v in values)
        self._cycles.add([d.timestamp, float(ok), d.values.get(INPUT_COUNTER_SIGNAL, -1),
                          *values])
        self.reasons.update(r.value for r in Reason if d.values.get(r) == 1)
        if ok and MODEL_VERSION_SIGNAL in d.values:
            self.model_versions[int(d.values[MODEL_VERSION_SIGNAL])] += 1

    @property
    def unpaired_frames(self) -> int:
        """IMU frames without a partner, those still waiting for one included."""
        return self._unpaired + len(self._imu_pending)

    def imu_samples(self) -> np.ndarray:
        """(n, 8): time, alive counter, accel x y z (m/s²), rate x y z (deg/s)."""
        return self._imu.table()

    def wheel_points(self) -> np.ndarray:
        """(n, 5): time, then each wheel's speed (NaN where its signal is absent)."""
        return self._wheels.table()

    def cycles(self) -> PredictionCycles:
        c = self._cycles.table()
        return PredictionCycles(c[:, 0].copy(), c[:, 1] > 0.5, c[:, 3:].copy(),
                                self.incomplete_cycles, Counter(self.reasons),
                                Counter(self.model_versions), c[:, 2].astype(np.int64))

    def release(self) -> None:
        """Drop the tables (the counts stay): once the drive is rebuilt they are only
        memory (a third of what a long recording keeps while its rows are scored)."""
        for table in (self._imu, self._wheels, self._cycles):
            table._data = array("d")

    def retained_bytes(self) -> int:
        """Bytes of the tables kept (what grows with the recording: 8 per value)."""
        return sum(t._data.itemsize * len(t._data) for t in (self._imu, self._wheels,
                                                              self._cycles))

    @classmethod
    def of(cls, trace: DecodedTrace) -> TraceDigest:
        """The digest of frames already decoded (their order kept)."""
        out = cls(trace.name)
        for d in trace.decoded:
            out.add(d)
        out.frames = trace.frames
        out.rejected = Counter(trace.rejected)
        return out


def digest_trace(frames: Iterable[can.Message], codec: Codec, name: str = "recording",
                 progress: Callable[[int], None] | None = None) -> TraceDigest:
    """:func:`decode_trace` streamed: each frame decoded as it is read and kept only as
    far as :class:`TraceDigest` needs it. Frames come out in the stable time order
    decode_trace sorts them into, as long as none is more than :data:`REORDER_S` older
    than one read before it (those are counted as rejected, kind ``out_of_order``).
    ``progress`` is told every :data:`PROGRESS_FRAMES` frames read."""
    out = TraceDigest(name)
    heap: list[tuple[float, int, can.Message]] = []
    last_s = -math.inf  # the newest timestamp passed on
    seq = 0

    def emit(msg: can.Message) -> None:
        d = codec.decode(msg)
        if isinstance(d, Rejected):
            out.reject(d.kind.value)
        else:
            out.add(d)

    for seq, msg in enumerate(frames, 1):
        t = float(msg.timestamp)
        if t < last_s:  # older than a frame already passed on: not in order any more
            out.reject(REORDER_REJECT)
            continue
        heapq.heappush(heap, (t, seq, msg))
        while heap[0][0] < t - REORDER_S:
            last_s, _, first = heapq.heappop(heap)
            emit(first)
        if progress is not None and seq % PROGRESS_FRAMES == 0:
            progress(PROGRESS_FRAMES)
    while heap:
        _, _, first = heapq.heappop(heap)
        emit(first)
    if progress is not None and seq % PROGRESS_FRAMES:
        progress(seq % PROGRESS_FRAMES)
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


def rebuild_drive(trace: DecodedTrace | TraceDigest, codec: Codec) -> RebuiltDrive:
    """The recording's IMU and wheel speeds as a DriveRecord on the IMU's 2 ms grid."""
    from scipy.ndimage import uniform_filter1d

    from hil.pvs.loader import GRAVITY_WINDOW_S

    digest = trace if isinstance(trace, TraceDigest) else TraceDigest.of(trace)
    period_s = codec.contract.message(IMU_MESSAGES[0]).cycle_time_s
    fs = 1.0 / period_s
    samples = digest.imu_samples()
    if not len(samples):
        raise RecordingError(f"{digest.name}: no IMU samples (no ImuAccel/ImuRate frame pair "
                             "decodes)")
    idx, keep, repeated, mismatches = _grid_index(
        samples[:, 0], samples[:, 1].astype(np.int64), period_s)
    if not keep.all():  # (a copy only where samples repeat)
        samples, idx = samples[keep], idx[keep]
    times = samples[:, 0]
    first_counter = int(samples[0, 1])
    n = int(idx[-1]) + 1
    grid = np.arange(n)
    # Column by column into the drive's arrays: no (N, 3) temporaries (a long drive's
    # rebuild is its memory peak).
    accel, rate = np.empty((n, len(ACCEL_SIGNALS))), np.empty((n, len(RATE_SIGNALS)))
    for j in range(accel.shape[1]):
        accel[:, j] = np.interp(grid, idx, samples[:, 2 + j])
    for j in range(rate.shape[1]):
        rate[:, j] = np.interp(grid, idx, samples[:, 5 + j])
    rate /= DEG_PER_RAD
    sample_time = np.interp(grid, idx, times)
    del samples, times

    gap_mask = np.zeros(n, dtype=bool)
    gaps = []
    for j in np.flatnonzero(np.diff(idx) - 1 > MAX_FILL_SAMPLES):
        a, b = int(idx[j]), int(idx[j + 1])
        gap_mask[a + 1:b] = True
        gaps.append((float(sample_time[a + 1] - sample_time[0]), b - a - 1))

    wheels = _wheel_speeds(digest, sample_time)
    window = 2 * round(GRAVITY_WINDOW_S * fs / 2) + 1
    gravity = uniform_filter1d(accel[:, 2], size=window, mode="nearest")
    t0 = float(sample_time[0])
    meta = {
        "source": "can_trace",
        "file": digest.name,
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
    return RebuiltDrive(record, sample_time, n - len(idx), gaps, gap_mask,
                        digest.unpaired_frames, digest.unusable_frames, repeated, mismatches,
                        first_counter)


def _wheel_speeds(digest: TraceDigest, at_s: np.ndarray) -> np.ndarray:
    points = digest.wheel_points()
    out = np.full((len(at_s), len(WHEEL_SIGNALS)), np.nan)
    for w in range(len(WHEEL_SIGNALS)):
        has = ~np.isnan(points[:, 1 + w])
        if has.any():
            out[:, w] = np.interp(at_s, points[has, 0], points[has, 1 + w])
    if np.isnan(out).all():
        raise RecordingError(f"{digest.name}: no wheel speed (no WheelSpeeds frame with a "
                             "value)")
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


def prediction_cycles(trace: DecodedTrace | TraceDigest) -> PredictionCycles:
    digest = trace if isinstance(trace, TraceDigest) else TraceDigest.of(trace)
    return digest.cycles()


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


def floored_db(db: np.ndarray) -> np.ndarray:
    """(R, 12) dB of SI energy -> dB of (E + the sensor floor), per channel
    (:data:`hil.model.scores.FLOOR_SI`)."""
    from hil.model.scores import FLOOR_SI

    si = 10.0 ** (np.asarray(db, dtype=np.float64) / 10.0)
    return 10.0 * np.log10(si + FLOOR_SI.reshape(12))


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
    """The recorded daemon against one offline model at the scored rows. The dB are those
    of E + the sensor floor (:func:`floored_db`): far below the floor the served float32
    log(1 + E) holds an energy in a few ulps, and two correct implementations differ by
    tenths of a dB there about values no sensor can tell from zero."""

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
            text += (f" Recorded daemon vs {label} offline on the same rows: |diff| of "
                     f"dB(E + sensor floor) max "
                     f"{a.max_abs_db:.3f} dB, median {a.median_abs_db:.3f} dB, Pearson R "
                     f"min {a.min_pearson_r:.4f} over the channels (ModelVersion {versions}"
                     f"{match}).")
        return text


def _counts(c: Mapping[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(c.items()))


def evaluate_recording(
    source: str | Path | Iterable[can.Message],
    models: Mapping[str, tuple[Network, FeatureConfig]] | None = None,
    *,
    stride: int = 1,
    cards: Mapping[str, Mapping[str, Any]] | None = None,
    name: str | None = None,
    codec: Codec | None = None,
    progress: Progress | None = None,
    block_samples: int | None = None,
) -> tuple[DrivePredictions, TraceInfo]:
    """Score the daemon's recorded predictions, the offline ``models`` (default: the
    bundled one) and the baselines at every ``stride``-th scored valid cycle of a recording
    (a trace file or its frames). ``cards`` (label -> model card) lets the agreement say
    whether the recorded ModelVersion is the card's.

    The recording streams: its frames are read, decoded and digested one at a time
    (:func:`digest_trace`; a list of frames is sorted by time first, a file or an iterator
    is put in order through :data:`REORDER_S` of buffer), and the rows scored a block at a
    time
    (:func:`hil.model.evaluate.evaluate_rows`), so the memory is the IMU samples' table
    (about 13 float64 values a sample) and the per-row results, not the frames.
    ``progress(stage, count)`` is told the frames read ("frames") and rows scored
    ("rows", after one call with the total as ``-count``). ``block_samples``: the rows'
    blocks (default :data:`hil.model.evaluate.BLOCK_SAMPLES`)."""
    from hil.model.correlation import pearson_per_channel
    from hil.model.evaluate import BLOCK_SAMPLES, TARGET_HORIZON_S, evaluate_rows
    from hil.spectral.cwt import CwtConfig
    from hil.spectral.targets import window_samples, window_validity

    if stride < 1:
        raise ValueError(f"stride must be at least 1, got {stride}")
    if isinstance(source, str | Path):
        name = name or str(source)
        frames: Iterable[can.Message] = read_trace(source)
    elif isinstance(source, Sequence):  # already all in memory: sorted as decode_trace does
        name, frames = name or "recording", sorted(source, key=lambda m: float(m.timestamp))
    else:
        name, frames = name or "recording", source
    codec = codec or Codec(load_contract())
    if models is None:
        models, cards = _bundled()
    trace = digest_trace(frames, codec, name, progress=progress and (
        lambda k: progress("frames", k)))
    if not trace.frames and isinstance(source, str | Path):
        raise TraceError(f"{source}: no frames")
    if not trace.imu_frames:
        raise RecordingError(f"{name}: no IMU frames (ImuAccel/ImuRate) in the recording")
    cycles = trace.cycles()
    if not cycles.valid.any():
        raise RecordingError(f"{name}: no valid prediction cycle (PredHeave, PredPitch, "
                             f"PredRoll and PredStatus with PredValid = 1) in the recording; "
                             f"{len(cycles)} cycle(s) in all")
    drive = rebuild_drive(trace, codec)
    trace.release()
    record = drive.record
    for label, (_, features) in models.items():
        if not math.isclose(features.sample_rate_hz, record.sample_rate_hz):
            raise RecordingError(f"{name}: model {label!r} runs at {features.sample_rate_hz:g} "
                                 f"Hz, the IMU frames at {record.sample_rate_hz:g} Hz")

    cwt = CwtConfig(sample_rate_hz=record.sample_rate_hz)
    horizon = window_samples(TARGET_HORIZON_S, record.sample_rate_hz)
    valid = window_validity(record.n_samples, start=1, length=horizon, config=cwt)
    rows, db, dropped = _scored_rows(drive, cycles, models, valid, horizon, cwt.coi_samples())
    rows, db = rows[::stride], db[::stride]
    if progress is not None:
        progress("rows", -len(rows))
    result = evaluate_rows(record, models, rows, block_samples=block_samples or BLOCK_SAMPLES,
                           progress=progress and (lambda k: progress("rows", k)))
    recorded = db_to_model_space(db)
    result.predictions = {DAEMON_LABEL: recorded, **result.predictions}
    agreement = {}
    for label in models:
        offline = result.predictions[label]
        diff = np.abs(floored_db(db) - floored_db(model_space_to_db(offline, codec)))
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
    :mod:`hil.fanout` task; the models are loaded once per process). Where stderr is a
    terminal, a progress bar: frames read, then rows scored."""
    import sys

    from tqdm import tqdm

    from hil.model.evaluate import models_from_cards

    models, read = models_from_cards(cards)
    with tqdm(desc=f"{Path(path).name}: frames", unit=" frames", unit_scale=True,
              disable=None, leave=False, file=sys.stderr) as bar:

        def progress(stage: str, count: int) -> None:
            if count < 0:  # the rows: a bar with a total
                bar.reset(total=-count)
                bar.set_description(f"{Path(path).name}: rows", refresh=False)
                bar.unit = " rows"
                return
            bar.update(count)

        return evaluate_recording(path, models, stride=stride, cards=read,
                                  progress=progress)


def recording_task(path: str, cards: ModelCards, stride: int, label: str) -> Task:
    from hil.model.evaluate import cards_identity

    return Task(label, score_recording, (str(path), cards, stride),
                identity=repr((str(path), files_fingerprint(path), cards_identity(cards),
                               stride)))


def _scored_rows(drive: RebuiltDrive, cycles: PredictionCycles,
                 models: Mapping[str, tuple[Network, FeatureConfig]], valid: np.ndarray,
                 horizon: int, coi: int) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Rows (newest IMU sample at or before each valid cycle) that can be scored, their
    recorded dB, and how many valid cycles were left out for which reason. ``valid``: the
    rows whose target is (its ``horizon`` samples after the row, ``coi`` the CWT's reach
    that may not touch a gap)."""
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
    no_target = ~before & ~early & ~valid[np.maximum(rows, 0)]
    # Nor a row whose model history or target window (with the CWT's reach on both sides)
    # touches a gap: the filled samples there are not data.
    gap_csum = np.concatenate([[0], np.cumsum(drive.gap_mask)])
    lo = np.clip(np.minimum(rows - history + 1, rows + 1 - coi), 0, n)
    hi = np.clip(rows + 1 + horizon + coi, 0, n)
    at_gap = ~before & ~early & ~no_target & (gap_csum[hi] - gap_csum[lo] > 0)
    keep = ~(before | early | no_target | at_gap)
    dropped = {"before_the_first_imu_sample": int(before.sum()),
               "before_the_model_history": int(early.sum()),
               "without_a_valid_target": int(no_target.sum()),
               "near_a_gap": int(at_gap.sum())}
    return rows[keep], db[keep], dropped


def _bundled() -> tuple[dict[str, tuple[Network, FeatureConfig]], dict[str, Any]]:
    """The bundled model as ``hil eval`` runs it: its ONNX graph in ONNX Runtime."""
    from hil.model.bundled import default_model_card
    from hil.model.evaluate import models_from_cards

    models, cards = models_from_cards(((BUNDLED_LABEL, str(default_model_card())),))
    return dict(models), dict(cards)


__all__ = [
    "DAEMON_LABEL",
    "Agreement",
    "DecodedTrace",
    "PredictionCycles",
    "RebuiltDrive",
    "RecordingError",
    "TraceDigest",
    "TraceInfo",
    "card_model_version",
    "cycle_stride",
    "db_to_model_space",
    "decode_trace",
    "digest_trace",
    "evaluate_recording",
    "model_space_to_db",
    "prediction_cycles",
    "rebuild_drive",
    "recording_task",
    "score_recording",
]
