"""Scenario files: the shipped seed-paper tracks, overrides, and every validation error."""

from __future__ import annotations

import textwrap

import pytest

from hil.errors import InputFileError
from hil.sim.params import vehicle_path
from hil.sim.scenario import (
    builtin_scenarios,
    load_scenario,
    parse_scenario,
    scenario_path,
)
from hil.sim.sensors import SensorConfig
from hil.sim.speed import SpeedProfile

MINIMAL = """\
[scenario]
name = "mini"
duration_s = 5

[speed]
kmh = 36
"""


def _write(tmp_path, text: str, name: str = "case.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def _error(path) -> str:
    with pytest.raises(InputFileError) as info:
        load_scenario(path)
    return str(info.value)


def test_builtin_scenarios_are_the_two_tracks_and_the_development_roads():
    assert builtin_scenarios() == ["dev_proving", "dev_rough", "track_a", "track_b"]
    for name in builtin_scenarios():
        assert scenario_path(name).is_file()


def test_track_b_is_the_bilateral_proving_ground():
    b = load_scenario("track_b")
    assert b.name == "track_b"
    assert b.source == "track_b.toml"
    assert b.vehicle == "lcf_van"
    assert b.total_mass_kg == 5500.0 and b.payload_kg is None
    assert b.road_class is None  # smooth
    assert b.road_length_m == 900.0
    assert b.speed == SpeedProfile.constant(60.0)
    assert len(b.obstacles) == 8  # 2 entries x repeat 4
    bumps = [ob for ob in b.obstacles if ob.kind == "bump"]
    holes = [ob for ob in b.obstacles if ob.kind == "pothole"]
    assert len(bumps) == 4 and len(holes) == 4
    assert [ob.position_m for ob in bumps] == [100.0, 300.0, 500.0, 700.0]
    assert [ob.position_m for ob in holes] == [200.0, 400.0, 600.0, 800.0]
    assert all(ob.height_m == pytest.approx(0.15) for ob in b.obstacles)
    assert all(ob.side == "both" and ob.stagger_m == 0 for ob in b.obstacles)
    assert all(ob.shape == "rect" for ob in holes)
    assert all(ob.shape == "trapezoid" and ob.length_m == 1.5 for ob in bumps)
    positions = [ob.position_m for ob in b.obstacles]
    assert positions == sorted(positions)


def test_track_a_is_class_d_with_staggered_and_single_sided_obstacles():
    a = load_scenario("track_a")
    assert a.name == "track_a"
    assert a.road_class == "D"
    assert a.road_length_m == 900.0
    assert a.seed == 1
    assert len(a.obstacles) == 8 + 4 + 4 + 4
    staggered = [ob for ob in a.obstacles if ob.stagger_m != 0]
    assert len(staggered) == 12
    assert all(ob.side == "both" and ob.kind == "bump" for ob in staggered)
    assert {ob.stagger_m for ob in staggered} == {1.2, -0.8}
    single = [ob for ob in a.obstacles if ob.side != "both"]
    assert len(single) == 8
    assert all(ob.kind == "pothole" for ob in single)
    assert sorted(ob.position_m for ob in single if ob.side == "left") == [100, 300, 500, 700]
    assert sorted(ob.position_m for ob in single if ob.side == "right") == [200, 400, 600, 800]
    assert max(ob.end_m for ob in a.obstacles) <= a.road_length_m


@pytest.mark.parametrize("name", ["track_a", "track_b"])
def test_evaluation_grid_spans_the_out_of_distribution_range(name):
    sc = load_scenario(name)
    assert sc.eval_speeds_kmh == (15.0, 30.0, 60.0, 90.0, 120.0)
    assert sc.eval_total_mass_kg == (3000.0, 5500.0, 9000.0)
    assert sc.sample_rate_hz == 500.0 and sc.substep_hz == 2000.0
    assert sc.sensors == SensorConfig()


def test_with_overrides_changes_only_what_is_given():
    b = load_scenario("track_b")
    assert b.with_overrides() == b
    fast = b.with_overrides(speed_kmh=120)
    assert fast.speed == SpeedProfile.constant(120.0)
    assert fast.obstacles == b.obstacles and fast.seed == b.seed
    heavy = b.with_overrides(total_mass_kg=9000)
    assert heavy.total_mass_kg == 9000.0 and heavy.payload_kg is None
    assert b.total_mass_kg == 5500.0  # the original is untouched
    other = b.with_overrides(seed=7, duration_s=2)
    assert other.seed == 7 and other.duration_s == 2.0
    assert other.run_duration_s() == 2.0
    assert other.run_distance_m() == pytest.approx(2.0 * 60 / 3.6)


def test_payload_override_is_replaced_by_a_total_mass(tmp_path):
    path = _write(tmp_path, MINIMAL.replace('name = "mini"', 'payload_kg = 1000'))
    sc = load_scenario(path)
    assert sc.payload_kg == 1000.0 and sc.total_mass_kg is None
    sc = sc.with_overrides(total_mass_kg=4000)
    assert sc.payload_kg is None and sc.total_mass_kg == 4000.0


def test_run_duration_comes_from_the_road_length():
    b = load_scenario("track_b")
    assert b.duration_s is None
    assert b.run_duration_s() == pytest.approx(900.0 / (60 / 3.6), rel=1e-12)  # 54 s
    assert b.run_distance_m() == pytest.approx(900.0, rel=1e-12)
    assert b.with_overrides(speed_kmh=120).run_duration_s() == pytest.approx(27.0, rel=1e-12)


def test_run_duration_with_a_speed_profile(tmp_path):
    path = _write(tmp_path, """\
        [scenario]
        [speed]
        profile = [[0, 36], [10, 72]]
        [road]
        length_m = 650
        """)
    sc = load_scenario(path)
    assert sc.name == "case"  # the file stem
    # 150 m while accelerating over 10 s, then 500 m at 20 m/s.
    assert sc.run_duration_s() == pytest.approx(35.0, abs=1e-9)
    assert sc.run_distance_m() == pytest.approx(650.0, abs=1e-9)


def test_minimal_scenario_takes_the_defaults(tmp_path):
    sc = load_scenario(_write(tmp_path, MINIMAL))
    assert sc.name == "mini"
    assert sc.vehicle == "lcf_van" and sc.seed == 0
    assert sc.road_class is None and sc.road_length_m is None and sc.obstacles == ()
    assert sc.run_duration_s() == 5.0
    assert sc.eval_speeds_kmh == ()


def test_a_vehicle_file_is_found_next_to_the_scenario(tmp_path):
    (tmp_path / "van2.toml").write_text(vehicle_path("lcf_van").read_text())
    sc = load_scenario(_write(tmp_path, MINIMAL.replace('name = "mini"', 'vehicle = "van2.toml"')))
    assert sc.vehicle == str(tmp_path / "van2.toml")


def test_sensor_and_sim_tables_are_read(tmp_path):
    sc = load_scenario(_write(tmp_path, MINIMAL + """
[sensors]
imu_position_m = [-0.5, 0.2, 1.1]
accel_noise_mps2 = 0.1
bandwidth_hz = 0

[sim]
sample_rate_hz = 250
substep_hz = 1000
lead_in_s = 0
"""))
    assert sc.sensors.imu_position_m == (-0.5, 0.2, 1.1)
    assert sc.sensors.accel_noise_mps2 == 0.1 and sc.sensors.bandwidth_hz == 0.0
    assert sc.sensors.gyro_noise_dps == SensorConfig().gyro_noise_dps
    assert (sc.sample_rate_hz, sc.substep_hz, sc.lead_in_s) == (250.0, 1000.0, 0.0)


ROAD_900 = "\n[road]\nlength_m = 900\n"
OBSTACLE = '\n[[obstacles]]\nkind = "bump"\nposition_m = 10\nheight_m = 0.1\n'

# Each case: the TOML text and fragments the error message must contain.
MALFORMED = {
    "unknown_table": (MINIMAL + "\n[wheather]\nrain = true\n", ["top level", "'wheather'"]),
    "unknown_scenario_key": (MINIMAL.replace("duration_s", "durration_s = 1\nduration_s"),
                             ["[scenario]", "'durration_s'"]),
    "missing_scenario": ("[speed]\nkmh = 30\n" + ROAD_900, ["missing table [scenario]"]),
    "missing_speed": ('[scenario]\nduration_s = 5\n', ["missing table [speed]"]),
    "speed_not_a_table": ('speed = 30\n[scenario]\nduration_s = 5\n', ["[speed]", "table"]),
    "both_kmh_and_profile": (MINIMAL + "profile = [[0, 30], [5, 40]]\n",
                             ["[speed]", "kmh", "profile"]),
    "neither_kmh_nor_profile": ("[scenario]\nduration_s = 5\n[speed]\n",
                                ["[speed]", "kmh", "profile"]),
    "unknown_speed_key": (MINIMAL + "mph = 20\n", ["[speed]", "'mph'"]),
    "kmh_not_a_number": (MINIMAL.replace("kmh = 36", 'kmh = "fast"'),
                         ["[speed]", "kmh", "'fast'"]),
    "bad_profile_point": (MINIMAL.replace("kmh = 36", "profile = [[0, 30], [5]]"),
                          ["[speed]", "profile[1]", "[5]"]),
    "profile_point_string": (MINIMAL.replace("kmh = 36", 'profile = [[0, 30], [5, "x"]]'),
                             ["[speed]", "profile[1]"]),
    "profile_time_not_zero": (MINIMAL.replace("kmh = 36", "profile = [[1, 30], [5, 40]]"),
                              ["[speed]", "time 0"]),
    "profile_speed_zero": (MINIMAL.replace("kmh = 36", "profile = [[0, 30], [5, 0]]"),
                           ["[speed]", "outside"]),
    "unknown_road_class": (MINIMAL + '\n[road]\nclass = "Z"\n', ["[road]", "class", "'Z'"]),
    "unknown_road_key": (MINIMAL + '\n[road]\nlenght_m = 5\n', ["[road]", "'lenght_m'"]),
    "negative_road_length": (MINIMAL + '\n[road]\nlength_m = -5\n',
                             ["[road]", "length_m", "positive"]),
    "neither_duration_nor_length": ("[scenario]\n[speed]\nkmh = 30\n",
                                    ["duration_s", "length_m"]),
    "duration_not_a_number": (MINIMAL.replace("duration_s = 5", 'duration_s = "5 s"'),
                              ["[scenario]", "duration_s", "not a number"]),
    "seed_not_whole": (MINIMAL.replace('name = "mini"', "seed = 1.5"),
                       ["[scenario]", "seed", "whole"]),
    "mass_and_payload": (MINIMAL.replace('name = "mini"', "total_mass_kg = 5000\npayload_kg = 10"),
                         ["[scenario]", "total_mass_kg", "payload_kg"]),
    "bad_obstacle_kind": (MINIMAL + ROAD_900 + OBSTACLE.replace('"bump"', '"speedhump"'),
                          ["[[obstacles]] #1", "kind", "'speedhump'"]),
    "obstacle_without_position": (MINIMAL + ROAD_900 + OBSTACLE.replace("position_m = 10\n", ""),
                                  ["[[obstacles]] #1", "position_m"]),
    "obstacle_position_not_a_number": (
        MINIMAL + ROAD_900 + OBSTACLE.replace("position_m = 10", 'position_m = "10 m"'),
        ["[[obstacles]] #1", "position_m", "not a number"]),
    "obstacle_position_boolean": (
        MINIMAL + ROAD_900 + OBSTACLE.replace("position_m = 10", "position_m = true"),
        ["[[obstacles]] #1", "position_m", "not a number"]),
    "obstacle_unknown_key": (MINIMAL + ROAD_900 + OBSTACLE + "colour = 'red'\n",
                             ["[[obstacles]] #1", "'colour'"]),
    "repeat_without_spacing": (MINIMAL + ROAD_900 + OBSTACLE + "repeat = 3\n",
                               ["[[obstacles]] #1", "repeat", "spacing_m"]),
    "repeat_not_whole": (MINIMAL + ROAD_900 + OBSTACLE + "repeat = 2.5\nspacing_m = 10\n",
                         ["[[obstacles]] #1", "repeat"]),
    "second_obstacle_bad": (MINIMAL + ROAD_900 + OBSTACLE + OBSTACLE.replace("0.1", "-0.1"),
                            ["[[obstacles]] #2", "height_m"]),
    "obstacle_beyond_road_end": (MINIMAL + "\n[road]\nlength_m = 100\n" + OBSTACLE
                                 + "repeat = 3\nspacing_m = 45\n",
                                 ["[[obstacles]]", "position_m = 100", "length_m = 100"]),
    "obstacles_not_array": (MINIMAL + "\n[obstacles]\nkind = 'bump'\n", ["obstacles", "array"]),
    "sensor_list_wrong_length": (MINIMAL + "\n[sensors]\nimu_position_m = [0.0, 1.0]\n",
                                 ["[sensors]", "imu_position_m", "3 numbers"]),
    "sensor_not_a_number": (MINIMAL + "\n[sensors]\ngyro_noise_dps = 'low'\n",
                            ["[sensors]", "gyro_noise_dps"]),
    "sensor_negative": (MINIMAL + "\n[sensors]\naccel_noise_mps2 = -0.1\n",
                        ["accel_noise_mps2", "non-negative"]),
    "sensor_unknown_key": (MINIMAL + "\n[sensors]\nmagnetometer = 1\n",
                           ["[sensors]", "'magnetometer'"]),
    "substep_not_multiple": (MINIMAL + "\n[sim]\nsample_rate_hz = 500\nsubstep_hz = 1250\n",
                             ["[sim]", "substep_hz = 1250", "sample_rate_hz = 500"]),
    "substep_below_rate": (MINIMAL + "\n[sim]\nsample_rate_hz = 500\nsubstep_hz = 250\n",
                           ["[sim]", "substep_hz"]),
    "unknown_sim_key": (MINIMAL + "\n[sim]\nsolver = 'rk4'\n", ["[sim]", "'solver'"]),
    "unknown_evaluation_key": (MINIMAL + "\n[evaluation]\nspeeds = [1]\n",
                               ["[evaluation]", "'speeds'"]),
    "evaluation_not_positive": (MINIMAL + "\n[evaluation]\nspeeds_kmh = [30, 0]\n",
                                ["[evaluation]", "speeds_kmh"]),
    "unknown_vehicle": (MINIMAL.replace('name = "mini"', 'vehicle = "lorry"'),
                        ["[scenario]", "vehicle", "'lorry'", "lcf_van"]),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_scenario_names_the_file_and_the_key(tmp_path, case):
    text, fragments = MALFORMED[case]
    path = _write(tmp_path, text, f"{case}.toml")
    message = _error(path)
    assert message.startswith(f"{path}: "), message
    for fragment in fragments:
        assert fragment in message, (fragment, message)


def test_toml_syntax_error_carries_the_line(tmp_path):
    path = _write(tmp_path, MINIMAL + "\n[road]\nclass = D\n")  # unquoted string, line 9
    message = _error(path)
    assert message.startswith(f"{path}: ")
    assert "line 9" in message


def test_a_broken_vehicle_file_is_reported_through_the_scenario(tmp_path):
    (tmp_path / "bad_van.toml").write_text(
        vehicle_path("lcf_van").read_text().replace("wheelbase_m = 5.0", "wheelbase_m = -5.0"))
    path = _write(tmp_path, MINIMAL.replace('name = "mini"', 'vehicle = "bad_van.toml"'))
    message = _error(path)
    assert message.startswith(f"{path}: [scenario] vehicle")
    assert str(tmp_path / "bad_van.toml") in message and "wheelbase_m" in message


def test_unknown_scenario_name_lists_the_builtins(tmp_path):
    with pytest.raises(InputFileError) as info:
        load_scenario("track_z")
    assert "track_z" in str(info.value)
    assert "track_a" in str(info.value) and "track_b" in str(info.value)


def test_parse_scenario_labels_errors_with_the_source():
    with pytest.raises(InputFileError, match=r"^<mem>: missing table \[speed\]"):
        parse_scenario({"scenario": {"duration_s": 1}}, source="<mem>")


def test_every_road_in_configs_dev_roads_is_a_development_road():
    """The roads models and laws are chosen and diagnosed on share no name, seed or road
    with a test track."""
    from pathlib import Path

    from hil.sim.scenario import which_test_track

    roads = sorted((Path(__file__).parent.parent / "configs/dev-roads").glob("*.toml"))
    assert len(roads) >= 3
    for road in roads:
        assert which_test_track(load_scenario(road)) is None, road.name
