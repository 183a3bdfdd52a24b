"""Synthetic traffic for the damper ECU's tests: the sensors, the travel sensors and the
predictor's frames, DBC-encoded with counters and CRCs, with faults on request."""

from __future__ import annotations

import math

import can
import numpy as np

from hil.canbus.bus_facts import ACCEL_SIGNALS, RATE_SIGNALS, TRAVEL_SIGNALS, WHEEL_SIGNALS
from hil.canbus.codec import Codec, Packer
from hil.canbus.contract import load_contract
from service.frames import OutputEncoder

CODEC = Codec(load_contract())
ENERGY_DB = np.array([[-20.0, -30.0, -40.0, -50.0]] * 3)
#: Body heave for the tests that need motion: 2 m/s² at 1.5 Hz, the dampers extending in
#: phase with the body's velocity (so skyhook can push) with 20 mm amplitude.
HEAVE_MPS2, HEAVE_HZ, TRAVEL_MM = 2.0, 1.5, 20.0


def traffic(t_end_s: float, *, predictions_until_s: float = 1e9, imu_until_s: float = 1e9,
            invalid_from_s: float = 1e9, corrupt_at_s: float | None = None,
            energy_db: np.ndarray = ENERGY_DB, motion: bool = False) -> list[can.Message]:
    """IMU every 2 ms, wheels every 10 ms, the daemon's four frames every 10 ms (at +1 ms),
    suspension travel every 5 ms (at +0.5 ms), in time order."""
    sensors, daemon = Packer(CODEC), OutputEncoder(CODEC, 7, 500.0)
    w = 2 * math.pi * HEAVE_HZ
    out = []
    for k in range(round(t_end_s / 0.005)):
        t = k * 0.005 + 0.0005
        # Body velocity -A/w cos(wt); travel in phase with it: -X cos(wt).
        mm = -TRAVEL_MM * math.cos(w * t) if motion else 0.0
        out.append(sensors.pack("SuspensionTravel", dict.fromkeys(TRAVEL_SIGNALS, mm),
                                timestamp=t).message)
    for k in range(round(t_end_s / 0.002)):
        t = k * 0.002
        if t < imu_until_s:
            az = 9.81 + (HEAVE_MPS2 * math.sin(w * t) if motion else 0.0)
            out.append(sensors.pack("ImuAccel", dict.fromkeys(ACCEL_SIGNALS, 0.0) | {
                "AccelZ_mps2": az}, timestamp=t).message)
            out.append(sensors.pack("ImuRate", dict.fromkeys(RATE_SIGNALS, 0.0),
                                    timestamp=t).message)
        if k % 5 == 0:
            out.append(sensors.pack("WheelSpeeds", dict.fromkeys(WHEEL_SIGNALS, 15.0),
                                    timestamp=t).message)
            if t < predictions_until_s:
                valid = t < invalid_from_s
                frames = daemon.cycle_frames(valid, frozenset(), energy_db if valid else None,
                                             0.5)
                for msg in frames:
                    msg.timestamp = t + 0.001
                if corrupt_at_s is not None and abs(t - corrupt_at_s) < 1e-9:
                    data = bytearray(frames[0].data)
                    data[3] ^= 0x10  # PredHeave's payload changes, its CRC does not
                    frames[0] = can.Message(timestamp=frames[0].timestamp,
                                            arbitration_id=frames[0].arbitration_id,
                                            is_extended_id=False, data=bytes(data))
                out.extend(frames)
    return sorted(out, key=lambda m: m.timestamp)
