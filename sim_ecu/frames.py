"""The ECU's frames: DamperCmd (four coil currents) every cycle, DamperStatus (mode, fault
bits, a modulo-256 count of mode transitions) at its DBC period."""

from __future__ import annotations

import can
import numpy as np

from hil.canbus.bus_facts import (
    CURRENT_SIGNALS,
    DAMPER_CMD_MESSAGE,
    DAMPER_MODE_SIGNAL,
    DAMPER_STATUS_MESSAGE,
    MODE_TRANSITIONS_SIGNAL,
    DamperMode,
    FaultBit,
)
from hil.canbus.codec import Codec, Packer


class EcuEncoder:
    def __init__(self, codec: Codec) -> None:
        self.packer = Packer(codec)

    def command(self, currents_a: np.ndarray) -> can.Message:
        values = dict(zip(CURRENT_SIGNALS, (float(i) for i in currents_a), strict=True))
        return self.packer.pack(DAMPER_CMD_MESSAGE, values, saturate=True).message

    def status(self, mode: DamperMode, faults: frozenset[FaultBit], transitions: int
               ) -> can.Message:
        values = {bit.value: float(bit in faults) for bit in FaultBit}
        values.update({DAMPER_MODE_SIGNAL: float(int(mode)),
                       MODE_TRANSITIONS_SIGNAL: float(transitions % 256)})
        return self.packer.pack(DAMPER_STATUS_MESSAGE, values, saturate=True).message
