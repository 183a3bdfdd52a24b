"""Road profiles: ISO 8608 spectrum, left/right coherence, obstacles, grid sampling.

Tolerances: over 30 seeds of a 5 km class profile the Welch/log-log fit of Gd(n0) scatters by
0.8 % (1 sigma) and the slope by 0.004, because the synthesis uses deterministic amplitudes. The
checks below (Gd(n0) within 5 %, slope -2 +/- 0.03) are > 6 sigma, yet still catch a missing
factor sqrt(2) (Gd off by 100 %) or a wrong bin width. Coherence: the 10 %-band average of the
Welch coherence over 20 km (~390 segments) scatters by ~0.01 and is biased up by ~1/K ~ 0.003;
we allow 0.05.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy import signal

from hil.sim.road import (
    ISO8608_GD_N0_M3,
    Obstacle,
    RoadProfile,
    coherence_model,
    fit_iso8608,
    iso8608_class,
    iso8608_tracks,
    obstacle_profile,
)

DX_M = 0.05
FS_CPM = 1.0 / DX_M


# --------------------------------------------------------------------------- ISO 8608 PSD


@pytest.mark.parametrize("road_class", ["A", "C", "D", "E"])
def test_both_tracks_have_the_iso_psd(road_class: str) -> None:
    left, right = iso8608_tracks(5000.0, road_class=road_class, seed=11, dx_m=DX_M)
    target = ISO8608_GD_N0_M3[road_class]
    for track in (left, right):
        gd_n0, slope = fit_iso8608(track, DX_M, n_lo_cpm=0.05, n_hi_cpm=2.0)
        assert gd_n0 == pytest.approx(target, rel=0.05)
        assert slope == pytest.approx(-2.0, abs=0.03)
        assert iso8608_class(gd_n0) == road_class


def test_variance_matches_band_integral_of_gd() -> None:
    # Independent of Welch: var = integral of Gd0 (n/n0)^-2 dn over [n_min, n_max].
    n_min, n_max = 0.01, 5.0
    left, right = iso8608_tracks(
        5000.0, road_class="C", seed=3, dx_m=DX_M, n_min_cpm=n_min, n_max_cpm=n_max
    )
    expected = ISO8608_GD_N0_M3["C"] * 0.1**2 * (1 / n_min - 1 / n_max)
    assert np.var(left) == pytest.approx(expected, rel=0.03)
    assert np.var(right) == pytest.approx(expected, rel=0.03)


def test_nothing_above_n_max() -> None:
    left, _ = iso8608_tracks(2000.0, road_class="D", seed=1, dx_m=DX_M, n_max_cpm=4.0)
    n, psd = signal.welch(left, fs=FS_CPM, nperseg=2048)
    below = psd[(n > 3.0) & (n < 3.8)].mean()
    above = psd[(n > 5.0) & (n < 9.5)].mean()
    assert above < 1e-6 * below


def test_iso8608_class_bounds() -> None:
    assert iso8608_class(256e-6) == "C"
    assert iso8608_class(128e-6) == "C"  # lower bound belongs to the class
    assert iso8608_class(127.9e-6) == "B"
    assert iso8608_class(511e-6) == "C"
    assert iso8608_class(512e-6) == "D"
    assert iso8608_class(1e-9) == "A"


def test_fast_for_several_km() -> None:
    t0 = time.perf_counter()
    left, right = iso8608_tracks(10_000.0, road_class="C", seed=0, dx_m=DX_M)
    elapsed = time.perf_counter() - t0
    assert left.shape == right.shape == (200_001,)
    assert elapsed < 1.0  # ~0.02 s measured; generous for a loaded CI machine


def test_grid_and_argument_validation() -> None:
    left, _ = iso8608_tracks(100.0, road_class="B", seed=0, dx_m=0.05)
    assert left.size == 2001
    with pytest.raises(ValueError, match="road_class"):
        iso8608_tracks(100.0, road_class="Z", seed=0)
    with pytest.raises(ValueError, match="Nyquist"):
        iso8608_tracks(100.0, road_class="C", seed=0, dx_m=0.05, n_max_cpm=10.0)
    with pytest.raises(ValueError, match="dx_m"):
        iso8608_tracks(100.0, road_class="C", seed=0, dx_m=0.0)


# --------------------------------------------------------------------------- determinism


def test_same_seed_same_arrays_different_seed_differs() -> None:
    a = iso8608_tracks(500.0, road_class="C", seed=42)
    b = iso8608_tracks(500.0, road_class="C", seed=42)
    c = iso8608_tracks(500.0, road_class="C", seed=43)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.allclose(a[0], c[0])
    assert not np.allclose(a[1], c[1])
    p = RoadProfile.build(500.0, road_class="C", seed=42)
    np.testing.assert_array_equal(p.left_m, a[0])


# --------------------------------------------------------------------------- coherence


def test_coherence_matches_model() -> None:
    width_m, a = 1.5, 1.0
    left, right = iso8608_tracks(
        20_000.0, road_class="C", seed=5, dx_m=DX_M, track_width_m=width_m, coherence_a=a
    )
    n, coh = signal.coherence(left, right, fs=FS_CPM, nperseg=2048)

    def band(n0: float) -> float:
        return float(coh[(n >= 0.9 * n0) & (n <= 1.1 * n0)].mean())

    for n0 in (0.05, 0.1, 0.2, 0.5, 1.0):
        assert band(n0) == pytest.approx(float(coherence_model(n0, width_m, a)), abs=0.05), n0
    assert band(0.02) > 0.9  # 50 m waves: both tracks move together
    assert band(5.0) < 0.02  # 20 cm waves: independent


def test_coherence_model_and_limits() -> None:
    assert coherence_model(0.0, 1.5) == 1.0
    assert coherence_model(0.2, 1.5, a=1.0) == pytest.approx(np.exp(-0.6))
    assert np.all(np.diff(coherence_model(np.linspace(0, 5, 50), 1.5)) < 0)
    left, right = iso8608_tracks(200.0, road_class="C", seed=0, coherence_a=0.0)
    np.testing.assert_array_equal(left, right)  # a = 0: one shared track


# --------------------------------------------------------------------------- obstacles


def _grid(length_m: float = 20.0, dx_m: float = 0.01) -> np.ndarray:
    return np.arange(round(length_m / dx_m) + 1) * dx_m


def test_haversine_bump_peak_and_length() -> None:
    x = _grid()
    bump = Obstacle("bump", position_m=5.0, height_m=0.08, length_m=0.5)
    left, right = obstacle_profile([bump], x)
    np.testing.assert_array_equal(left, right)
    assert left.max() == pytest.approx(0.08, abs=1e-12)
    assert x[np.argmax(left)] == pytest.approx(5.25, abs=0.011)
    support = x[left > 0]
    assert support.min() == pytest.approx(5.0, abs=0.011)
    assert support.max() == pytest.approx(5.5, abs=0.011)
    assert left.min() == 0.0


def test_trapezoid_plateau() -> None:
    x = _grid()
    ob = Obstacle("bump", 2.0, 0.1, 4.0, shape="trapezoid", ramp_fraction=0.25)
    left, _ = obstacle_profile([ob], x)
    plateau = (x >= 3.0) & (x <= 5.0)
    np.testing.assert_allclose(left[plateau], 0.1)
    assert np.interp(2.5, x, left) == pytest.approx(0.05, abs=1e-9)  # half way up the ramp


def test_pothole_depth_and_sharp_edges() -> None:
    x = _grid()
    hole = Obstacle("pothole", 10.0, 0.05, 0.4, shape="rect")
    left, _ = obstacle_profile([hole], x)
    assert left.min() == pytest.approx(-0.05)
    assert left.max() == 0.0
    inside = (x > 10.0 + 1e-9) & (x < 10.4 - 1e-9)
    np.testing.assert_allclose(left[inside], -0.05)
    assert np.count_nonzero(left) == pytest.approx(40, abs=1)
    block, _ = obstacle_profile([Obstacle("pothole", 10.0, 0.05, 0.4, shape="block")], x)
    np.testing.assert_array_equal(block, left)


def test_single_sided_obstacle() -> None:
    x = _grid()
    left, right = obstacle_profile([Obstacle("bump", 3.0, 0.05, 1.0, side="left")], x)
    assert left.max() == pytest.approx(0.05)
    assert not right.any()
    left, right = obstacle_profile([Obstacle("pothole", 3.0, 0.05, 1.0, side="right")], x)
    assert not left.any()
    assert right.min() == pytest.approx(-0.05)


def test_staggered_obstacle() -> None:
    x = _grid()
    ob = Obstacle("bump", 4.0, 0.06, 0.5, stagger_m=2.0)
    left, right = obstacle_profile([ob], x)
    assert x[np.argmax(left)] == pytest.approx(4.25, abs=0.011)
    assert x[np.argmax(right)] == pytest.approx(6.25, abs=0.011)
    np.testing.assert_allclose(right[200:], left[:-200], atol=1e-12)  # 2 m = 200 samples


def test_step_level_persists() -> None:
    x = _grid()
    up = Obstacle("step", 5.0, 0.03, 1.0, shape="haversine")
    left, _ = obstacle_profile([up], x)
    assert not left[x < 5.0].any()
    np.testing.assert_allclose(left[x >= 6.0], 0.03)
    assert np.interp(5.5, x, left) == pytest.approx(0.015)
    assert np.all(np.diff(left) >= 0)
    down, _ = obstacle_profile([Obstacle("step", 5.0, -0.02, 0.0, shape="rect")], x)
    np.testing.assert_allclose(down[x >= 5.0], -0.02)
    assert not down[x < 5.0 - 1e-9].any()
    ramp, _ = obstacle_profile([Obstacle("step", 5.0, 0.04, 2.0, shape="trapezoid")], x)
    assert np.interp(5.5, x, ramp) == pytest.approx(0.01)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"kind": "speedbump"}, "kind"),
        ({"side": "middle"}, "side"),
        ({"shape": "sine"}, "shape"),
        ({"length_m": -0.1}, "length_m"),
        ({"length_m": 0.0}, "length_m"),
        ({"height_m": -0.05}, "height_m"),
        ({"kind": "pothole", "height_m": -0.05}, "height_m"),
        ({"position_m": float("nan")}, "position_m"),
        ({"height_m": "5cm"}, "height_m"),
        ({"shape": "trapezoid", "ramp_fraction": 0.7}, "ramp_fraction"),
        ({"side": "left", "stagger_m": 1.0}, "stagger_m"),
        ({"kind": "step", "height_m": 0.0}, "height_m"),
        ({"kind": "step", "shape": "rect", "length_m": 1.0}, "length_m"),
        ({"kind": "step", "shape": "haversine", "length_m": 0.0}, "length_m"),
    ],
)
def test_obstacle_validation_names_field_and_value(kwargs: dict, field: str) -> None:
    args = {"kind": "bump", "position_m": 1.0, "height_m": 0.05, "length_m": 0.5} | kwargs
    with pytest.raises(ValueError, match=rf"Obstacle\.{field}") as err:
        Obstacle(**args)
    assert repr(kwargs[field])[:6] in str(err.value)


# --------------------------------------------------------------------------- RoadProfile


def test_height_exact_on_grid_linear_between_flat_outside() -> None:
    road = RoadProfile.build(100.0, road_class="D", seed=7, dx_m=DX_M)
    idx = np.array([0, 1, 17, 1000, road.x_m.size - 1])
    left, right = road.height_m(road.x_m[idx])
    np.testing.assert_array_equal(left, road.left_m[idx])
    np.testing.assert_array_equal(right, road.right_m[idx])
    mid_l, _ = road.height_m(road.x_m[17] + 0.25 * DX_M)
    assert mid_l == pytest.approx(0.75 * road.left_m[17] + 0.25 * road.left_m[18], abs=1e-15)
    before, _ = road.height_m(np.array([-50.0, -0.001]))
    np.testing.assert_array_equal(before, road.left_m[0])
    _, after = road.height_m(np.array([100.001, 1e6]))
    np.testing.assert_array_equal(after, road.right_m[-1])
    grid_l, _ = road.height_m(np.zeros((3, 4)))
    assert grid_l.shape == (3, 4)


def test_smooth_road_is_zero_away_from_obstacles() -> None:
    obstacles = (
        Obstacle("bump", 20.0, 0.08, 0.5),
        Obstacle("pothole", 40.0, 0.05, 0.3, side="right", shape="rect"),
    )
    for contact_m in (0.0, 0.2):
        road = RoadProfile.build(60.0, obstacles=obstacles, dx_m=0.01, contact_length_m=contact_m)
        assert road.road_class is None and road.obstacle_list == obstacles
        pad = contact_m / 2 + 0.02
        away = ((road.x_m < 20.0 - pad) | (road.x_m > 20.5 + pad)) & (
            (road.x_m < 40.0 - pad) | (road.x_m > 40.3 + pad)
        )
        assert not road.left_m[away].any()
        assert not road.right_m[away].any()
        assert road.right_m.min() < 0 < road.left_m.max()


def test_contact_length_envelops_short_features() -> None:
    hole = Obstacle("pothole", 10.0, 0.05, 0.1, shape="rect")
    point = RoadProfile.build(20.0, obstacles=[hole], dx_m=0.01)
    tyre = RoadProfile.build(20.0, obstacles=[hole], dx_m=0.01, contact_length_m=0.2)
    assert point.left_m.min() == pytest.approx(-0.05)
    # A 0.1 m hole (10 or 11 samples, by grid rounding) under a 0.21 m (21-sample) window.
    in_hole = np.count_nonzero(point.left_m)
    assert in_hole in (10, 11)
    assert tyre.left_m.min() == pytest.approx(-0.05 * in_hole / 21, rel=1e-9)
    assert tyre.left_m.sum() == pytest.approx(point.left_m.sum(), rel=1e-12)  # area kept


def test_build_rejects_obstacle_beyond_end() -> None:
    with pytest.raises(ValueError, match="beyond the road end"):
        RoadProfile.build(50.0, obstacles=[Obstacle("bump", 80.0, 0.05, 0.5)])
