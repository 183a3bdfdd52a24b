"""Vehicle parameter sets: the seed paper's LCF van, loading cases, file validation.

The LCF van figures (5500 kg at nominal load, whole-vehicle CoM 1.18 m, wheelbase 5.0 m) are
the seed paper's section 3.1.1; the ride-frequency bands are those the vehicle files say they
were chosen for (cars 1.0-1.6 Hz body, 10-15 Hz wheel hop).
"""

from __future__ import annotations

import itertools
import math
import re
from pathlib import Path

import pytest

from hil.errors import InputFileError
from hil.sim.params import (
    GRAVITY_MPS2,
    builtin_vehicles,
    load_vehicle,
    read_vehicle_file,
    vehicle_path,
)

LCF_VAN_TOML = vehicle_path("lcf_van").read_text()


def test_builtin_vehicles_are_listed():
    names = builtin_vehicles()
    assert names == sorted(names)
    assert {"lcf_van", "passenger_car"} <= set(names)
    for name in names:
        assert vehicle_path(name).is_file()


def test_lcf_van_nominal_load_matches_the_seed_paper():
    van = load_vehicle("lcf_van")
    assert van.name == "lcf_van"
    assert van.total_mass_kg == pytest.approx(5500.0, abs=1e-9)
    assert van.payload_kg == pytest.approx(2500.0)
    assert van.vehicle_cg_height_m == pytest.approx(1.18, abs=0.01)
    assert van.wheelbase_m == 5.0
    # The sprung CoM sits higher than the whole-vehicle one (the wheels pull it down).
    assert van.cg_height_m > van.vehicle_cg_height_m
    # The default equals the explicit nominal total.
    assert load_vehicle("lcf_van", total_mass_kg=5500.0) == van


@pytest.mark.parametrize("total", [3000.0, 5500.0, 9000.0])
def test_total_mass_gives_that_total(total):
    van = load_vehicle("lcf_van", total_mass_kg=total)
    assert van.total_mass_kg == pytest.approx(total, rel=1e-12)
    unsprung = sum(van.unsprung_mass_kg)
    assert van.sprung_mass_kg + unsprung == pytest.approx(total, rel=1e-12)
    assert van.payload_kg == pytest.approx(total - 3000.0, abs=1e-9)  # empty van is 3000 kg


def test_payload_kg_is_an_alternative_to_total_mass():
    by_payload = load_vehicle("lcf_van", payload_kg=1000.0)
    assert by_payload.total_mass_kg == pytest.approx(4000.0)
    assert by_payload == load_vehicle("lcf_van", total_mass_kg=4000.0)
    with pytest.raises(ValueError, match="not both"):
        load_vehicle("lcf_van", total_mass_kg=4000.0, payload_kg=1000.0)


def test_body_frequency_falls_with_mass_and_wheel_hop_does_not_change():
    light, nominal, heavy = (load_vehicle("lcf_van", total_mass_kg=m)
                             for m in (3000.0, 5500.0, 9000.0))
    fl, fn, fh = (v.ride_frequencies_hz() for v in (light, nominal, heavy))
    for axle in (0, 1):  # body front, body rear
        assert fl[axle] > fn[axle] > fh[axle]
    # Uncoupled wheel hop: sqrt((ks + kt) / mu) / 2π, independent of the sprung load.
    for axle in (2, 3):
        assert fl[axle] == pytest.approx(fn[axle], rel=1e-12)
        assert fh[axle] == pytest.approx(fn[axle], rel=1e-12)
    ks, kt, mu = 126000.0, 800000.0, 125.0
    assert fn[2] == pytest.approx(math.sqrt((ks + kt) / mu) / (2 * math.pi), rel=1e-12)
    # The van's files claim truck ride frequencies: body 1.2-2 Hz loaded, hop 10-15 Hz.
    assert 1.2 < fn[0] < 2.0 and 1.2 < fn[1] < 2.0
    assert 10.0 < fn[2] < 15.0 and 10.0 < fn[3] < 15.0


def test_body_frequency_follows_the_series_spring_formula():
    van = load_vehicle("lcf_van")
    springs = van.static_spring_load_n()
    ks, kt = van.spring_n_per_m[0], van.tyre_stiffness_n_per_m[0]
    m_corner = springs[0] / GRAVITY_MPS2
    expected = math.sqrt(ks * kt / (ks + kt) / m_corner) / (2 * math.pi)
    assert van.ride_frequencies_hz()[0] == pytest.approx(expected, rel=1e-12)


def test_passenger_car_ride_frequencies_are_those_of_a_car():
    car = load_vehicle("passenger_car")
    body_f, body_r, hop_f, hop_r = car.ride_frequencies_hz()
    assert 1.0 <= body_f <= 1.6 and 1.0 <= body_r <= 1.6
    assert 10.0 <= hop_f <= 15.0 and 10.0 <= hop_r <= 15.0


@pytest.mark.parametrize(("name", "total"), [
    ("lcf_van", None), ("lcf_van", 3000.0), ("lcf_van", 9000.0),
    ("passenger_car", None), ("passenger_car", 1400.0),
])
def test_static_loads_carry_the_whole_weight(name, total):
    v = load_vehicle(name, total_mass_kg=total)
    weight = v.total_mass_kg * GRAVITY_MPS2
    assert sum(v.static_tyre_load_n()) == pytest.approx(weight, rel=1e-9)
    assert sum(v.static_spring_load_n()) == pytest.approx(v.sprung_mass_kg * GRAVITY_MPS2,
                                                          rel=1e-9)
    # Left and right share equally; the moment balance about the CoM is zero.
    loads = v.static_spring_load_n()
    assert loads[0] == loads[1] and loads[2] == loads[3]
    moment = sum(f * x for f, x in zip(loads, v.corner_x_m, strict=True))
    assert moment == pytest.approx(0.0, abs=1e-9 * weight * v.wheelbase_m)


def test_corner_positions_front_positive_x_left_positive_y():
    van = load_vehicle("lcf_van")
    x, y = van.corner_x_m, van.corner_y_m
    assert x[0] > 0 and x[1] > 0 and x[2] < 0 and x[3] < 0  # FL FR RL RR
    assert x[0] - x[2] == pytest.approx(van.wheelbase_m)
    assert x[0] == pytest.approx(van.cg_behind_front_axle_m)
    assert y[0] > 0 and y[2] > 0 and y[1] < 0 and y[3] < 0
    assert y[0] - y[1] == pytest.approx(van.track_front_m)
    assert y[2] - y[3] == pytest.approx(van.track_rear_m)


def test_payload_moves_the_centre_of_mass_towards_the_load_box():
    empty, heavy = (load_vehicle("lcf_van", total_mass_kg=m) for m in (3000.0, 9000.0))
    assert empty.cg_behind_front_axle_m == pytest.approx(1.90)
    assert empty.cg_height_m == pytest.approx(0.95)
    # Sprung CoM: mass-weighted mean of the curb body (1.90, 0.95) and the box (3.10, 1.61).
    m0, mp = 2300.0, 6000.0
    assert heavy.cg_behind_front_axle_m == pytest.approx((m0 * 1.90 + mp * 3.10) / (m0 + mp))
    assert heavy.cg_height_m == pytest.approx((m0 * 0.95 + mp * 1.61) / (m0 + mp))


def test_inertia_grows_with_payload_by_the_parallel_axis_theorem():
    masses = [3000.0, 4000.0, 5500.0, 7000.0, 9000.0]
    vans = [load_vehicle("lcf_van", total_mass_kg=m) for m in masses]
    pitch = [v.pitch_inertia_kgm2 for v in vans]
    roll = [v.roll_inertia_kgm2 for v in vans]
    assert all(b > a for a, b in itertools.pairwise(pitch))
    assert all(b > a for a, b in itertools.pairwise(roll))
    # Empty: exactly the curb inertias.
    assert pitch[0] == pytest.approx(5800.0) and roll[0] == pytest.approx(1150.0)
    # Nominal load, by hand: curb part moved to the new CoM plus the box (own + offset).
    m0, mp, x0, z0, xp, zp = 2300.0, 2500.0, 1.90, 0.95, 3.10, 1.61
    xc, zc = (m0 * x0 + mp * xp) / (m0 + mp), (m0 * z0 + mp * zp) / (m0 + mp)
    iyy = (5800.0 + m0 * ((x0 - xc) ** 2 + (z0 - zc) ** 2)
           + mp * (4.2**2 + 1.4**2) / 12 + mp * ((xp - xc) ** 2 + (zp - zc) ** 2))
    ixx = 1150.0 + m0 * (z0 - zc) ** 2 + mp * (2.0**2 + 1.4**2) / 12 + mp * (zp - zc) ** 2
    assert vans[2].pitch_inertia_kgm2 == pytest.approx(iyy, rel=1e-12)
    assert vans[2].roll_inertia_kgm2 == pytest.approx(ixx, rel=1e-12)


def test_bump_stop_clearance_shrinks_with_load_and_overload_is_refused():
    masses = [3000.0, 4500.0, 5500.0, 7000.0, 9000.0]
    vans = [load_vehicle("lcf_van", total_mass_kg=m) for m in masses]
    assert vans[0].bump_stop_clearance_m == pytest.approx((0.12,) * 4)
    assert vans[0].rebound_clearance_m == pytest.approx((0.10,) * 4)
    for corner in range(4):
        bump = [v.bump_stop_clearance_m[corner] for v in vans]
        assert all(b < a for a, b in itertools.pairwise(bump)), bump
        # What the bump stop loses, the rebound stop gains (same spring sag).
        for v in vans:
            total = v.bump_stop_clearance_m[corner] + v.rebound_clearance_m[corner]
            assert total == pytest.approx(0.22)
    # Sag of a front corner at nominal load, by hand: extra spring load / spring rate.
    van = vans[2]
    sag_front = (van.static_spring_load_n()[0] - 2300.0 * GRAVITY_MPS2 * 3.1 / 5.0 / 2) / 126000
    assert van.bump_stop_clearance_m[0] == pytest.approx(0.12 - sag_front, rel=1e-9)
    # A car loaded far beyond its design would sit on its bump stops: refused, naming
    # the file and the corner.
    for total in (3000.0, 9000.0):
        with pytest.raises(InputFileError, match=r"passenger_car\.toml.*bump stop"):
            load_vehicle("passenger_car", total_mass_kg=total)
    assert min(load_vehicle("passenger_car", total_mass_kg=1400.0).bump_stop_clearance_m) > 0


def test_mass_below_the_empty_vehicle_names_the_file():
    with pytest.raises(InputFileError) as info:
        load_vehicle("lcf_van", total_mass_kg=2999.0)
    message = str(info.value)
    assert str(vehicle_path("lcf_van")) in message
    assert "2999" in message and "3000" in message
    with pytest.raises(InputFileError, match="must not be negative"):
        load_vehicle("lcf_van", payload_kg=-1.0)


def test_a_vehicle_file_path_loads_like_the_builtin(tmp_path):
    path = tmp_path / "my_van.toml"
    path.write_text(LCF_VAN_TOML.replace('name = "lcf_van"\n', ""))
    van = load_vehicle(path, total_mass_kg=6000.0)
    assert van.name == "my_van"  # the file stem when the file has no name
    builtin = load_vehicle("lcf_van", total_mass_kg=6000.0)
    assert van.as_dict() | {"name": "lcf_van"} == builtin.as_dict()


def test_an_unknown_vehicle_lists_the_builtins(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(InputFileError) as info:
        load_vehicle(missing)
    assert str(missing) in str(info.value)
    assert "lcf_van" in str(info.value) and "passenger_car" in str(info.value)


def _drop_table(text: str, table: str) -> str:
    """The van file without one [table] and its keys."""
    return re.sub(rf"^\[{table}\]\n(?:(?!\[).*\n)*", "", text, flags=re.M)


def _set_key(text: str, key: str, value: str) -> str:
    out, n = re.subn(rf"^{key}\s*=.*$", f"{key} = {value}", text, flags=re.M)
    assert n == 1, key
    return out


def _drop_key(text: str, key: str) -> str:
    out, n = re.subn(rf"^{key}\s*=.*\n", "", text, flags=re.M)
    assert n == 1, key
    return out


MALFORMED = {
    "missing_table": (_drop_table(LCF_VAN_TOML, "tyres"), ["[tyres]", "missing"]),
    "missing_key": (_drop_key(LCF_VAN_TOML, "cg_height_m"), ["[curb]", "cg_height_m"]),
    "not_a_number": (_set_key(LCF_VAN_TOML, "wheelbase_m", '"5 m"'),
                     ["[geometry]", "wheelbase_m", "not a number"]),
    "boolean": (_set_key(LCF_VAN_TOML, "rolling_radius_m", "true"),
                ["[tyres]", "rolling_radius_m", "not a number"]),
    "negative": (_set_key(LCF_VAN_TOML, "spring_rear_n_per_m", "-189000.0"),
                 ["[suspension]", "spring_rear_n_per_m", "positive"]),
    "zero": (_set_key(LCF_VAN_TOML, "sprung_mass_kg", "0"),
             ["[curb]", "sprung_mass_kg", "positive"]),
    "infinite": (_set_key(LCF_VAN_TOML, "width_m", "inf"), ["[payload]", "width_m"]),
    "unknown_key": (LCF_VAN_TOML.replace("[geometry]\n", "[geometry]\nwheel_base = 5.0\n"),
                    ["[geometry]", "wheel_base", "unknown"]),
    "syntax_error": (LCF_VAN_TOML.replace("track_rear_m = 1.60", "track_rear_m = = 1.60"),
                     ["line 13"]),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_vehicle_file_names_the_file_and_the_key(tmp_path, case):
    text, fragments = MALFORMED[case]
    assert text != LCF_VAN_TOML
    path = tmp_path / f"{case}.toml"
    path.write_text(text)
    for call in (read_vehicle_file, load_vehicle):
        with pytest.raises(InputFileError) as info:
            call(path)
        message = str(info.value)
        assert message.startswith(f"{path}: "), message
        for fragment in fragments:
            assert fragment in message, (fragment, message)


def test_zero_is_allowed_where_the_file_format_allows_it(tmp_path):
    path = tmp_path / "bare.toml"
    text = _set_key(LCF_VAN_TOML, "nominal_kg", "0")
    text = _set_key(text, "anti_roll_front_nm_per_rad", "0")
    text = _set_key(text, "damping_front_ns_per_m", "0")
    path.write_text(text)
    van = load_vehicle(path)
    assert van.payload_kg == 0.0
    assert van.total_mass_kg == pytest.approx(3000.0)
    assert van.anti_roll_front_nm_per_rad == 0.0


def test_centre_of_mass_outside_the_wheelbase_is_refused(tmp_path):
    path = tmp_path / "tail_heavy.toml"
    path.write_text(_set_key(LCF_VAN_TOML, "cg_behind_front_axle_m", "5.5"))
    with pytest.raises(InputFileError, match="outside the wheelbase") as info:
        load_vehicle(path, total_mass_kg=3000.0)
    assert str(path) in str(info.value)


def test_the_shipped_files_pass_their_own_validation():
    for name in builtin_vehicles():
        raw = read_vehicle_file(name)
        assert raw["name"] == name
        assert Path(raw["_path"]).name == f"{name}.toml"
