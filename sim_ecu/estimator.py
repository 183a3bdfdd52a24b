"""Body vertical velocity at the four corners, from the IMU alone: what skyhook feeds back.

The IMU measures specific force and angular rate at its mount point ``r`` (from the sprung
centre of mass, vehicle axes). With the ride model's small-angle kinematics (a corner's
body height is ``z - x·pitch + y·roll``) the vertical velocity of the body at a point
``(x, y)`` is

    v(x, y) = v_imu + (r_x - x)·pitch_rate + (y - r_y)·roll_rate

where ``v_imu`` is the integral of the IMU's vertical specific force less gravity. Gravity,
accelerometer and gyro biases are removed with an exponential mean (time constant
``gravity_window_s``; a boxcar mean would leak a delayed copy of the ride modes into the
estimate, a first-order one only a small quadrature part), and the integral leaks with a
first-order high-pass at ``highpass_hz`` so that what is left of the bias cannot wind it up;
the rate terms go through the same filters so both parts of the sum see the same.

The filters lead in phase (about 9° at 1.5 Hz with the defaults) and lose amplitude below
about twice ``highpass_hz``; the body's ride modes (1–2 Hz) are well above that. On a
simulated Track B run the estimate follows the truth with r = 0.99 and an RMS error of
12–16 % (``tests/test_sim_ecu_estimator.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.units import GRAVITY_MPS2


@dataclass(frozen=True)
class EstimatorConfig:
    corner_x_m: tuple[float, float, float, float]
    corner_y_m: tuple[float, float, float, float]
    imu_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sample_rate_hz: float = 500.0
    highpass_hz: float = 0.15
    gravity_window_s: float = 2.0

    def __post_init__(self) -> None:
        if not (self.sample_rate_hz > 0 and self.highpass_hz > 0 and self.gravity_window_s > 0):
            raise ValueError("sample_rate_hz, highpass_hz and gravity_window_s must be positive")
        if self.highpass_hz >= self.sample_rate_hz / 2:
            raise ValueError("highpass_hz must be below the Nyquist frequency")


class BodyVelocityEstimator:
    """Push IMU samples (vehicle axes, specific force in m/s², rates in rad/s); get the
    body's vertical velocity at the four corners (FL, FR, RL, RR) for each of them."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.config = config
        dt = 1.0 / config.sample_rate_hz
        self._dt = dt
        self._leak = math.exp(-2.0 * math.pi * config.highpass_hz * dt)
        self._mean_gain = 1.0 - math.exp(-dt / config.gravity_window_s)
        rx, ry, _ = config.imu_offset_m
        self._pitch_arm = rx - np.array(config.corner_x_m)  # (4,)
        self._roll_arm = np.array(config.corner_y_m) - ry
        self._arms = list(zip(self._pitch_arm.tolist(), self._roll_arm.tolist(), strict=True))
        self.reset()

    def reset(self) -> None:
        # Plain floats: a cycle pushes a few samples of three values, where numpy's per-call
        # overhead cost more than the arithmetic (the same operations, in the same order).
        self._mean: list[float] | None = None  # slow mean of (f_z - g, pitch rate, roll rate)
        self._v_imu = 0.0
        self._rates_prev = (0.0, 0.0)
        self._rates_hp = (0.0, 0.0)
        self.samples = 0

    def push(self, accel_mps2: np.ndarray, rate_radps: np.ndarray) -> np.ndarray:
        """(n, 3) specific force and (n, 3) rate -> (n, 4) corner velocities (m/s, up)."""
        accel = np.atleast_2d(np.asarray(accel_mps2, dtype=float))
        rate = np.atleast_2d(np.asarray(rate_radps, dtype=float))
        rows = zip((accel[:, 2] - GRAVITY_MPS2).tolist(), rate[:, 1].tolist(),
                   rate[:, 0].tolist(), strict=True)
        out = []
        a, gain, dt = self._leak, self._mean_gain, self._dt
        arms = self._arms
        v_imu, (prev_p, prev_r), (hp_p, hp_r) = self._v_imu, self._rates_prev, self._rates_hp
        mean = self._mean
        for fz, pitch, roll in rows:
            if mean is None:  # start from the first sample: gravity is gone at once
                mean = [fz, pitch, roll]
                prev_p = prev_r = 0.0
            mean[0] += gain * (fz - mean[0])
            mean[1] += gain * (pitch - mean[1])
            mean[2] += gain * (roll - mean[2])
            d_fz, d_p, d_r = fz - mean[0], pitch - mean[1], roll - mean[2]
            self.samples += 1
            # v_imu: a leaky integral, i.e. the integral through s/(s + w_hp) ...
            v_imu = a * v_imu + dt * d_fz
            # ... and the same first-order high-pass on the rates.
            hp_p, hp_r = a * (hp_p + d_p - prev_p), a * (hp_r + d_r - prev_r)
            prev_p, prev_r = d_p, d_r
            out.append([v_imu + pa * hp_p + ra * hp_r for pa, ra in arms])
        self._mean, self._v_imu = mean, v_imu
        self._rates_prev, self._rates_hp = (prev_p, prev_r), (hp_p, hp_r)
        return np.array(out, dtype=float).reshape(len(out), 4)
