"""Whole runs: determinism, the wheelbase delay, gravity at rest, events, speed changes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hil.sim.params import load_vehicle
from hil.sim.road import Obstacle
from hil.sim.run import simulate
from hil.sim.scenario import Scenario, load_scenario
from hil.sim.sensors import SensorConfig
from hil.sim.speed import SpeedProfile
from hil.units import GRAVITY_MPS2

#: Every run on both plant paths: numpy and the compiled kernel (hil/sim/kernel.py).
pytestmark = pytest.mark.usefixtures("plant_kernel")
QUIET = SensorConfig(accel_noise_mps2=0.0, gyro_noise_dps=0.0, wheel_speed_noise_mps=0.0,
                     accel_lsb_mps2=0.0, gyro_lsb_dps=0.0, wheel_speed_lsb_mps=0.0)


def smooth(speed_kmh: float = 90.0, duration_s: float = 3.0, **changes) -> Scenario:
    base = Scenario(name="t", vehicle="lcf_van", speed=SpeedProfile.constant(speed_kmh),
                    seed=3, duration_s=duration_s, sensors=QUIET, lead_in_s=1.0)
    return dataclasses.replace(base, **changes)


def test_same_scenario_gives_the_same_bytes(tmp_path) -> None:
    scenario = load_scenario("track_a").with_overrides(duration_s=2.0)
    a = simulate(scenario).save(tmp_path / "a.npz")
    b = simulate(scenario).save(tmp_path / "b.npz")
    c = simulate(scenario.with_overrides(seed=99)).save(tmp_path / "c.npz")
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


def test_rear_wheels_see_the_road_wheelbase_over_speed_later() -> None:
    # 90 km/h = 25 m/s over a 5 m wheelbase: exactly 0.2 s = 100 samples at 500 Hz.
    bump = Obstacle(kind="bump", position_m=20.0, height_m=0.05, length_m=0.8)
    record = simulate(smooth(obstacles=(bump,), contact_length_m=0.0))
    road = record.extras["road_height_m"]
    delay = 100
    assert road[:, 0].max() == pytest.approx(0.05, rel=0.01)
    np.testing.assert_allclose(road[delay:, 2], road[:-delay, 0], atol=1e-12)
    np.testing.assert_allclose(road[delay:, 3], road[:-delay, 1], atol=1e-12)
    front = [e for e in record.events if e.axle == "front"]
    rear = [e for e in record.events if e.axle == "rear"]
    assert front[0].time_s == pytest.approx(20.0 / 25.0)
    assert rear[0].time_s - front[0].time_s == pytest.approx(0.2)


def test_smooth_road_at_rest_reads_gravity_and_no_motion() -> None:
    record = simulate(smooth())
    np.testing.assert_allclose(record.imu_accel_mps2[:, 2], GRAVITY_MPS2, atol=1e-9)
    np.testing.assert_allclose(record.imu_accel_mps2[:, :2], 0.0, atol=1e-9)
    assert np.max(np.abs(record.heave_accel_mps2)) < 1e-9
    np.testing.assert_allclose(record.wheel_speed_mps, 25.0, atol=1e-9)
    p = load_vehicle("lcf_van")
    np.testing.assert_allclose(record.extras["tyre_load_n"], np.tile(p.static_tyre_load_n(),
                                                                      (record.n_samples, 1)))


def test_single_sided_obstacle_rolls_the_body_and_symmetric_one_does_not() -> None:
    left = Obstacle(kind="bump", position_m=10.0, height_m=0.05, length_m=0.8, side="left")
    both = dataclasses.replace(left, side="both")
    roll_left = simulate(smooth(obstacles=(left,))).roll_rate_radps
    roll_both = simulate(smooth(obstacles=(both,))).roll_rate_radps
    assert np.max(np.abs(roll_left)) > 0.05  # rad/s
    assert np.max(np.abs(roll_both)) < 1e-9
    # The left wheel rises first: left side up is positive roll (ISO 8855).
    first = roll_left[np.argmax(np.abs(roll_left) > 0.01)]
    assert first > 0


def test_braking_pitches_the_nose_down() -> None:
    profile = SpeedProfile(((0.0, 80.0), (1.0, 80.0), (3.0, 40.0)))
    record = simulate(smooth(speed=profile, duration_s=3.0))
    braking = (record.time_s > 1.5) & (record.time_s < 3.0)
    assert np.mean(record.extras["body_pitch_rad"][braking]) > 0.002  # nose down, rad
    assert np.mean(record.imu_accel_mps2[braking, 0]) < -4.0  # 40 km/h in 2 s = -5.6 m/s²
    assert record.vehicle_speed_mps[-1] == pytest.approx(40 / 3.6, rel=0.01)


def test_heavier_van_rides_lower_in_frequency() -> None:
    """Free ringing after a bump: the body oscillation is slower with 9000 kg than 3000 kg."""
    bump = Obstacle(kind="bump", position_m=5.0, height_m=0.03, length_m=0.5)

    def ring_hz(mass_kg: float) -> float:
        sc = smooth(speed_kmh=30.0, duration_s=8.0, obstacles=(bump,), total_mass_kg=mass_kg)
        z = simulate(sc).extras["body_heave_m"]
        tail = z[1500:]  # after both axles passed (3 s)
        crossings = np.nonzero(np.diff(np.signbit(tail - tail.mean())))[0]
        return 500.0 / (2 * np.mean(np.diff(crossings)))

    assert ring_hz(9000.0) < 0.85 * ring_hz(3000.0)


def test_progress_reaches_one() -> None:
    seen: list[float] = []
    simulate(smooth(duration_s=1.0), progress=seen.append)
    assert seen[-1] == 1.0 and seen == sorted(seen)


def test_imu_ahead_of_the_cg_sees_pitch_acceleration() -> None:
    """IMU vertical reading = CoM heave - x·pitch acceleration + y·roll acceleration (+ g),
    with the mount given from the front axle and the CoM from the loading case."""
    bump = Obstacle(kind="bump", position_m=5.0, height_m=0.04, length_m=0.6, side="left")
    mount = (0.5, 0.4, 1.0)  # 0.5 m ahead of the front axle, 0.4 m left, 1 m up
    sensors = dataclasses.replace(QUIET, imu_position_m=mount, bandwidth_hz=0.0)
    record = simulate(smooth(obstacles=(bump,), sensors=sensors, total_mass_kg=7000.0))
    p = load_vehicle("lcf_van", total_mass_kg=7000.0)
    rx = mount[0] + p.cg_behind_front_axle_m
    assert record.meta["imu_offset_from_cg_m"] == pytest.approx(
        [rx, 0.4, 1.0 - p.cg_height_m])
    pitch_acc = np.gradient(record.pitch_rate_radps, 1 / 500)
    roll_acc = np.gradient(record.roll_rate_radps, 1 / 500)
    expected = record.heave_accel_mps2 - rx * pitch_acc + 0.4 * roll_acc
    measured = record.imu_accel_mps2[:, 2] - GRAVITY_MPS2
    scale = np.max(np.abs(measured))
    assert scale > 1.0  # the bump did shake it
    # Small-angle gravity and the centripetal term make up the rest, a few per cent at most.
    assert np.max(np.abs(measured - expected)) < 0.05 * scale


def test_custom_vehicle_file_gives_the_same_bytes_from_any_directory(tmp_path, monkeypatch
                                                                   ) -> None:
    from hil.sim.params import vehicle_path

    (tmp_path / "sub").mkdir()
    (tmp_path / "van.toml").write_text(vehicle_path("lcf_van").read_text())
    (tmp_path / "run.toml").write_text(
        '[scenario]\nvehicle = "van.toml"\nduration_s = 1.0\n[speed]\nkmh = 50\n')
    monkeypatch.chdir(tmp_path)
    a = simulate(load_scenario("run.toml")).save(tmp_path / "a.npz")
    monkeypatch.chdir(tmp_path / "sub")
    b = simulate(load_scenario("../run.toml")).save(tmp_path / "b.npz")
    c = simulate(load_scenario(tmp_path / "run.toml")).save(tmp_path / "c.npz")
    assert a.read_bytes() == b.read_bytes() == c.read_bytes()


@pytest.mark.parametrize(("toml", "message"), [
    ('[scenario]\nduration_s = 2\n[speed]\nkmh = 50\n[[obstacles]]\nkind = "bump"\n'
     'position_m = 500\nheight_m = 0.05\n', None),  # beyond the run: fine, just never reached
    ('[scenario]\nduration_s = 2\n[speed]\nkmh = 50\n[road]\ndx_m = 5\n', "dx_m"),
    ('[scenario]\nduration_s = 0.001\n[speed]\nkmh = 50\n', "shorter than one sample"),
    ('[scenario]\nduration_s = 2\n[speed]\nkmh = 50\n[sensors]\nbandwidth_hz = 5000\n',
     "bandwidth_hz"),
    ('[scenario]\nduration_s = 2\n[speed]\nkmh = 50\n[[obstacles]]\nkind = "bump"\n'
     'position_m = 0.2\nheight_m = 0.05\nstagger_m = -1\n', "before the start"),
    ('[scenario]\nduration_s = 2\ntotal_mass_kg = 30000\n[speed]\nkmh = 50\n', "bump stop"),
])
def test_bad_scenarios_are_one_line_errors_not_tracebacks(tmp_path, capsys, toml, message):
    from hil.cli import main

    path = tmp_path / "s.toml"
    path.write_text(toml)
    rc = main(["sim", str(path), "--out", str(tmp_path / "o.npz")])
    err = capsys.readouterr().err
    if message is None:
        assert rc == 0
    else:
        assert rc == 1
        assert message in err and "s.toml" in err and len(err.strip().splitlines()) == 1


def test_non_utf8_scenario_and_negative_seed(tmp_path, capsys) -> None:
    from hil.cli import main

    path = tmp_path / "latin1.toml"
    path.write_bytes('[scenario]\nname = "Straße"\n'.encode("latin-1"))
    assert main(["sim", str(path), "--out", str(tmp_path / "o.npz")]) == 1
    assert "UTF-8" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["sim", "track_b", "--seed", "-1", "--out", str(tmp_path / "o.npz")])
    assert info.value.code == 2
    assert "negative" in capsys.readouterr().err
