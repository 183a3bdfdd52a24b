"""The PVS column layout, the axis map, and the synthetic folder writer."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from hil.pvs import (
    GPS_MPU_COLUMNS,
    LABEL_COLUMNS,
    AxisMap,
    SyntheticBump,
    gps_mpu_file,
    write_pvs_folder,
)
from hil.pvs.layout import DEFAULT_START_EPOCH_S
from hil.units import GRAVITY_MPS2


def _read(path) -> tuple[list[str], np.ndarray]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


def test_gps_mpu_columns_are_the_dataset_s_32_in_order():
    assert len(GPS_MPU_COLUMNS) == len(set(GPS_MPU_COLUMNS)) == 32
    assert GPS_MPU_COLUMNS[:4] == ("timestamp", "acc_x_dashboard", "acc_y_dashboard",
                                   "acc_z_dashboard")
    assert GPS_MPU_COLUMNS[9] == "acc_z_below_suspension"
    assert GPS_MPU_COLUMNS[10] == "gyro_x_dashboard"
    assert GPS_MPU_COLUMNS[18] == "gyro_z_below_suspension"
    assert GPS_MPU_COLUMNS[19:25] == (
        "mag_x_dashboard", "mag_y_dashboard", "mag_z_dashboard",
        "mag_x_above_suspension", "mag_y_above_suspension", "mag_z_above_suspension")
    assert GPS_MPU_COLUMNS[25:] == ("temp_dashboard", "temp_above_suspension",
                                    "temp_below_suspension", "timestamp_gps", "latitude",
                                    "longitude", "speed")


def test_label_columns():
    assert len(LABEL_COLUMNS) == 14
    assert LABEL_COLUMNS[5:8] == ("no_speed_bump", "speed_bump_asphalt", "speed_bump_cobblestone")
    assert LABEL_COLUMNS[-1] == "bad_road_right"


def test_axis_map_parse_matrix_and_text():
    m = AxisMap.parse(" x = -y, y=x ,z=+z")
    assert (m.x, m.y, m.z) == ("-y", "x", "z")
    assert str(m) == "x=-y,y=x,z=z"
    np.testing.assert_array_equal(m.matrix, [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    s = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(m.to_vehicle(s), [[-2.0, 1.0, 3.0]])
    np.testing.assert_array_equal(m.to_sensor(m.to_vehicle(s)), s)
    np.testing.assert_array_equal(AxisMap().matrix, np.eye(3))


@pytest.mark.parametrize("text, fragment", [
    ("x=y,y=x,z=z", "determinant is -1"),
    ("x=-x,y=y,z=z", "determinant is -1"),
    ("x=x,y=x,z=z", "exactly once"),
    ("x=x,y=y", "vehicle z not given"),
    ("x=x,x=y,z=z", "given twice"),
    ("x=w,y=y,z=z", "not like 'x=-y'"),
])
def test_axis_map_rejects_what_is_not_a_rotation(text, fragment):
    with pytest.raises(ValueError, match=fragment):
        AxisMap.parse(text)


def test_writer_is_deterministic_and_follows_the_layout(tmp_path):
    a = write_pvs_folder(tmp_path / "a", duration_s=12.0, seed=3)
    b = write_pvs_folder(tmp_path / "b", duration_s=12.0, seed=3)
    c = write_pvs_folder(tmp_path / "c", duration_s=12.0, seed=4)
    for name in (gps_mpu_file("left"), gps_mpu_file("right"), "dataset_labels.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
    assert (a / "dataset_gps_mpu_left.csv").read_bytes() != (
        c / "dataset_gps_mpu_left.csv").read_bytes()
    assert (a / "dataset_gps_mpu_left.csv").read_bytes() != (
        a / "dataset_gps_mpu_right.csv").read_bytes()

    header, data = _read(a / "dataset_gps_mpu_left.csv")
    assert tuple(header) == GPS_MPU_COLUMNS
    assert data.shape == (1200, 32)
    assert data[0, 0] == DEFAULT_START_EPOCH_S
    np.testing.assert_allclose(np.diff(data[:, 0]), 0.01, atol=1e-6)
    first_line = (a / "dataset_gps_mpu_left.csv").read_text().splitlines()[1]
    assert first_line.split(",")[0] == f"{DEFAULT_START_EPOCH_S:.2f}"
    z = data[:, header.index("acc_z_dashboard")]
    assert abs(np.median(z) - GRAVITY_MPS2) < 0.02
    label_header, labels = _read(a / "dataset_labels.csv")
    assert tuple(label_header) == LABEL_COLUMNS and labels.shape == (1200, 14)


def test_writer_gps_speed_is_held_between_1hz_fixes(tmp_path):
    folder = write_pvs_folder(tmp_path, duration_s=5.0, seed=0, speed_mps=[3.0, 4.0, 5.0],
                              gps_first_fix_row=20)
    header, data = _read(folder / "dataset_gps_mpu_left.csv")
    speed = data[:, header.index("speed")]
    fix_time = data[:, header.index("timestamp_gps")]
    changes = np.flatnonzero(np.diff(fix_time)) + 1
    np.testing.assert_array_equal(changes, [120, 220, 320, 420])
    np.testing.assert_array_equal(speed[[0, 119, 120, 219, 220, 499]], [3, 3, 4, 4, 5, 5])


def test_writer_mounting_rotates_gravity_into_sensor_axes(tmp_path):
    folder = write_pvs_folder(tmp_path, duration_s=3.0, seed=1, mounting="x=z,y=y,z=-x",
                              noise=False, bumps=())
    header, data = _read(folder / "dataset_gps_mpu_left.csv")
    for sensor in ("dashboard", "above_suspension", "below_suspension"):
        acc = data[:, [header.index(f"acc_{a}_{sensor}") for a in "xyz"]]
        np.testing.assert_allclose(acc.mean(axis=0), [-GRAVITY_MPS2, 0.0, 0.0], atol=1e-6)


def test_writer_labels_mark_bumps_and_shocks(tmp_path):
    bumps = (SyntheticBump(2.0, "speed_bump_asphalt", 0.5),
             SyntheticBump(6.0, "speed_bump_cobblestone", 1.2))
    folder = write_pvs_folder(tmp_path, duration_s=9.0, seed=2, bumps=bumps, noise=False)
    header, labels = _read(folder / "dataset_labels.csv")
    asphalt = labels[:, header.index("speed_bump_asphalt")]
    cobble = labels[:, header.index("speed_bump_cobblestone")]
    assert np.flatnonzero(asphalt).tolist() == list(range(200, 250))
    assert np.flatnonzero(cobble).tolist() == list(range(600, 720))
    np.testing.assert_array_equal(labels[:, header.index("no_speed_bump")],
                                  1 - asphalt - cobble)
    gps_header, data = _read(folder / "dataset_gps_mpu_left.csv")
    z = data[:, gps_header.index("acc_z_dashboard")] - GRAVITY_MPS2
    assert np.abs(z[:200]).max() < 1e-6  # quiet before the first bump
    assert 2.5 < z[200:260].max() < 4.5
    with pytest.raises(ValueError, match="bump kind"):
        write_pvs_folder(tmp_path / "x", duration_s=2.0, seed=0,
                         bumps=(SyntheticBump(1.0, "pothole"),))
