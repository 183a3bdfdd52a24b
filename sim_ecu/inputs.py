"""The damper ECU's receive side: IMU, wheel speeds and the predictor's frames, decoded,
E2E-checked and stored; and the health the mode logic needs.

One listener (decode and store only) on one :class:`FrameReceiver`, which checks every
protected stream's CRC and alive counter. IMU and wheel-speed frames go to time-stamped
rings through the daemon's own input listener (:mod:`hil.node.inputs`). A prediction is the
set PredHeave, PredPitch, PredRoll and PredStatus of one daemon cycle (one alive counter);
it counts as valid only when all four arrived intact and PredStatus says PredValid = 1.
SuspensionTravel keeps its two newest frames, from which the controller takes the dampers'
relative velocity.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np

from hil.canbus.bus_facts import (
    BANDS,
    GATE_LEVEL_SIGNAL,
    HORIZON_SIGNAL,
    IMU_MESSAGES,
    PRED_STATUS_MESSAGE,
    PRED_VALID_SIGNAL,
    PREDICTION_MESSAGES,
    TRAVEL_MESSAGE,
    TRAVEL_SIGNALS,
    WHEEL_MESSAGE,
    band_signal,
)
from hil.canbus.codec import Decoded, Rejected
from hil.canbus.receiver import FrameReceiver
from hil.clock import Clock
from hil.node.inputs import InputListener, InputSnapshot, InputStore, rejected_message
from sim_ecu.modes import InputHealth

PREDICTOR_MESSAGES = (*PREDICTION_MESSAGES, PRED_STATUS_MESSAGE)


@dataclass(frozen=True, slots=True)
class TravelSample:
    frame_time_s: float  # the frame's timestamp (the kernel's receive time on SocketCAN)
    received_s: float  # on the ECU's clock
    travel_m: np.ndarray  # (4,) FL, FR, RL, RR, extension positive; NaN = not available


@dataclass(frozen=True)
class Prediction:
    received_s: float
    energy_db: np.ndarray  # (3, 4) heave/pitch/roll x bands
    gate: float | None
    horizon_ms: float


@dataclass(frozen=True)
class EcuInputs:
    """One control cycle's inputs (:meth:`EcuListener.take`)."""

    imu: InputSnapshot  # the IMU and wheel frames since the previous cycle
    health: InputHealth
    prediction: Prediction | None  # the newest valid one
    travel: tuple[TravelSample, ...]  # the newest two, oldest first


class EcuListener(can.Listener):
    def __init__(self, receiver: FrameReceiver, clock: Clock, store: InputStore | None = None,
                 wall: Callable[[], float] = time.time, frame_timestamps: bool = True) -> None:
        self.receiver = receiver
        self.clock = clock
        # The daemon's input listener stores the IMU and wheel frames and records faults.
        self.inputs = InputListener(receiver, store or InputStore(), clock, wall=wall,
                                    frame_timestamps=frame_timestamps)
        self.store = self.inputs.store
        self.latest: Prediction | None = None
        self.last_prediction_e2e_error_s: float | None = None
        self.last_imu_e2e_error_s: float | None = None
        self.prediction_says_invalid = True
        self.travel: deque[TravelSample] = deque(maxlen=2)
        self.last_travel_e2e_error_s: float | None = None
        self.predictions_valid = 0
        self.predictions_invalid = 0
        self._cycle: dict[str, Decoded] = {}  # this counter's prediction frames so far

    def on_message_received(self, msg: can.Message) -> None:
        now_s = self.clock.now()
        result = self.inputs.handle(msg, now_s)
        if isinstance(result, Rejected):
            name = rejected_message(self.receiver, msg, result)
            if name in PREDICTOR_MESSAGES:
                self.last_prediction_e2e_error_s = now_s
                self._cycle.clear()  # this cycle's prediction is incomplete
            elif name in IMU_MESSAGES:
                self.last_imu_e2e_error_s = now_s
            elif name == TRAVEL_MESSAGE:
                self.last_travel_e2e_error_s = now_s
        elif result.name in PREDICTOR_MESSAGES:
            self._prediction_frame(result, now_s)
        elif result.name == TRAVEL_MESSAGE:
            mm = [result.values.get(s, float("nan")) for s in TRAVEL_SIGNALS]
            self.travel.append(TravelSample(result.timestamp, now_s, np.array(mm) * 1e-3))

    def _prediction_frame(self, frame: Decoded, now_s: float) -> None:
        if any(f.counter != frame.counter for f in self._cycle.values()):
            self._cycle.clear()  # a new cycle began before the last one was complete
        self._cycle[frame.name] = frame
        if frame.name != PRED_STATUS_MESSAGE:
            return
        status, parts = frame, self._cycle
        self._cycle = {}
        complete = all(n in parts for n in PREDICTION_MESSAGES)
        valid = status.values.get(PRED_VALID_SIGNAL) == 1.0
        self.prediction_says_invalid = not valid
        if not (valid and complete):
            self.predictions_invalid += 1
            return
        try:
            energy = np.array([[parts[m].values[band_signal(m, b)] for b in range(len(BANDS))]
                               for m in PREDICTION_MESSAGES])
        except KeyError:  # a band at SNA although PredValid = 1: not usable
            self.prediction_says_invalid = True
            self.predictions_invalid += 1
            return
        self.latest = Prediction(now_s, energy, status.values.get(GATE_LEVEL_SIGNAL),
                                 status.values.get(HORIZON_SIGNAL, float("nan")))
        self.predictions_valid += 1

    def take(self) -> EcuInputs:
        """Everything the controller needs for the cycle that starts now."""
        return EcuInputs(self.store.take(), self.health(), self.latest, tuple(self.travel))

    def health(self) -> InputHealth:
        """The inputs' health as of now, for :meth:`sim_ecu.modes.ModeManager.step`."""
        imu = [self.store.rings[n].latest() for n in IMU_MESSAGES]
        wheel = self.store.rings[WHEEL_MESSAGE].latest()
        return InputHealth(
            last_valid_prediction_s=None if self.latest is None else self.latest.received_s,
            last_prediction_e2e_error_s=self.last_prediction_e2e_error_s,
            prediction_says_invalid=self.prediction_says_invalid,
            last_imu_s=None if None in imu else min(t for t, _ in imu),
            last_imu_e2e_error_s=self.last_imu_e2e_error_s,
            last_wheel_s=None if wheel is None else wheel[0],
            last_travel_s=self.travel[-1].received_s if self.travel else None,
            last_travel_e2e_error_s=self.last_travel_e2e_error_s,
        )
