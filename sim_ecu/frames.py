"""The ECU's frames: DamperCmd (four coil currents) every cycle, DamperStatus (mode, fault
bits, a modulo-256 count of mode transitions) at its DBC period."""

from __future__ import annotations

import can
import numpy as np

from hil.canbus.codec import Codec, Packer
from hil.drive import WHEELS
from sim_ecu.modes import FAULT_BITS, DamperMode

COMMAND_MESSAGE = "DamperCmd"
DAMPER_STATUS_MESSAGE = "DamperStatus"
CURRENT_SIGNALS = tuple(f"DamperCurrent{w}_A" for w in WHEELS)


class EcuEncoder:
    def __init__(self, codec: Codec) -> None:
        self.packer = Packer(codec)

    def command(self, currents_a: np.ndarray) -> can.Message:
        values = dict(zip(CURRENT_SIGNALS, (float(i) for i in currents_a), strict=True))
        return self.packer.pack(COMMAND_MESSAGE, values, saturate=True).message

    def status(self, mode: DamperMode, faults: frozenset[str], transitions: int
               ) -> can.Message:
        values = {bit: float(bit in faults) for bit in FAULT_BITS}
        values.update(DamperMode=float(int(mode)), ModeTransitions=float(transitions % 256))
        return self.packer.pack(DAMPER_STATUS_MESSAGE, values, saturate=True).message
