"""The control cycle: ``Predictor.step(now_s, inputs) -> CycleOutput``, with no I/O.

Per cycle: judge the inputs' health, place the new IMU samples on the grid, push them
through the incremental CWT, and, when the window is full and healthy, run the model and
turn its output into dB per band. What makes a prediction invalid:

* **stale input** (ReasonStaleInput) while the IMU has been silent for longer than the gap
  limit, or the wheel speeds for longer than their timeout, or no wheel speed is available;
* **an input fault** (a CRC, DLC, alive-counter or timestamp-order error of an input
  stream: ReasonInputE2EError; an out-of-range value: ReasonInputOutOfRange), for one full
  input window after the fault, as the DBC defines it;
* **an implausible stream** (:mod:`service.input_checks`): the accelerometer's or the
  gyro's three axes stuck at their values for ``stuck_limit_s``, or one axis for
  ``stuck_axis_limit_s`` (ReasonInputStuck), an IMU sample at the sensor's full scale
  (ReasonInputSaturated), a stream whose time stamps run off its alive counter (half rate,
  a jump of the time stamps, or a quarter of its frames lost: ReasonInputTiming), for one
  full window after the last offending sample;
* **warming up** (ReasonWarmingUp) until a full window of healthy IMU samples has arrived
  since start or since the last IMU fault or gap, which restart the window.

An IMU silence is stale input while it lasts, but it restarts the window only if samples
turn out to be missing when the data returns: a sender that stalled and then sent its
backlog whole has lost nothing, and the prediction is valid again once the backlog is in.

So every fault shows in the status frame of the first cycle after it arrives, and the
prediction resumes by itself one healthy window later. ReasonDegraded (the PyTorch fallback)
and ReasonSaturated (an energy clamped to the frame's range) do not invalidate it.
ReasonStopping is the daemon's, not the cycle's: its last PredStatus, sent as it stops.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hil.canbus.bus_facts import (
    BANDS,
    DB_MAX,
    DB_MIN,
    IMU_ACCEL_MESSAGE,
    IMU_MESSAGES,
    IMU_RATE_MESSAGE,
    WHEEL_MESSAGE,
    Reason,
)
from hil.canbus.codec import RejectKind
from hil.model.features import MODE_FEATURE_SCALE
from hil.model.incremental import IncrementalFeatures
from hil.model.runner import ModelRunner
from hil.node.align import ImuAligner, ImuSamples, vehicle_speed_mps
from hil.node.inputs import OUT_OF_ORDER, RING_OVERFLOW, Entries, InputSnapshot
from hil.units import DEG_PER_RAD
from service.input_checks import StreamTiming, StuckDetector, TimingConfig, at_full_scale

#: After an IMU silence, samples missing from the time it spanned beyond this are a loss
#: (half the alive counter's wrap: a loss it can see is judged by the counter).
SILENCE_TOLERANCE_SAMPLES = 8

#: Reasons that make PredValid 0.
INVALIDATING = frozenset({Reason.STALE_INPUT, Reason.INPUT_E2E, Reason.WARMING_UP,
                          Reason.INPUT_OUT_OF_RANGE, Reason.MODEL_SWAPPING,
                          Reason.INPUT_STUCK, Reason.INPUT_SATURATED, Reason.INPUT_TIMING,
                          Reason.STOPPING})

_FAULT_REASON = {
    RejectKind.BAD_CRC.value: Reason.INPUT_E2E,
    RejectKind.WRONG_DLC.value: Reason.INPUT_E2E,
    RejectKind.COUNTER_JUMP.value: Reason.INPUT_E2E,
    RejectKind.REPEATED.value: Reason.INPUT_E2E,
    OUT_OF_ORDER: Reason.INPUT_TIMING,
    RING_OVERFLOW: Reason.INPUT_E2E,
    RejectKind.OUT_OF_RANGE.value: Reason.INPUT_OUT_OF_RANGE,
}


@dataclass(frozen=True)
class StepConfig:
    imu_gap_limit_s: float = 0.020
    wheel_timeout_s: float = 0.050
    degraded: bool = False  # running on the fallback backend
    #: The three axes of the accelerometer (or of the gyro) repeating their values this
    #: long are stuck; one axis alone, ``stuck_axis_limit_s``.
    stuck_limit_s: float = 0.020
    stuck_axis_limit_s: float = 0.250
    #: A sample at or beyond this is at the IMU's full scale, clipped (the daemon sets the
    #: DBC signals' range less one LSB).
    accel_full_scale_mps2: float = 156.9
    rate_full_scale_radps: float = 1999.9 / DEG_PER_RAD
    #: How far a stream's time stamps may run off its alive counter (fraction).
    rate_tolerance: float = 0.5
    wheel_period_s: float = 0.010


@dataclass(frozen=True)
class CycleOutput:
    now_s: float
    valid: bool
    reasons: frozenset[Reason]
    #: (3, 4) dB, heave/pitch/roll x bands; None when there is no prediction (SNA).
    energy_db: np.ndarray | None
    gate: float | None
    speed_mps: float
    #: Index (since start) of the newest IMU sample the prediction used; -1 = none yet.
    newest_sample: int
    samples_new: int
    #: When the newest sample's frame reached the kernel, on the daemon clock (None when no
    #: sample arrived this cycle): the input age is measured from it.
    newest_frame_s: float | None
    feature_s: float
    inference_s: float


@dataclass
class StepCounters:
    cycles: int = 0
    predictions: int = 0
    valid_cycles: int = 0
    #: Cycles from the first valid one on (it included): valid_cycles over this is the
    #: share valid after the warm-up.
    cycles_from_first_valid: int = 0
    samples: int = 0
    samples_filled: int = 0
    window_restarts: int = 0
    silences_bridged: int = 0  # IMU silences whose backlog then arrived whole
    reasons: Counter[str] = field(default_factory=Counter)  # cycles with each reason set
    faults: Counter[str] = field(default_factory=Counter)  # input faults by kind
    ignored: Counter[str] = field(default_factory=Counter)  # faults of no input stream


class Predictor:
    """Owns the cycle's state: the aligner, the incremental features and the fault latches."""

    def __init__(self, runner: ModelRunner, config: StepConfig | None = None,
                 timer: Callable[[], float] = time.perf_counter) -> None:
        self.runner = runner
        self.config = config or StepConfig()
        self.timer = timer
        self.features = IncrementalFeatures(runner.features)
        fs = runner.features.sample_rate_hz
        self.window_s = runner.features.history_samples / fs
        # Fill at most what the gap limit allows; longer holes restart the window.
        self.aligner = ImuAligner(max_fill=max(0, int(self.config.imu_gap_limit_s * fs) - 1))
        self.counters = StepCounters()
        cfg = self.config
        self.stuck = StuckDetector(((0, 1, 2), (3, 4, 5)), max(2, round(cfg.stuck_limit_s * fs)),
                                   max(2, round(cfg.stuck_axis_limit_s * fs)))
        self._full_scale = np.array([cfg.accel_full_scale_mps2] * 3
                                    + [cfg.rate_full_scale_radps] * 3)
        self.timing = {
            IMU_ACCEL_MESSAGE: self._timing(1.0 / fs, cfg.imu_gap_limit_s),
            IMU_RATE_MESSAGE: self._timing(1.0 / fs, cfg.imu_gap_limit_s),
            WHEEL_MESSAGE: self._timing(cfg.wheel_period_s, cfg.wheel_timeout_s),
        }
        self._timing_off: set[str] = set()  # streams whose timing was off last cycle
        self._implausible: set[str] = set()  # "stuck", "saturated" in the last IMU block
        self._latched_until: dict[Reason, float] = {}
        self._last_imu_frame_s: float | None = None
        self._last_wheel_frame_s: float | None = None
        self._wheel_values: np.ndarray | None = None
        self._sample_index = -1
        #: While the IMU is silent with a window under way: the newest sample's frame time
        #: and index before the silence.
        self._silence: tuple[float, int] | None = None
        self._has_gate = runner.has_gate
        self.last_accel_mps2: np.ndarray | None = None
        self.last_y: np.ndarray | None = None
        self.last_inputs: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _timing(self, period_s: float, silence_limit_s: float) -> StreamTiming:
        """A stream's timing check (:class:`StreamTiming`): a jump of its stamps is one that
        outruns the arrivals by twice the silence that is stale input."""
        return StreamTiming(TimingConfig(period_s, tolerance=self.config.rate_tolerance,
                                         jump_s=2.0 * silence_limit_s))

    def use_runner(self, runner: ModelRunner) -> None:
        """Run ``runner`` from the next step on (same feature config: the incremental CWT
        and its window carry over; :mod:`service.model_swap` checks that)."""
        if runner.features != self.runner.features:
            raise ValueError("a swapped-in model must have the running feature config")
        self.runner = runner
        self._has_gate = runner.has_gate

    def restart_window(self) -> None:
        self.features.reset()
        self.aligner.reset()
        self._silence = None
        self.counters.window_restarts += 1

    def _end_of_silence(self, now_s: float, samples: ImuSamples,
                        accel: Entries | None) -> None:
        """IMU samples again after a silence: the window goes on if they account for all
        the time since the last sample before it (a sender that stalled, then sent its
        backlog), and restarts before them if samples are missing. The alive counter alone
        cannot tell: it wraps every 16 samples. While the backlog is still arriving (its
        frames closer together than the IMU's period) the judgement waits."""
        if self._silence is None or samples.newest_frame_s is None:
            return
        anchor_s, anchor_index = self._silence
        fs = self.runner.features.sample_rate_hz
        since = self._sample_index + len(samples.accel_mps2) - anchor_index
        missing = (samples.newest_frame_s - anchor_s) * fs - since
        if missing <= SILENCE_TOLERANCE_SAMPLES:
            self._silence = None
            self.counters.silences_bridged += 1
            return
        if accel is not None and len(accel) >= 2:
            kernel_s = accel.rx_time_s[-2:] - accel.delay_s[-2:]
            if kernel_s[1] - kernel_s[0] < 0.5 / fs and now_s - anchor_s <= self.window_s:
                return  # a backlog still arriving
        self.restart_window()

    def step(self, now_s: float, inputs: InputSnapshot) -> CycleOutput:
        t0 = self.timer()
        c = self.counters
        c.cycles += 1
        imu_fault = False
        for fault in inputs.faults:
            reason = _FAULT_REASON.get(fault.kind)
            if fault.stream is None or reason is None:
                c.ignored[fault.kind] += 1
                continue
            c.faults[fault.kind] += 1
            # The stream's timing is judged afresh after its own fault (not twice for one).
            self.timing[fault.stream].reset()
            self._latched_until[reason] = max(self._latched_until.get(reason, -math.inf),
                                              fault.rx_time_s + self.window_s)
            imu_fault |= fault.stream in IMU_MESSAGES
        timing_off = {name for name, entries in ((IMU_ACCEL_MESSAGE, inputs.imu_accel),
                                                 (IMU_RATE_MESSAGE, inputs.imu_rate),
                                                 (WHEEL_MESSAGE, inputs.wheel_speeds))
                      if entries is not None and self.timing[name].feed(entries)}
        for name in timing_off - self._timing_off:  # counted once per stream and episode
            c.faults[f"timing_{name}"] += 1
        self._timing_off = timing_off
        if timing_off:
            self._latch(Reason.INPUT_TIMING, now_s)
            imu_fault |= bool(timing_off & set(IMU_MESSAGES))
        if imu_fault:
            self.restart_window()

        samples = self.aligner.feed(inputs.imu_accel, inputs.imu_rate)
        if samples.discontinuity:
            self.restart_window()
        if len(samples.accel_mps2):
            block = np.hstack([samples.accel_mps2, samples.rate_radps])
            hits = {kind for kind, hit in (("stuck", self.stuck.feed(block)),
                                           ("saturated", at_full_scale(block, self._full_scale)))
                    if hit}
            for kind in hits - self._implausible:  # counted once per episode
                c.faults[kind] += 1
            self._implausible = hits
            for kind in hits:
                self._latch(Reason.INPUT_STUCK if kind == "stuck" else Reason.INPUT_SATURATED,
                            now_s)
            if hits:  # the window holds the bad samples: start a new one after them
                self.restart_window()
                samples = ImuSamples(samples.accel_mps2[:0], samples.rate_radps[:0], 0, True,
                                     samples.newest_rx_s, samples.newest_delay_s)
        if self._silence is not None and len(samples.accel_mps2):
            self._end_of_silence(now_s, samples, inputs.imu_accel)
        if samples.newest_frame_s is not None:  # judged on the frame's own time: a
            self._last_imu_frame_s = samples.newest_frame_s  # backlog of old frames is stale
        if inputs.wheel_latest is not None:
            self._last_wheel_frame_s, self._wheel_values = inputs.wheel_latest

        reasons = {r for r, until in self._latched_until.items() if now_s < until}
        imu_stale = (self._last_imu_frame_s is None
                     or now_s - self._last_imu_frame_s > self.config.imu_gap_limit_s)
        if (imu_stale and self._silence is None and self._last_imu_frame_s is not None
                and self.features.samples):
            # The window waits: a sender's stall whose backlog then arrives whole loses no
            # sample, and the window goes on; a loss restarts it when the data returns.
            # (The newest sample's index once this cycle's samples, if any, are pushed.)
            self._silence = (self._last_imu_frame_s,
                             self._sample_index + len(samples.accel_mps2))
        if self._silence is not None:
            if now_s - self._silence[0] > self.window_s:  # too long to bridge: a new window
                self.restart_window()
            else:
                reasons.add(Reason.STALE_INPUT)  # until the backlog is reconciled
        speed = math.nan if self._wheel_values is None else vehicle_speed_mps(self._wheel_values)
        wheel_stale = (self._last_wheel_frame_s is None or math.isnan(speed)
                       or now_s - self._last_wheel_frame_s > self.config.wheel_timeout_s)
        if imu_stale or wheel_stale:
            reasons.add(Reason.STALE_INPUT)
        self._push(samples)
        if not self.features.ready:
            reasons.add(Reason.WARMING_UP)
        if self.config.degraded:
            reasons.add(Reason.DEGRADED)
        t1 = self.timer()

        energy_db, gate = None, None
        if not reasons & INVALIDATING:
            energy_db, gate, saturated = self._predict(speed)
            if saturated:
                reasons.add(Reason.SATURATED)
            c.predictions += 1
        t2 = self.timer()
        valid = energy_db is not None
        c.valid_cycles += valid
        c.cycles_from_first_valid += bool(valid or c.cycles_from_first_valid)
        for r in reasons:
            c.reasons[r.value] += 1
        return CycleOutput(now_s, valid, frozenset(reasons), energy_db, gate, speed,
                           self._sample_index if self.features.ready else -1,
                           len(samples.accel_mps2), samples.newest_frame_s, t1 - t0, t2 - t1)

    def _latch(self, reason: Reason, now_s: float) -> None:
        """Set ``reason`` for one window from now (the window then holds no bad sample)."""
        self._latched_until[reason] = max(self._latched_until.get(reason, -math.inf),
                                          now_s + self.window_s)

    def _push(self, samples: ImuSamples) -> None:
        n = len(samples.accel_mps2)
        if n:
            self.features.push(samples.accel_mps2, samples.rate_radps)
            self.last_accel_mps2 = samples.accel_mps2[-1]  # read by the API's live view
            self._sample_index += n
            self.counters.samples += n
            self.counters.samples_filled += samples.filled

    def _predict(self, speed_mps: float) -> tuple[np.ndarray, float | None, bool]:
        maps, energy = self.features.maps(speed_mps)
        speed = np.array([speed_mps], dtype=np.float32)
        gate = None
        self.last_inputs = (maps, speed, energy)  # for a shadow model, off the critical path
        if self._has_gate:
            y, g = self.runner.predict_with_gate(maps, speed, energy)
            gate = min(max(float(g[0]), 0.0), 1.0)
        else:
            y = self.runner.predict(maps, speed, energy)
        self.last_y = np.asarray(y[0], dtype=np.float64)  # model space, for online scoring
        db, clamped = energy_db_of(self.last_y.tolist())
        return np.array(db).reshape(3, 4), gate, clamped


#: Each output's feature-unit scale², heave, pitch, roll × bands: model space to SI.
_FEATURE_SCALE_SQ = tuple(float(s * s) for s in MODE_FEATURE_SCALE for _ in BANDS)


def energy_db_of(y_model: list[float]) -> tuple[list[float], bool]:
    """dB of the 12 model-space outputs (10·log10 of :func:`from_model_space`) clamped to
    the frames' range, and whether any was clamped. Zero energy (-inf dB) and nan read
    DB_MIN and count as clamped. Plain Python: on 12 values numpy's per-call overhead is
    most of the cost."""
    out, clamped = [], False
    for y, scale_sq in zip(y_model, _FEATURE_SCALE_SQ, strict=True):
        db = _db(y, scale_sq)
        value = DB_MIN if db != db else min(max(db, DB_MIN), DB_MAX)
        clamped |= value != db
        out.append(value)
    return out, clamped


def _db(y_model: float, scale_sq: float) -> float:
    if y_model != y_model:
        return math.nan
    if y_model <= 0.0:  # from_model_space clips the model's output at 0: zero energy
        return -math.inf
    try:
        energy = math.expm1(y_model)
    except OverflowError:
        return math.inf
    return 10.0 * math.log10(energy / scale_sq)
