"""A cycle's output as frames: PredHeave, PredPitch, PredRoll, then PredStatus, all with the
same alive counter (one Packer advances them together), and PredHeartbeat every 100 ms."""

from __future__ import annotations

import math

import can

from hil.canbus.bus_facts import (
    BANDS,
    GATE_LEVEL_SIGNAL,
    HORIZON_SIGNAL,
    INPUT_COUNTER_SIGNAL,
    MODEL_VERSION_SIGNAL,
    PRED_HEARTBEAT_MESSAGE,
    PRED_STATUS_MESSAGE,
    PRED_VALID_SIGNAL,
    PREDICTION_MESSAGES,
    PREDICTOR_STATE_SIGNAL,
    UPTIME_SIGNAL,
    PredictorState,
    Reason,
    band_signal,
)
from hil.canbus.codec import Codec, Packer


class OutputEncoder:
    def __init__(self, codec: Codec, model_version: int, horizon_ms: float) -> None:
        self.packer = Packer(codec)
        self.model_version = model_version % 256
        self.horizon_ms = horizon_ms

    def cycle_frames(self, valid: bool, reasons: frozenset[Reason], energy_db,
                     gate: float | None, input_counter: int | None = None) -> list[can.Message]:
        """The four frames of one cycle; ``energy_db`` (3, 4) or None (SNA);
        ``input_counter`` the newest input sample's alive counter (0 before any)."""
        frames = []
        for m, name in enumerate(PREDICTION_MESSAGES):
            values = {band_signal(name, b): (math.nan if energy_db is None
                                             else float(energy_db[m][b]))
                      for b in range(len(BANDS))}
            frames.append(self.packer.pack(name, values, saturate=True).message)
        status = {r.value: float(r in reasons) for r in Reason}
        status.update({PRED_VALID_SIGNAL: float(valid),
                       MODEL_VERSION_SIGNAL: float(self.model_version),
                       GATE_LEVEL_SIGNAL: math.nan if gate is None else gate,
                       HORIZON_SIGNAL: self.horizon_ms,
                       INPUT_COUNTER_SIGNAL: float(input_counter or 0)})
        frames.append(self.packer.pack(PRED_STATUS_MESSAGE, status, saturate=True).message)
        return frames

    def heartbeat(self, state: PredictorState, uptime_s: float) -> can.Message:
        return self.packer.pack(PRED_HEARTBEAT_MESSAGE,
                                {PREDICTOR_STATE_SIGNAL: float(state),
                                 UPTIME_SIGNAL: float(int(uptime_s))},
                                saturate=True).message
