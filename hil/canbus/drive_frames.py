"""A drive as its sensor nodes would put it on the bus: timed ImuAccel, ImuRate and
WheelSpeeds frames, DBC-encoded with alive counters and CRCs.

The frames come in send order with ``timestamp`` = the drive's time plus ``start_s``; each
message's period is the DBC's cycle time, which must be a whole number of the drive's
samples. Values beyond a signal's range are clamped (as a real sensor saturates).
"""

from __future__ import annotations

from collections.abc import Iterator

import can
import numpy as np

from hil.canbus.codec import Codec, Decoded, Packer
from hil.drive import WHEELS, DriveRecord
from hil.errors import InputFileError
from hil.units import DEG_PER_RAD

IMU_MESSAGES = ("ImuAccel", "ImuRate")
WHEEL_MESSAGE = "WheelSpeeds"
ACCEL_SIGNALS = ("AccelX_mps2", "AccelY_mps2", "AccelZ_mps2")
RATE_SIGNALS = ("RateX_dps", "RateY_dps", "RateZ_dps")
WHEEL_SIGNALS = tuple(f"WheelSpeed{w}_mps" for w in WHEELS)
#: The dampers' position sensors (the closed loop's plant sends them, the ECU reads them).
TRAVEL_MESSAGE = "SuspensionTravel"
TRAVEL_SIGNALS = tuple(f"Travel{w}_mm" for w in WHEELS)


def samples_per_frame(codec: Codec, name: str, sample_rate_hz: float) -> int:
    """How many drive samples one period of message ``name`` spans (a whole number)."""
    period_s = codec.contract.message(name).cycle_time_s
    step = round(period_s * sample_rate_hz)
    if step < 1 or abs(step - period_s * sample_rate_hz) > 1e-6:
        raise InputFileError(
            f"{name} is sent every {period_s * 1e3:g} ms, not a whole number of samples at "
            f"{sample_rate_hz:g} Hz")
    return step


def sensor_frames(record: DriveRecord, codec: Codec, *, start_s: float = 0.0
                  ) -> Iterator[can.Message]:
    """The drive's sensor traffic, frame by frame, in time order."""
    fs = record.sample_rate_hz
    imu_step = samples_per_frame(codec, "ImuAccel", fs)
    wheel_step = samples_per_frame(codec, WHEEL_MESSAGE, fs)
    packer = Packer(codec)
    accel = record.imu_accel_mps2
    rate_dps = record.imu_rate_radps * DEG_PER_RAD
    wheels = record.wheel_speed_mps
    for i in range(0, len(record.time_s), imu_step):
        t_s = start_s + float(record.time_s[i])
        yield packer.pack("ImuAccel", dict(zip(ACCEL_SIGNALS, accel[i].tolist(), strict=True)),
                          timestamp=t_s, saturate=True).message
        yield packer.pack("ImuRate", dict(zip(RATE_SIGNALS, rate_dps[i].tolist(), strict=True)),
                          timestamp=t_s, saturate=True).message
        if i % wheel_step == 0:
            yield packer.pack(WHEEL_MESSAGE,
                              dict(zip(WHEEL_SIGNALS, wheels[i].tolist(), strict=True)),
                              timestamp=t_s, saturate=True).message


def decoded_signals(messages: list[can.Message], codec: Codec
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What a receiver of ``messages`` gets, as arrays: IMU specific force (n, 3) m/s²,
    angular rate (n, 3) rad/s, wheel speeds (m, 4) m/s, with the bus's quantisation.
    Every frame must decode (this is for traffic made by :func:`sensor_frames`)."""
    columns: dict[str, list[list[float]]] = {n: [] for n in (*IMU_MESSAGES, WHEEL_MESSAGE)}
    order = {"ImuAccel": ACCEL_SIGNALS, "ImuRate": RATE_SIGNALS, WHEEL_MESSAGE: WHEEL_SIGNALS}
    for msg in messages:
        decoded = codec.decode(msg)
        if not isinstance(decoded, Decoded):
            raise ValueError(f"frame 0x{msg.arbitration_id:03X} does not decode: {decoded}")
        if decoded.name in columns:
            columns[decoded.name].append(
                [decoded.values.get(s, float("nan")) for s in order[decoded.name]])
    return (np.array(columns["ImuAccel"]), np.array(columns["ImuRate"]) / DEG_PER_RAD,
            np.array(columns[WHEEL_MESSAGE]))
