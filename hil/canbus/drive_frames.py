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

from hil.canbus.bus_facts import (
    ACCEL_SIGNALS,
    IMU_ACCEL_MESSAGE,
    IMU_RATE_MESSAGE,
    INPUT_MESSAGES,
    RATE_SIGNALS,
    TRAVEL_MESSAGE,
    TRAVEL_SIGNALS,
    WHEEL_MESSAGE,
    WHEEL_SIGNALS,
)
from hil.canbus.codec import Codec, Decoded, Packer
from hil.drive import DriveRecord
from hil.errors import InputFileError
from hil.units import DEG_PER_RAD


def samples_per_frame(codec: Codec, name: str, sample_rate_hz: float) -> int:
    """How many drive samples one period of message ``name`` spans (a whole number)."""
    period_s = codec.contract.message(name).cycle_time_s
    step = round(period_s * sample_rate_hz)
    if step < 1 or abs(step - period_s * sample_rate_hz) > 1e-6:
        raise InputFileError(
            f"{name} is sent every {period_s * 1e3:g} ms, not a whole number of samples at "
            f"{sample_rate_hz:g} Hz")
    return step


#: The drive record extra a simulated drive keeps the dampers' deflection in (metres).
TRAVEL_EXTRA = "suspension_travel_m"


def sensor_frames(record: DriveRecord, codec: Codec, *, start_s: float = 0.0,
                  travel: bool = False) -> Iterator[can.Message]:
    """The drive's sensor traffic, frame by frame, in time order. With ``travel``, also the
    dampers' SuspensionTravel frames, from a simulated drive's deflection (a record without
    it is an error: PVS drives have no travel sensors)."""
    fs = record.sample_rate_hz
    imu_step = samples_per_frame(codec, IMU_ACCEL_MESSAGE, fs)
    wheel_step = samples_per_frame(codec, WHEEL_MESSAGE, fs)
    packer = Packer(codec)
    accel = record.imu_accel_mps2
    rate_dps = record.imu_rate_radps * DEG_PER_RAD
    wheels = record.wheel_speed_mps
    travel_t_s, travel_mm = (travel_samples(record, codec) if travel
                             else (np.zeros(0), np.zeros((0, 4))))
    k = 0
    eps_s = 0.25 / fs
    for i in range(0, len(record.time_s), imu_step):
        t_drive = float(record.time_s[i])
        t_s = start_s + t_drive
        while k < len(travel_t_s) and travel_t_s[k] < t_drive - eps_s:  # between IMU samples
            yield _travel_frame(packer, travel_mm[k], start_s + float(travel_t_s[k]))
            k += 1
        yield packer.pack(IMU_ACCEL_MESSAGE,
                          dict(zip(ACCEL_SIGNALS, accel[i].tolist(), strict=True)),
                          timestamp=t_s, saturate=True).message
        yield packer.pack(IMU_RATE_MESSAGE,
                          dict(zip(RATE_SIGNALS, rate_dps[i].tolist(), strict=True)),
                          timestamp=t_s, saturate=True).message
        if i % wheel_step == 0:
            yield packer.pack(WHEEL_MESSAGE,
                              dict(zip(WHEEL_SIGNALS, wheels[i].tolist(), strict=True)),
                              timestamp=t_s, saturate=True).message
        if k < len(travel_t_s) and abs(travel_t_s[k] - t_drive) <= eps_s:
            yield _travel_frame(packer, travel_mm[k], t_s)
            k += 1
    for j in range(k, len(travel_t_s)):
        yield _travel_frame(packer, travel_mm[j], start_s + float(travel_t_s[j]))


def travel_samples(record: DriveRecord, codec: Codec) -> tuple[np.ndarray, np.ndarray]:
    """SuspensionTravel's send times (drive time, every DBC period from 0 to the last sample)
    and the deflection then (mm, linearly interpolated between the drive's samples: the
    period need not be a whole number of them)."""
    if TRAVEL_EXTRA not in record.extras:
        raise InputFileError(f"this drive has no suspension travel ({TRAVEL_EXTRA}); "
                             "only simulated drives do")
    period_s = codec.contract.message(TRAVEL_MESSAGE).cycle_time_s
    t_drive = np.asarray(record.time_s, dtype=np.float64)
    n = int(np.floor((t_drive[-1] - t_drive[0]) / period_s + 1e-9)) + 1 if len(t_drive) else 0
    times = t_drive[0] + period_s * np.arange(n) if n else np.zeros(0)
    deflection_mm = np.asarray(record.extras[TRAVEL_EXTRA], dtype=np.float64) * 1e3
    return times, np.column_stack([np.interp(times, t_drive, deflection_mm[:, w])
                                   for w in range(deflection_mm.shape[1])])


def _travel_frame(packer: Packer, travel_mm: np.ndarray, t_s: float) -> can.Message:
    return packer.pack(TRAVEL_MESSAGE, dict(zip(TRAVEL_SIGNALS, travel_mm.tolist(), strict=True)),
                       timestamp=t_s, saturate=True).message


def decoded_signals(messages: list[can.Message], codec: Codec
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What a receiver of ``messages`` gets, as arrays: IMU specific force (n, 3) m/s²,
    angular rate (n, 3) rad/s, wheel speeds (m, 4) m/s, with the bus's quantisation.
    Every frame must decode (this is for traffic made by :func:`sensor_frames`)."""
    columns: dict[str, list[list[float]]] = {n: [] for n in INPUT_MESSAGES}
    order = dict(zip(INPUT_MESSAGES, (ACCEL_SIGNALS, RATE_SIGNALS, WHEEL_SIGNALS), strict=True))
    for msg in messages:
        decoded = codec.decode(msg)
        if not isinstance(decoded, Decoded):
            raise ValueError(f"frame 0x{msg.arbitration_id:03X} does not decode: {decoded}")
        if decoded.name in columns:
            columns[decoded.name].append(
                [decoded.values.get(s, float("nan")) for s in order[decoded.name]])
    return (np.array(columns[IMU_ACCEL_MESSAGE]),
            np.array(columns[IMU_RATE_MESSAGE]) / DEG_PER_RAD,
            np.array(columns[WHEEL_MESSAGE]))
