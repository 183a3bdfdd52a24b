"""Speed profiles: piecewise-linear speed, exact distance, and its inverse."""

from __future__ import annotations

import numpy as np
import pytest

from hil.sim.speed import SpeedProfile
from hil.units import KMH_PER_MPS

# 0-10 s: 36 -> 72 km/h (accelerating 1 m/s²), 10-20 s: hold 72, 20-25 s: 72 -> 18 km/h
# (decelerating 3 m/s²), then constant 18 km/h.
PROFILE = SpeedProfile(((0.0, 36.0), (10.0, 72.0), (20.0, 72.0), (25.0, 18.0)))


def _trapezoid_distance(profile: SpeedProfile, t_end: float, n: int = 200_001) -> float:
    t = np.linspace(0.0, t_end, n)
    v = profile.speed_mps(t)
    return float(np.sum((v[1:] + v[:-1]) / 2 * np.diff(t)))


def test_constant_profile():
    p = SpeedProfile.constant(54.0)
    assert p.points == ((0.0, 54.0),)
    t = np.array([0.0, 1.0, 7.5, 100.0])
    np.testing.assert_allclose(p.speed_mps(t), 15.0)
    np.testing.assert_allclose(p.accel_mps2(t), 0.0)
    np.testing.assert_allclose(p.distance_m(t), 15.0 * t, rtol=1e-15)
    assert p.range_kmh() == (54.0, 54.0)
    assert p.time_at_distance_s(150.0, horizon_s=60.0) == pytest.approx(10.0, abs=1e-12)


def test_piecewise_speed_interpolates_and_holds_the_last_value():
    t = np.array([0.0, 5.0, 10.0, 15.0, 22.5, 25.0, 40.0])
    expected_kmh = np.array([36.0, 54.0, 72.0, 72.0, 45.0, 18.0, 18.0])
    np.testing.assert_allclose(PROFILE.speed_mps(t), expected_kmh / KMH_PER_MPS, rtol=1e-12)
    assert PROFILE.range_kmh() == (18.0, 72.0)


def test_accel_is_piecewise_constant():
    t = np.array([0.0, 3.0, 9.999, 10.0, 15.0, 19.999, 20.0, 24.999, 25.0, 30.0, 1e6])
    expected = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0, -3.0, -3.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(PROFILE.accel_mps2(t), expected, atol=1e-12)
    # And it is the derivative of the speed inside each segment.
    for t0 in (2.0, 12.0, 21.0, 30.0):
        h = 1e-4
        slope = (PROFILE.speed_mps(np.array([t0 + h])) - PROFILE.speed_mps(np.array([t0 - h])))
        assert slope[0] / (2 * h) == pytest.approx(PROFILE.accel_mps2(np.array([t0]))[0],
                                                   abs=1e-6)


def test_distance_at_the_breakpoints_by_hand():
    t = np.array([0.0, 10.0, 20.0, 25.0, 35.0])
    # 10 s at a mean of 15 m/s, 10 s at 20 m/s, 5 s at a mean of 12.5 m/s, then 10 s at 5 m/s.
    np.testing.assert_allclose(PROFILE.distance_m(t), [0.0, 150.0, 350.0, 412.5, 462.5],
                               rtol=1e-14, atol=1e-12)


@pytest.mark.parametrize("t_end", [0.37, 4.0, 10.0, 13.3, 21.7, 25.0, 31.9])
def test_distance_is_the_exact_integral_of_the_speed(t_end):
    exact = float(PROFILE.distance_m(np.array([t_end]))[0])
    # The trapezoid rule is exact on linear pieces; only the cell with a kink errs, by
    # at most |Δa|·h²/8 ≈ 4 · (1.6e-4)² / 8, far below 1e-6 m.
    assert exact == pytest.approx(_trapezoid_distance(PROFILE, t_end), abs=1e-6)


def test_distance_is_continuous_and_increasing():
    t = np.linspace(0.0, 40.0, 40_001)
    d = PROFILE.distance_m(t)
    assert np.all(np.diff(d) > 0)
    # No jumps at the breakpoints: each step is about v·dt.
    steps = np.diff(d)
    v_mid = PROFILE.speed_mps((t[1:] + t[:-1]) / 2)
    np.testing.assert_allclose(steps, v_mid * 1e-3, rtol=1e-6)


@pytest.mark.parametrize("t", [0.0, 0.001, 3.0, 9.9, 10.0, 14.0, 20.0, 21.5, 24.99, 25.0, 40.0,
                               3600.0])
def test_time_at_distance_inverts_distance(t):
    d = float(PROFILE.distance_m(np.array([t]))[0])
    back = PROFILE.time_at_distance_s(d, horizon_s=7200.0)
    assert back is not None
    assert back == pytest.approx(t, abs=1e-9)


def test_time_at_distance_inside_accelerating_and_decelerating_segments():
    # Accelerating from 10 m/s at 1 m/s²: 10·t + t²/2 = 100 -> t = -10 + sqrt(300).
    assert PROFILE.time_at_distance_s(100.0, horizon_s=100.0) == pytest.approx(
        -10.0 + np.sqrt(300.0), abs=1e-12)
    # Decelerating from 20 m/s at 3 m/s² after 350 m: 20·τ - 1.5·τ² = 30 -> smaller root.
    tau = (20.0 - np.sqrt(400.0 - 180.0)) / 3.0
    assert PROFILE.time_at_distance_s(380.0, horizon_s=100.0) == pytest.approx(20.0 + tau,
                                                                              abs=1e-12)
    # A fine sweep through every segment round-trips.
    t = np.linspace(0.0, 30.0, 3001)
    d = PROFILE.distance_m(t)
    back = np.array([PROFILE.time_at_distance_s(float(x), horizon_s=60.0) for x in d])
    np.testing.assert_allclose(back, t, atol=1e-9)


def test_time_at_distance_beyond_the_horizon_is_none():
    p = SpeedProfile.constant(36.0)  # 10 m/s
    assert p.time_at_distance_s(100.0, horizon_s=10.0) == pytest.approx(10.0)
    assert p.time_at_distance_s(100.001, horizon_s=10.0) is None
    assert PROFILE.time_at_distance_s(462.5, horizon_s=34.0) is None
    assert PROFILE.time_at_distance_s(462.5, horizon_s=35.0) == pytest.approx(35.0, abs=1e-9)
    assert PROFILE.time_at_distance_s(-1.0, horizon_s=100.0) is None
    assert PROFILE.time_at_distance_s(0.0, horizon_s=100.0) == 0.0


@pytest.mark.parametrize(("points", "message"), [
    ((), "at least one point"),
    (((1.0, 50.0),), "start at time 0"),
    (((0.0, 50.0), (5.0, 60.0), (5.0, 70.0)), "increase strictly"),
    (((0.0, 50.0), (5.0, 60.0), (3.0, 70.0)), "increase strictly"),
    (((0.0, 0.0),), "outside"),
    (((0.0, 50.0), (5.0, -10.0)), "outside"),
    (((0.0, 50.0), (5.0, 300.0)), "outside"),
    (((0.0, float("nan")),), "outside"),
])
def test_invalid_profiles_are_refused(points, message):
    with pytest.raises(ValueError, match=message):
        SpeedProfile(points)


def test_the_upper_speed_limit_is_inclusive():
    assert SpeedProfile.constant(250.0).range_kmh() == (250.0, 250.0)
