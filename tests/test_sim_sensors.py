"""Sensor models: IMU kinematics and gravity, low-pass, readout noise, wheel speeds.

Axes are ISO 8855 (x forward, y left, z up): a positive pitch angle is nose down, so gravity's
reaction leans onto -x; a positive roll turns y towards z (left side up), so it leans onto +y.
Statistical tolerances: with 20 000 samples the standard deviation of a sample std is
1/sqrt(2N) = 0.5 %, so a 5 % band is 10 sigma yet still catches a wrong unit (deg vs rad) or
a missing/doubled noise term.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hil.sim.sensors import (
    DEG_PER_RAD,
    SensorConfig,
    imu_kinematics,
    imu_lowpass,
    imu_readout,
    measure_wheel_speeds,
)
from hil.units import GRAVITY_MPS2

G = GRAVITY_MPS2


def _kinematics(n: int = 3, offset=(0.0, 0.0, 0.0), **kwargs):
    args = {name: np.zeros(n) for name in (
        "heave_accel_mps2", "pitch_rad", "roll_rad", "pitch_rate_radps", "roll_rate_radps",
        "pitch_accel_radps2", "roll_accel_radps2", "longitudinal_accel_mps2")}
    args.update({k: np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy()
                 for k, v in kwargs.items()})
    return imu_kinematics(offset_from_cg_m=np.array(offset, dtype=float), **args)


def test_at_rest_the_imu_reads_plus_g_and_no_rate():
    force, rate = _kinematics(offset=(1.5, -0.4, 0.7))
    assert force.shape == (3, 3) and rate.shape == (3, 3)
    np.testing.assert_allclose(force, [[0.0, 0.0, 9.80665]] * 3, atol=1e-15)
    np.testing.assert_array_equal(rate, 0.0)


@pytest.mark.parametrize("theta", [-0.2, 0.05, 0.3])
def test_pitch_angle_tilts_gravity_onto_x(theta):
    force, _ = _kinematics(pitch_rad=theta)
    np.testing.assert_allclose(force[0], [-G * math.sin(theta), 0.0, G * math.cos(theta)],
                               atol=1e-12)
    assert np.linalg.norm(force[0]) == pytest.approx(G, rel=1e-12)


@pytest.mark.parametrize("phi", [-0.25, 0.1])
def test_roll_angle_tilts_gravity_onto_y(phi):
    force, _ = _kinematics(roll_rad=phi)
    np.testing.assert_allclose(force[0], [0.0, G * math.sin(phi), G * math.cos(phi)],
                               atol=1e-12)


def test_pitch_and_roll_together_keep_the_magnitude_of_g():
    force, _ = _kinematics(pitch_rad=0.2, roll_rad=-0.3)
    assert np.linalg.norm(force[0]) == pytest.approx(G, rel=1e-12)
    assert force[0, 0] == pytest.approx(-G * math.sin(0.2))


def test_rates_are_roll_and_pitch_rate():
    _, rate = _kinematics(roll_rate_radps=0.3, pitch_rate_radps=-0.2)
    np.testing.assert_array_equal(rate[0], [0.3, -0.2, 0.0])


def test_heave_and_longitudinal_acceleration_add_directly():
    force, _ = _kinematics(heave_accel_mps2=2.0, longitudinal_accel_mps2=-1.5)
    np.testing.assert_allclose(force[0], [-1.5, 0.0, G + 2.0], atol=1e-12)


def test_pitch_acceleration_ahead_of_the_cg_moves_the_point_down():
    alpha, rx = 3.0, 2.0
    force, _ = _kinematics(offset=(rx, 0.0, 0.0), pitch_accel_radps2=alpha)
    np.testing.assert_allclose(force[0], [0.0, 0.0, G - alpha * rx], atol=1e-12)
    # Behind the CoM it is the other way round.
    force, _ = _kinematics(offset=(-rx, 0.0, 0.0), pitch_accel_radps2=alpha)
    assert force[0, 2] == pytest.approx(G + alpha * rx)
    # Above the CoM the same pitch acceleration pushes forward: +alpha·rz on x.
    force, _ = _kinematics(offset=(0.0, 0.0, 0.5), pitch_accel_radps2=alpha)
    np.testing.assert_allclose(force[0], [alpha * 0.5, 0.0, G], atol=1e-12)


def test_roll_acceleration_lifts_the_left_side():
    alpha, ry, rz = 2.0, 0.8, 0.4
    force, _ = _kinematics(offset=(0.0, ry, rz), roll_accel_radps2=alpha)
    # alpha x r with alpha = (alpha, 0, 0): (0, -alpha·rz, alpha·ry).
    np.testing.assert_allclose(force[0], [0.0, -alpha * rz, G + alpha * ry], atol=1e-12)


def test_centripetal_term_points_towards_the_axis():
    w, rx, rz = 2.0, 1.5, 0.6
    # Pitch rate only: a point ahead is pulled back towards the CoM (-w²·rx on x).
    force, _ = _kinematics(offset=(rx, 0.0, 0.0), pitch_rate_radps=w)
    np.testing.assert_allclose(force[0], [-w * w * rx, 0.0, G], atol=1e-12)
    # A point above the CoM is pulled down by either rate.
    for kw in ({"pitch_rate_radps": w}, {"roll_rate_radps": w}):
        force, _ = _kinematics(offset=(0.0, 0.0, rz), **kw)
        assert force[0, 2] == pytest.approx(G - w * w * rz, abs=1e-12)
    # Roll rate only, a point to the left: pulled right (-w²·ry on y).
    force, _ = _kinematics(offset=(0.0, 0.7, 0.0), roll_rate_radps=w)
    np.testing.assert_allclose(force[0], [0.0, -w * w * 0.7, G], atol=1e-12)


def test_centripetal_term_matches_omega_cross_omega_cross_r():
    r = np.array([1.2, -0.4, 0.3])
    omega = np.array([0.7, -1.1, 0.0])
    force, _ = _kinematics(offset=r, roll_rate_radps=omega[0], pitch_rate_radps=omega[1])
    expected = np.cross(omega, np.cross(omega, r)) + [0.0, 0.0, G]
    np.testing.assert_allclose(force[0], expected, atol=1e-12)


def _noiseless(**changes) -> SensorConfig:
    base = {"accel_noise_mps2": 0.0, "gyro_noise_dps": 0.0, "accel_lsb_mps2": 0.0,
            "gyro_lsb_dps": 0.0, "wheel_speed_noise_mps": 0.0, "wheel_speed_lsb_mps": 0.0}
    return SensorConfig(**{**base, **changes})


def test_readout_quantises_to_the_lsb():
    rng = np.random.default_rng(1)
    n = 2000
    force = rng.normal(0.0, 3.0, (n, 3)) + [0, 0, G]
    rate = rng.normal(0.0, 0.5, (n, 3))
    cfg = SensorConfig()
    acc, gyro = imu_readout(force, rate, cfg, np.random.default_rng(2))
    steps = acc / cfg.accel_lsb_mps2
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    gyro_steps = gyro * DEG_PER_RAD / cfg.gyro_lsb_dps
    np.testing.assert_allclose(gyro_steps, np.round(gyro_steps), atol=1e-6)
    # Without noise, quantisation errs by at most half an LSB.
    acc0, gyro0 = imu_readout(force, rate, dataclasses.replace(
        cfg, accel_noise_mps2=0.0, gyro_noise_dps=0.0), np.random.default_rng(2))
    assert np.max(np.abs(acc0 - force)) <= cfg.accel_lsb_mps2 / 2 + 1e-12
    assert np.max(np.abs(gyro0 - rate) * DEG_PER_RAD) <= cfg.gyro_lsb_dps / 2 + 1e-9
    assert len(np.unique(acc0[:, 0])) > 100  # not collapsed to a few levels


def test_readout_without_noise_or_lsb_is_the_input_in_degrees_back_to_radians():
    force = np.array([[0.1, -0.2, G]])
    rate = np.array([[0.01, -0.02, 0.03]])
    acc, gyro = imu_readout(force, rate, _noiseless(), np.random.default_rng(0))
    np.testing.assert_allclose(acc, force, rtol=1e-15)
    np.testing.assert_allclose(gyro, rate, rtol=1e-12)


def test_readout_bias_shifts_the_mean_and_noise_matches_the_config():
    n = 20_000
    cfg = SensorConfig(accel_bias_mps2=(0.3, -0.2, 0.1), gyro_bias_dps=(1.0, 0.0, -0.5),
                       accel_noise_mps2=0.05, gyro_noise_dps=0.15)
    force = np.tile([0.0, 0.0, G], (n, 1))
    rate = np.zeros((n, 3))
    acc, gyro = imu_readout(force, rate, cfg, np.random.default_rng(1234))
    # Mean: bias within 5 standard errors (plus half an LSB of quantisation bias).
    se_acc = 5 * cfg.accel_noise_mps2 / math.sqrt(n) + cfg.accel_lsb_mps2 / 2
    np.testing.assert_allclose(acc.mean(axis=0), [0.3, -0.2, G + 0.1], atol=se_acc)
    gyro_dps = gyro * DEG_PER_RAD
    se_gyro = 5 * cfg.gyro_noise_dps / math.sqrt(n) + cfg.gyro_lsb_dps / 2
    np.testing.assert_allclose(gyro_dps.mean(axis=0), [1.0, 0.0, -0.5], atol=se_gyro)
    # Std: the configured value (in the configured units), per axis.
    np.testing.assert_allclose(acc.std(axis=0), cfg.accel_noise_mps2, rtol=0.05)
    np.testing.assert_allclose(gyro_dps.std(axis=0), cfg.gyro_noise_dps, rtol=0.05)
    # Independent axes.
    corr = np.corrcoef(acc.T)
    assert np.max(np.abs(corr - np.eye(3))) < 0.05


def test_readout_is_reproducible_with_a_fixed_seed():
    force = np.tile([0.0, 0.0, G], (100, 1))
    rate = np.zeros((100, 3))
    a = imu_readout(force, rate, SensorConfig(), np.random.default_rng(7))
    b = imu_readout(force, rate, SensorConfig(), np.random.default_rng(7))
    c = imu_readout(force, rate, SensorConfig(), np.random.default_rng(8))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


def _tone_gain(freq_hz: float, rate_hz: float = 2000.0, bandwidth_hz: float = 100.0) -> float:
    t = np.arange(int(2.0 * rate_hz)) / rate_hz
    tone = np.sin(2 * np.pi * freq_hz * t)
    signal = np.column_stack([tone, 2 * tone, np.zeros_like(tone)])
    cfg = SensorConfig(bandwidth_hz=bandwidth_hz)
    force, rate = imu_lowpass(signal, signal.copy(), rate_hz, cfg)
    np.testing.assert_array_equal(force, rate)  # the same filter on both
    assert np.all(force[:, 2] == 0.0)
    steady = slice(len(t) // 2, None)  # whole periods of 5 Hz and 200 Hz in the last second
    ref = np.exp(-2j * np.pi * freq_hz * t[steady])
    gains = [abs(np.mean(force[steady, j] * ref)) * 2 / amp for j, amp in ((0, 1.0), (1, 2.0))]
    assert gains[0] == pytest.approx(gains[1], rel=1e-9)  # linear, column by column
    return gains[0]


def test_lowpass_attenuates_200_hz_like_a_second_order_butterworth():
    expected = 1 / math.sqrt(1 + (200 / 100) ** 4)  # 0.243 (analogue prototype)
    assert _tone_gain(200.0) == pytest.approx(expected, rel=0.10)


def test_lowpass_passes_5_hz():
    assert _tone_gain(5.0) == pytest.approx(1.0, abs=0.01)


def test_lowpass_cutoff_is_minus_3_db():
    assert _tone_gain(100.0) == pytest.approx(1 / math.sqrt(2), rel=0.01)


def test_lowpass_starts_settled_and_can_be_disabled():
    n = 500
    const = np.tile([0.5, -0.3, G], (n, 1))
    force, _ = imu_lowpass(const, np.zeros((n, 3)), 2000.0, SensorConfig())
    np.testing.assert_allclose(force, const, rtol=1e-9)  # no start-up transient
    noisy = np.random.default_rng(0).normal(size=(n, 3))
    off, _ = imu_lowpass(noisy, noisy, 2000.0, SensorConfig(bandwidth_hz=0.0))
    np.testing.assert_array_equal(off, noisy)
    on, _ = imu_lowpass(noisy, noisy, 2000.0, SensorConfig())
    assert on.std() < 0.6 * noisy.std()


def test_wheel_speeds_read_faster_under_more_tyre_load():
    n = 4
    speed = np.full(n, 20.0)
    k = np.array([800000.0, 800000.0, 1600000.0, 1600000.0])
    radius = 0.375
    cfg = _noiseless()
    rng = np.random.default_rng(0)
    load = np.array([[0.0] * 4, [4000.0] * 4, [-4000.0] * 4, [8000.0, 0.0, -8000.0, 0.0]])
    wheels = measure_wheel_speeds(speed, load, k, radius, cfg, rng)
    assert wheels.shape == (n, 4)
    np.testing.assert_allclose(wheels[0], 20.0, rtol=1e-15)  # static load: the true speed
    assert np.all(wheels[1] > 20.0) and np.all(wheels[2] < 20.0)
    # The softer front tyre deflects more, so it reads faster than the rear at equal load.
    assert wheels[1, 0] > wheels[1, 2]
    share = cfg.rolling_radius_deflection_share
    expected = 20.0 * radius / (radius - share * load / k)
    np.testing.assert_allclose(wheels, expected, rtol=1e-12)
    assert wheels[1, 0] == pytest.approx(20.0 * (1 + share * 0.005 / radius), rel=1e-4)


def test_wheel_speed_noise_and_quantisation():
    n = 20_000
    cfg = SensorConfig()
    speed = np.full(n, 15.0)
    wheels = measure_wheel_speeds(speed, np.zeros((n, 4)), np.full(4, 8e5), 0.375, cfg,
                                  np.random.default_rng(3))
    steps = wheels / cfg.wheel_speed_lsb_mps
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    np.testing.assert_allclose(wheels.mean(axis=0), 15.0, atol=0.002)
    np.testing.assert_allclose(wheels.std(axis=0), cfg.wheel_speed_noise_mps, rtol=0.05)
    # Never negative, even standing still with noise.
    still = measure_wheel_speeds(np.zeros(1000), np.zeros((1000, 4)), np.full(4, 8e5), 0.375,
                                 cfg, np.random.default_rng(3))
    assert still.min() == 0.0


@pytest.mark.parametrize("name", [
    "accel_noise_mps2", "gyro_noise_dps", "accel_lsb_mps2", "gyro_lsb_dps", "bandwidth_hz",
    "wheel_speed_noise_mps", "wheel_speed_lsb_mps", "rolling_radius_deflection_share"])
@pytest.mark.parametrize("bad", [-0.01, float("nan"), float("inf")])
def test_sensor_config_rejects_negative_or_non_finite_values(name, bad):
    cfg = dataclasses.replace(SensorConfig(), **{name: bad})
    with pytest.raises(ValueError, match=name):
        cfg.validate()


def test_default_sensor_config_is_valid_and_zero_is_allowed():
    SensorConfig().validate()
    _noiseless(bandwidth_hz=0.0).validate()


@pytest.mark.parametrize("block", [1, 2, 4, 8])
def test_the_short_block_lowpass_is_sosfilt_to_the_bit(block):
    """A real-time plant cycle filters 2 samples at a time with the hand-written recursion;
    a simulation filters whole chunks with scipy's sosfilt: the same numbers either way."""
    from scipy.signal import sosfilt, sosfilt_zi

    from hil.sim.sensors import StreamingLowpass

    x = np.random.default_rng(block).normal(size=(4000, 3))
    streamed = StreamingLowpass(2000.0, 100.0)
    got = np.concatenate([streamed(x[i:i + block]) for i in range(0, len(x), block)])
    sos = streamed._sos
    want, _ = sosfilt(sos, x, axis=0, zi=sosfilt_zi(sos)[:, :, None] * x[0][None, None, :])
    np.testing.assert_array_equal(got, want)
