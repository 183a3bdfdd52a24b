"""The daemon's loop: one thread owns the bus (:class:`~hil.canbus.link.BusLink`, which says
why one thread and not a ``can.Notifier``), receives until each deadline, then runs the cycle
and sends its frames. The listener only decodes and stores; the cycle (``Predictor.step``)
does no I/O; with a :class:`~hil.clock.ManualClock` and a recorded bus it replays
deterministically.

Deadlines come from a :class:`~hil.ratekeeper.RateKeeper` (``start + k·period``); a cycle
that overruns the next deadline makes the keeper skip, and count, every deadline already
passed. A failing bus is reported and counted; the loop keeps cycling (its inputs go stale,
so its status frames say so once sends work again) and the link reopens the bus every
``reconnect_interval_s`` until it works.
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from hil.blas import one_blas_thread
from hil.canbus.bus_facts import (
    ACCEL_SIGNALS,
    IMU_ACCEL_MESSAGE,
    IMU_RATE_MESSAGE,
    INPUT_MESSAGES,
    PRED_HEARTBEAT_MESSAGE,
    RATE_SIGNALS,
    REASON_PREFIX,
    WHEEL_MESSAGE,
    PredictorState,
    Reason,
    check_contract,
)
from hil.canbus.codec import Codec
from hil.canbus.contract import BusContract, load_contract
from hil.canbus.factory import kernel_filters, make_bus
from hil.canbus.link import BusLink, run_cycles
from hil.canbus.receiver import FrameReceiver
from hil.clock import Clock, MonotonicClock
from hil.errors import HilError
from hil.model.runner import ModelRunner
from hil.node.inputs import InputListener, InputStore
from hil.ratekeeper import RateKeeper
from hil.slackgc import SlackCollector
from hil.units import DEG_PER_RAD
from service.config import DaemonConfig
from service.frames import OutputEncoder
from service.latency import RecentLatencies, StageLatencies
from service.model_swap import LoadedModel, ModelRejected, ModelSlot, onnx_sha256
from service.predictor import CycleOutput, Predictor, StepConfig
from service.scoring import OnlineScorer, ScoreConfig
from service.shadow import ShadowRunner

log = logging.getLogger("hil.run")

HORIZON_S = 0.5  # the targets' horizon (hil.spectral.targets.future_band_energy)
#: Phase lock: cycles whose input age is looked at, and the slack before a re-anchor.
PHASE_WINDOW_CYCLES = 10
PHASE_HYSTERESIS_S = 0.2e-3


def open_runner(config: DaemonConfig) -> ModelRunner:
    """The model the daemon runs; one-line errors for a card it cannot run."""
    from hil.model.bundled import default_model_card

    card = Path(config.model) if config.model else default_model_card()
    runner = ModelRunner(card, backend=config.backend, threads=config.threads)
    if runner.input_kind != "cwt":
        raise HilError(f"{card}: a {runner.card['network']['kind']} model takes raw windows; "
                       "the daemon runs models on CWT maps (pigcnn)")
    return runner


def model_version(runner: ModelRunner) -> int:
    """ModelVersion of PredStatus: the first byte of the model file's SHA-256."""
    digest = (runner.card.get("onnx") or {}).get("sha256") or runner.card["weights_sha256"]
    return int(digest[:2], 16)


def step_config(config: DaemonConfig, contract: BusContract, *, degraded: bool) -> StepConfig:
    """The cycle's limits: the daemon's config, and the DBC for what it leaves open (the
    IMU's full scale is the range of its signals)."""
    # A sample within one bus LSB of full scale is at it (the sensor's rail, quantised).
    accel_sig = contract.cantools_message(IMU_ACCEL_MESSAGE).get_signal_by_name(ACCEL_SIGNALS[0])
    rate_sig = contract.cantools_message(IMU_RATE_MESSAGE).get_signal_by_name(RATE_SIGNALS[0])
    accel = (config.accel_full_scale_mps2 or _range_max(accel_sig)) - accel_sig.scale
    rate_dps = (config.rate_full_scale_dps or _range_max(rate_sig)) - rate_sig.scale
    return StepConfig(imu_gap_limit_s=config.imu_gap_limit_ms * 1e-3,
                      wheel_timeout_s=config.wheel_timeout_ms * 1e-3, degraded=degraded,
                      stuck_limit_s=config.stuck_limit_ms * 1e-3,
                      stuck_axis_limit_s=config.stuck_axis_limit_ms * 1e-3,
                      accel_full_scale_mps2=accel, rate_full_scale_radps=rate_dps / DEG_PER_RAD,
                      rate_tolerance=config.rate_tolerance,
                      wheel_period_s=contract.message(WHEEL_MESSAGE).cycle_time_s)


def _range_max(signal) -> float:  # type: ignore[no-untyped-def]
    return float(min(abs(signal.minimum), abs(signal.maximum)))


def read_messages(config: DaemonConfig) -> tuple[str, ...] | None:
    """The messages the daemon's bus passes to it (its kernel filters); None: every frame."""
    return INPUT_MESSAGES if config.kernel_filters else None


def bus_factory(config: DaemonConfig, contract: BusContract) -> Callable[[], can.BusABC]:
    reads = read_messages(config)
    filters = None if reads is None else kernel_filters(contract, reads)
    return lambda: make_bus(config.interface, config.channel, can_filters=filters)


@dataclass
class SwapRecord:
    """A model swap as the cycle saw it: which cycle, how late it started after its
    deadline, how long it took (start to its frames sent) and its new model's first
    inference, and the missed-deadline count before it and after it."""

    cycle: int
    model: str
    source: str
    start_lag_s: float
    cycle_s: float
    inference_s: float
    missed_before: int
    missed_after: int | None = None

    @property
    def missed(self) -> int:
        """Deadlines missed by the swap cycle (0 until the next cycle has counted them)."""
        return 0 if self.missed_after is None else self.missed_after - self.missed_before


class Daemon:
    def __init__(self, config: DaemonConfig, runner: ModelRunner, *,
                 open_bus: Callable[[], can.BusABC] | None = None,
                 clock: Clock | None = None, contract: BusContract | None = None,
                 timer: Callable[[], float] = time.perf_counter,
                 wall: Callable[[], float] = time.time, history: int = 1000,
                 model_dir: Path | None = None) -> None:
        self.config = config
        self.contract = contract or load_contract(config.dbc)
        check_contract(self.contract)
        self.clock = clock or MonotonicClock()
        self.timer = timer
        self.runner = runner
        fs = runner.features.sample_rate_hz
        imu_hz = self.contract.message(IMU_ACCEL_MESSAGE).rate_hz
        if abs(fs - imu_hz) > 1e-6:
            raise HilError(f"the model samples at {fs:g} Hz but the DBC's IMU sends at "
                           f"{imu_hz:g} Hz; they must be equal")
        self.codec = Codec(self.contract)
        self.receiver = FrameReceiver(self.codec)
        rates = {n: self.contract.message(n).rate_hz for n in INPUT_MESSAGES}
        self.store = InputStore(rates_hz=rates)
        self.listener = InputListener(self.receiver, self.store, self.clock, wall=wall,
                                      frame_timestamps=config.frame_timestamps)
        self.predictor = Predictor(runner, step_config(config, self.contract,
                                                       degraded=runner.backend != "onnxruntime"),
                                   timer=timer)
        self.encoder = OutputEncoder(self.codec, model_version(runner), HORIZON_S * 1e3)
        # Uploads: the config's limits; kept in model_dir (hil run: api_model_dir), or in a
        # temporary folder when it is None (daemons of tests and benches).
        self.models = ModelSlot(LoadedModel(runner, runner.card_path, onnx_sha256(runner),
                                            wall(), "start"), store_dir=model_dir,
                                max_upload_bytes=int(config.api_max_upload_mb * 1024 * 1024),
                                keep_uploads=config.api_keep_models)
        self.link = BusLink(open_bus or bus_factory(config, self.contract), self.clock,
                            self.listener.on_message_received, self.contract,
                            channel=config.channel,
                            reconnect_interval_s=config.reconnect_interval_s, logger=log)
        self.bus_health = self.link.health
        self.frames_sent = self.link.sent
        self.latency = StageLatencies()
        self.latency_recent = RecentLatencies()
        self.recent: deque[CycleOutput] = deque(maxlen=history)
        self.keeper: RateKeeper | None = None
        self.started = threading.Event()
        self._heartbeat_every = max(1, round(
            self.contract.message(PRED_HEARTBEAT_MESSAGE).cycle_time_s / config.cycle_s))
        self._start_s = 0.0
        self._newest_frame_s: float | None = None  # the newest input sample used so far
        self._ever_valid = False
        self._ages_s: deque[float] = deque(maxlen=PHASE_WINDOW_CYCLES)
        self.phase_shifts = 0
        self.last_cycle_s: float | None = None  # when the last cycle ended (daemon clock)
        self.swap_log: list[SwapRecord] = []
        self.collector = SlackCollector()  # the process's garbage collection, in the slack
        self.scorer = OnlineScorer(runner.features, config.cycle_s, ScoreConfig(
            window_s=config.score_window_s, drift_min_r=config.drift_min_r))
        self._restarts_seen = 0
        #: The shadow model, replaced by the cycle thread from this one-slot inbox (None in
        #: it: no shadow), so the scorer is only ever touched on the cycle thread.
        self.shadow: ShadowRunner | None = None
        self._shadow_inbox: deque[ShadowRunner | None] = deque(maxlen=1)
        self._blas: Any = None  # the BLAS thread limit while running

    @property
    def start_s(self) -> float:
        return self._start_s

    @property
    def newest_frame_s(self) -> float | None:
        """When the newest input sample used so far reached the kernel (daemon clock)."""
        return self._newest_frame_s

    # ------------------------------------------------------------------ loop
    def start(self) -> None:
        """Open the bus and start the deadline grid (``run`` does this; a lockstep driver
        calls it, then :meth:`cycle` at each deadline, then :meth:`finish`)."""
        self.link.open()  # a bus that cannot open at start is the user's error
        self._blas = one_blas_thread()  # small products, no thread hand-overs (hil.blas)
        # Everything allocated so far (modules, the DBC, the model) lives as long as the
        # process: keep it out of the garbage collector's full passes, which otherwise
        # scan it all and stall a cycle for tens of milliseconds.
        gc.collect()
        gc.freeze()
        self._start_s = self.clock.now()
        self.keeper = RateKeeper(self.config.cycle_s, self.clock)
        self.started.set()

    def run(self, stop: threading.Event | None = None) -> int:
        """Cycle until ``stop`` is set or ``duration_s`` has passed, then send the final
        frames; return 0."""
        return run_cycles(self, stop or threading.Event(), duration_s=self.config.duration_s,
                          status_every_s=self.config.status_every_s, logger=log,
                          collector=self.collector)

    def finish(self) -> None:
        """The final invalid prediction and the Stopping heartbeat; close the bus."""
        try:
            self._send_final()
        finally:
            self.link.close()
            if self._blas is not None:
                self._blas.restore_original_limits()
                self._blas = None
            if self.shadow is not None:
                self.shadow.stop(wait=False)

    def cycle(self) -> None:
        """One control cycle at the clock's now: step, encode, send."""
        start_s = self.clock.now()
        t_start = self.timer()
        if self.swap_log and self.swap_log[-1].missed_after is None and self.keeper:
            self.swap_log[-1].missed_after = self.keeper.missed_total
        swapped = self.models.take()  # a validated model, handed over between two cycles
        if swapped is not None:
            self._use(swapped)
        if self._shadow_inbox:
            self._take_shadow(self._shadow_inbox.popleft())
        out = self.predictor.step(start_s, self.store.take())
        self.recent.append(out)
        self._ever_valid |= out.valid
        if out.newest_frame_s is not None:
            self._newest_frame_s = out.newest_frame_s
            self._lock_phase(start_s - out.newest_frame_s)
        t0 = self.timer()
        frames = self.encoder.cycle_frames(out.valid, out.reasons, out.energy_db, out.gate,
                                           self.predictor.aligner.last_counter)
        cycles = self.predictor.counters.cycles
        if cycles % self._heartbeat_every == 1 or self._heartbeat_every == 1:
            frames.append(self.encoder.heartbeat(self._state(out), start_s - self._start_s))
        t1 = self.timer()
        sent = self.link.send(frames)
        t2 = self.timer()
        end_s = self.clock.now()
        stages = {"feature": out.feature_s, "encode": t1 - t0, "send": t2 - t1}
        if out.valid:
            stages["inference"] = out.inference_s
            if sent and self._newest_frame_s is not None:
                stages["input_age"] = start_s - self._newest_frame_s
                stages["end_to_end"] = end_s - self._newest_frame_s
        self.latency.record(**stages)
        self.latency_recent.record(end_s, **stages)
        self._score(out)
        if self.shadow is not None and out.valid and self.predictor.last_inputs is not None:
            self.shadow.offer(out.newest_sample, out.now_s, self.predictor.last_inputs)
        if swapped is not None:
            self.swap_log.append(SwapRecord(
                self.predictor.counters.cycles, swapped.sha256[:12], swapped.source,
                start_s - self.keeper.deadline_s if self.keeper else 0.0,
                self.timer() - t_start, out.inference_s,
                self.keeper.missed_total if self.keeper else 0))
        self.last_cycle_s = end_s

    def _score(self, out: CycleOutput) -> None:
        """Feed the online scorer (after the frames are sent: off the critical path)."""
        p = self.predictor
        if p.counters.window_restarts != self._restarts_seen:
            self._restarts_seen = p.counters.window_restarts
            self.scorer.reset()
        if out.samples_new and p.features.ready and out.newest_sample >= 0:
            n = min(out.samples_new, p.features.span_samples)
            self.scorer.push_band_power(out.newest_sample, p.features.band_power_newest(n))
        if out.valid and p.last_y is not None:
            self.scorer.add_prediction(out.newest_sample, out.now_s, p.last_y)
        if self.shadow is not None:
            results = self.shadow.results
            while results:
                k, t_s, y = results.popleft()
                self.scorer.add_prediction(k, t_s, y, label="shadow")
        self.scorer.mature()

    # ---------------------------------------------------------------- shadow
    def set_shadow(self, model: LoadedModel | None) -> ShadowRunner | None:
        """Run ``model`` as the shadow from the next cycle on (None: stop the shadow); any
        thread."""
        runner = ShadowRunner(model) if model is not None else None
        self._shadow_inbox.append(runner)
        return runner

    def _take_shadow(self, runner: ShadowRunner | None) -> None:
        if self.shadow is not None:
            self.shadow.stop(wait=False)
        self.shadow = runner
        self.scorer.forget("shadow")

    def promote_shadow(self, max_p99_s: float, min_runs: int = 100) -> LoadedModel:
        """Queue the shadow as the next active model, unless its latency does not fit."""
        shadow = self.shadow
        if shadow is None:
            raise ModelRejected("no shadow model is running")
        lat = shadow.latency
        if lat.count < min_runs:
            raise ModelRejected(f"the shadow has run {lat.count} times; promotion needs "
                                f"{min_runs} to judge its latency")
        p99 = lat.percentile(99)
        if p99 > max_p99_s:
            raise ModelRejected(f"the shadow's p99 latency {p99 * 1e3:.2f} ms does not fit the "
                                f"budget of {max_p99_s * 1e3:.2f} ms")
        model = shadow.model
        self.models.request(LoadedModel(model.runner, model.card_path, model.sha256,
                                        time.time(), "promoted", p99))
        self.set_shadow(None)
        return model

    def _use(self, model: LoadedModel) -> None:
        self.runner = model.runner
        self.predictor.use_runner(model.runner)
        self.encoder.model_version = model_version(model.runner) % 256
        self.scorer.forget("active")  # the online score is the running model's own

    def _lock_phase(self, age_s: float) -> None:
        """Move the next deadlines earlier when even the freshest of the last cycles' inputs
        was older than the margin (by less than an IMU period): the IMU's clock, not ours,
        then sets the phase. Only ever earlier, and by less than an IMU period, so the
        cycle rate is kept."""
        if not self.config.phase_lock or self.keeper is None:
            return
        self._ages_s.append(age_s)
        if len(self._ages_s) < PHASE_WINDOW_CYCLES:
            return
        lead_s = min(self._ages_s) - self.config.phase_lock_margin_ms * 1e-3
        imu_period_s = self.contract.message(IMU_ACCEL_MESSAGE).cycle_time_s
        # An age beyond an IMU period is not a phase (a gap, or timestamps on another clock).
        if PHASE_HYSTERESIS_S < lead_s < imu_period_s:
            self.keeper.shift(-lead_s)
            self.phase_shifts += 1
            self._ages_s.clear()

    def _state(self, out: CycleOutput) -> int:
        if out.valid:
            return PredictorState.DEGRADED if self.runner.backend != "onnxruntime" \
                else PredictorState.RUNNING
        return PredictorState.DEGRADED if self._ever_valid else PredictorState.STARTING

    def _send_final(self) -> None:
        """The last PredStatus says why it is invalid (Stopping); the heartbeat too."""
        frames = self.encoder.cycle_frames(False, frozenset({Reason.STOPPING}), None, None)
        frames.append(self.encoder.heartbeat(PredictorState.STOPPING,
                                             self.clock.now() - self._start_s))
        self.link.send(frames)

    # -------------------------------------------------------------- reports
    def status_line(self) -> str:
        c = self.predictor.counters
        keeper = self.keeper
        e2e = self.latency.stages["end_to_end"]
        t_s = self.clock.now() - self._start_s
        valid = 100.0 * c.valid_cycles / c.cycles if c.cycles else 0.0
        last = self.recent[-1] if self.recent else None
        why = ",".join(sorted(r.value.removeprefix(REASON_PREFIX) for r in last.reasons)) \
            if last else "-"
        bus = "up" if self.bus_health.up else "DOWN"
        return (f"t={t_s:7.1f}s cycles={c.cycles} missed={keeper.missed_total if keeper else 0}"
                f" valid={valid:5.1f}% now={'valid' if last and last.valid else 'invalid'}"
                f"({why or '-'}) faults={sum(c.faults.values())} bus={bus}"
                f" e2e_p50={e2e.percentile(50) * 1e3:.3f}ms")

    def summary(self) -> str:
        c = self.predictor.counters
        keeper = self.keeper
        lines = [
            f"cycles {c.cycles} of {self.config.cycle_ms:g} ms, missed deadlines "
            f"{keeper.missed_total if keeper else 0}, valid {c.valid_cycles}",
            f"IMU samples {c.samples} ({c.samples_filled} interpolated), window restarts "
            f"{c.window_restarts}, phase re-anchors {self.phase_shifts}",
            "frames stored: " + _counts(self.store.stored),
            "frames sent: " + _counts(self.frames_sent),
            "input faults: " + _counts(c.faults),
            "other rejects: " + _counts(c.ignored),
            "cycles with reason: " + _counts(c.reasons),
            f"bus: {self.bus_health.outages} outages, {self.bus_health.reopens} reopens, "
            f"errors {_counts(self.bus_health.errors)}",
            "latency per stage:",
            self.latency.table(),
        ]
        return "\n".join(lines)


def _counts(counter: Counter[str]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(counter.items())) or "none"
