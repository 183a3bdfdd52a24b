"""Names of the frames and signals that more than one component relies on.

The predictor's output (PredHeave, PredPitch, PredRoll, then PredStatus with the same alive
counter) is read by the damper ECU, the harness and the tools; the damper ECU's modes are
read by the fault monitor. Both nodes and the library take them from here, so no node
imports the other to learn what the bus carries.
"""

from __future__ import annotations

from enum import IntEnum

PREDICTION_MESSAGES = ("PredHeave", "PredPitch", "PredRoll")
PRED_STATUS_MESSAGE = "PredStatus"
PRED_HEARTBEAT_MESSAGE = "PredHeartbeat"
_PREFIX = {"PredHeave": "Heave", "PredPitch": "Pitch", "PredRoll": "Roll"}
BANDS = ("0_3Hz", "3_8Hz", "8_15Hz", "15_20Hz")


def band_signal(message: str, band: int) -> str:
    """``("PredHeave", 1)`` -> ``"Heave_3_8Hz_dB"``."""
    return f"{_PREFIX[message]}_{BANDS[band]}_dB"


class DamperMode(IntEnum):
    """DamperStatus.DamperMode (the DBC's value table)."""

    PASSIVE = 0
    SKYHOOK = 1
    PREVIEW = 2
    FAILSAFE = 3
    HARD_FAULT = 4
