"""Sensor models: a body IMU at a mount point, and wheel-speed sensors.

The IMU reads specific force (gravity included, +9.81 m/s² on z at rest) and angular
rate in vehicle axes at its mount point, through a 2nd-order Butterworth low-pass (the
MEMS part's digital low-pass filter), then adds bias and white noise and quantises.
Wheel sensors read the wheel's angular speed times the nominal rolling radius, so a
loaded tyre (smaller effective radius) reads a little fast, as a real one does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hil.iir import butter2_lowpass_sos, sosfilt, sosfilt_steps, sosfilt_zi
from hil.units import DEG_PER_RAD, GRAVITY_MPS2

if TYPE_CHECKING:
    from hil.sim.params import VehicleParams


@dataclass(frozen=True)
class SensorConfig:
    """Defaults: an MPU-9250-class IMU, quantised to the bus contract's resolution."""

    #: Mount point: metres forward of the front axle, left of the centreline, above ground.
    imu_position_m: tuple[float, float, float] = (-1.0, 0.0, 1.3)
    accel_noise_mps2: float = 0.05  # std per sample (~300 µg/√Hz over a 250 Hz band)
    accel_bias_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_noise_dps: float = 0.15
    gyro_bias_dps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_lsb_mps2: float = 0.0025  # ImuAccel resolution in the DBC
    gyro_lsb_dps: float = 0.03125  # ImuRate resolution in the DBC
    bandwidth_hz: float = 100.0  # 0 disables the low-pass
    wheel_speed_noise_mps: float = 0.02
    wheel_speed_lsb_mps: float = 0.01  # WheelSpeeds resolution in the DBC
    #: Share of the tyre's load deflection that shows in the effective rolling radius.
    rolling_radius_deflection_share: float = 1 / 3

    def validate(self) -> None:
        for name in ("accel_noise_mps2", "gyro_noise_dps", "accel_lsb_mps2", "gyro_lsb_dps",
                     "bandwidth_hz", "wheel_speed_noise_mps", "wheel_speed_lsb_mps",
                     "rolling_radius_deflection_share"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"sensors.{name} = {value!r} must be a non-negative number")


def imu_offset_from_cg_m(params: VehicleParams, imu_position_m: tuple[float, float, float]
                         ) -> np.ndarray:
    """The IMU mount (forward of the front axle, left, above ground) from the sprung centre
    of mass (forward, left, up)."""
    x, y, z = imu_position_m
    return np.array([x + params.cg_behind_front_axle_m, y, z - params.cg_height_m])


#: Blocks this short are filtered sample by sample (:func:`hil.iir.sosfilt_steps`):
#: sosfilt's set-up costs ten times the arithmetic of a real-time plant cycle.
SHORT_BLOCK = 8


class StreamingLowpass:
    """Causal 2nd-order Butterworth along axis 0, fed block by block (state carried over),
    started at rest at the first sample's value. Bandwidth 0 passes the signal through.
    Numpy alone (:mod:`hil.iir`): a real-time plant imports no SciPy."""

    def __init__(self, rate_hz: float, bandwidth_hz: float) -> None:
        if bandwidth_hz < 0 or bandwidth_hz >= rate_hz / 2:
            raise ValueError(f"bandwidth {bandwidth_hz:g} Hz must be 0 (off) or below half "
                             f"the {rate_hz:g} Hz rate it is applied at")
        self._sos = butter2_lowpass_sos(bandwidth_hz, rate_hz) if bandwidth_hz else None
        self._zi: np.ndarray | None = None

    def __call__(self, block: np.ndarray) -> np.ndarray:
        if self._sos is None or len(block) == 0:
            return block
        if self._zi is None:
            base = sosfilt_zi(self._sos)  # (sections, 2)
            self._zi = base[:, :, None] * block[0][None, None, :]
        if len(block) <= SHORT_BLOCK:
            return sosfilt_steps(self._sos, block, self._zi)
        out, self._zi = sosfilt(self._sos, block, zi=self._zi)
        return out


def _quantise(x: np.ndarray, lsb: float) -> np.ndarray:
    return np.round(x / lsb) * lsb if lsb > 0 else x


def imu_kinematics(
    *,
    offset_from_cg_m: np.ndarray,
    heave_accel_mps2: np.ndarray,
    pitch_rad: np.ndarray,
    roll_rad: np.ndarray,
    pitch_rate_radps: np.ndarray,
    roll_rate_radps: np.ndarray,
    pitch_accel_radps2: np.ndarray,
    roll_accel_radps2: np.ndarray,
    longitudinal_accel_mps2: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Ideal specific force (N, 3) and angular rate (N, 3) at a point on the sprung body.

    Rigid-body kinematics with small ride angles for the motion and exact trigonometry
    for gravity; the centripetal term of the pitch/roll rates is included.
    """
    rx, ry, rz = offset_from_cg_m
    wx, wy = roll_rate_radps, pitch_rate_radps
    # a_point = a_cg + alpha x r + omega x (omega x r), with omega = (wx, wy, 0).
    ax = longitudinal_accel_mps2 + pitch_accel_radps2 * rz + (wx * wy * ry - wy * wy * rx)
    ay = -roll_accel_radps2 * rz + (wx * wy * rx - wx * wx * ry)
    az = heave_accel_mps2 - pitch_accel_radps2 * rx + roll_accel_radps2 * ry - (wx**2 + wy**2) * rz
    # Gravity's reaction, +g up in the world, seen in body axes (pitch then roll).
    gx = -GRAVITY_MPS2 * np.sin(pitch_rad)
    gy = GRAVITY_MPS2 * np.cos(pitch_rad) * np.sin(roll_rad)
    gz = GRAVITY_MPS2 * np.cos(pitch_rad) * np.cos(roll_rad)
    force = np.column_stack([ax + gx, ay + gy, az + gz])
    rate = np.column_stack([wx, wy, np.zeros_like(wx)])
    return force, rate


def imu_lowpass(
    force_mps2: np.ndarray, rate_radps: np.ndarray, rate_hz: float, config: SensorConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The sensor's analogue/digital low-pass, applied at the simulator's internal rate."""
    if config.bandwidth_hz <= 0:
        return force_mps2, rate_radps
    return (StreamingLowpass(rate_hz, config.bandwidth_hz)(force_mps2),
            StreamingLowpass(rate_hz, config.bandwidth_hz)(rate_radps))


def imu_readout(
    force_mps2: np.ndarray,
    rate_radps: np.ndarray,
    config: SensorConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """What the IMU reports at its output rate: biased, noisy and quantised."""
    force = force_mps2 + np.array(config.accel_bias_mps2)
    force = force + rng.normal(0.0, config.accel_noise_mps2, force.shape)
    rate_dps = rate_radps * DEG_PER_RAD + np.array(config.gyro_bias_dps)
    rate_dps = rate_dps + rng.normal(0.0, config.gyro_noise_dps, rate_dps.shape)
    return (
        _quantise(force, config.accel_lsb_mps2),
        _quantise(rate_dps, config.gyro_lsb_dps) / DEG_PER_RAD,
    )


def measure_wheel_speeds(
    vehicle_speed_mps: np.ndarray,
    tyre_load_change_n: np.ndarray,
    tyre_stiffness_n_per_m: np.ndarray,
    rolling_radius_m: float,
    config: SensorConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """Wheel speeds (N, 4) from the vehicle speed and each tyre's dynamic deflection."""
    deflection_m = tyre_load_change_n / tyre_stiffness_n_per_m
    effective_radius_m = rolling_radius_m - config.rolling_radius_deflection_share * deflection_m
    speed = vehicle_speed_mps[:, None] * rolling_radius_m / effective_radius_m
    speed = speed + rng.normal(0.0, config.wheel_speed_noise_mps, speed.shape)
    return np.maximum(_quantise(speed, config.wheel_speed_lsb_mps), 0.0)
