"""load_pvs on generated folders: resampling, gravity, axes, speed, events, malformed files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil.drive import load_drive
from hil.errors import InputFileError
from hil.pvs import LABEL_COLUMNS, AxisMap, SyntheticBump, load_pvs, write_pvs_folder
from hil.units import GRAVITY_MPS2

GPS = "dataset_gps_mpu_left.csv"
LABELS = "dataset_labels.csv"
BUMPS = (SyntheticBump(10.0, "speed_bump_asphalt", 0.5),
         SyntheticBump(20.0, "speed_bump_cobblestone", 1.2))


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return write_pvs_folder(tmp_path_factory.mktemp("pvs") / "PVS 9", duration_s=30.0, seed=9,
                            bumps=BUMPS)


def _tone_amplitude(x: np.ndarray, t_s: np.ndarray, freq_hz: float) -> float:
    c = np.exp(-2j * np.pi * freq_hz * t_s)
    return float(2 * np.abs(np.mean(x * c)))


def test_a_generated_folder_loads_at_500_hz(folder):
    rec = load_pvs(folder)
    assert rec.sample_rate_hz == 500.0
    assert rec.meta["original_rows"] == 3000
    assert rec.n_samples == 5 * 3000
    np.testing.assert_allclose(rec.time_s[:3], [0.0, 0.002, 0.004])
    assert rec.duration_s == pytest.approx(30.0)
    assert rec.meta["source"] == "pvs" and rec.meta["folder"] == "PVS 9"
    assert rec.meta["side"] == "left" and rec.meta["sensor"] == "dashboard"
    assert rec.meta["axis_map"] == "x=x,y=y,z=z"
    assert rec.meta["jitter"]["step_max_s"] == pytest.approx(0.01)
    assert rec.meta["warnings"] == []
    assert "all four" in rec.meta["derived"]["wheel_speed_mps"]
    assert rec.extras["labels"].dtype == np.uint8
    assert rec.extras["labels"].shape == (15000, 14)
    assert rec.meta["label_names"] == list(LABEL_COLUMNS)


def test_saved_record_round_trips(folder, tmp_path):
    rec = load_pvs(folder, side="right", sensor="below_suspension")
    back = load_drive(rec.save(tmp_path / "d.npz"))
    np.testing.assert_array_equal(back.heave_accel_mps2, rec.heave_accel_mps2)
    assert [(e.time_s, e.kind, e.duration_s) for e in back.events] == [
        (e.time_s, e.kind, e.duration_s) for e in rec.events]
    assert back.meta["side"] == "right"


def test_a_sinusoid_survives_resampling_without_images(tmp_path):
    n = 2000  # 20 s
    t_s = np.arange(n) / 100.0
    tone = np.zeros((n, 3))
    tone[:, 2] = np.sin(2 * np.pi * 5.0 * t_s)
    folder = write_pvs_folder(tmp_path, duration_s=20.0, seed=0, bumps=(), noise=False,
                              add_accel_mps2=tone)
    rec = load_pvs(folder)
    mid = slice(2500, 7500)  # 10 s away from the edges: 50 whole periods
    heave, t = rec.heave_accel_mps2[mid], rec.time_s[mid]
    assert _tone_amplitude(heave, t, 5.0) == pytest.approx(1.0, rel=0.02)
    spectrum = np.abs(np.fft.rfft(heave)) / len(heave) * 2
    freqs = np.fft.rfftfreq(len(heave), 1 / 500.0)
    images = spectrum[(freqs >= 95) & (freqs <= 105)].max()
    assert images < 1e-3  # the 95 Hz image is attenuated by more than 60 dB
    # The check can fail: a zero-order hold leaves a strong 95 Hz image.
    held = np.repeat(tone[:, 2], 5)[mid]
    held_spectrum = np.abs(np.fft.rfft(held)) / len(held) * 2
    assert held_spectrum[(freqs >= 95) & (freqs <= 105)].max() > 0.03


def test_gravity_is_removed_from_heave_only(folder):
    rec = load_pvs(folder)
    quiet = slice(0, 4000)  # first 8 s, before the first bump
    assert rec.imu_accel_mps2[quiet, 2].mean() == pytest.approx(GRAVITY_MPS2, abs=0.02)
    assert abs(rec.heave_accel_mps2[quiet].mean()) < 0.01
    assert abs(rec.heave_accel_mps2.mean()) < 0.01
    assert rec.heave_accel_mps2[quiet].std() < 0.05
    assert rec.meta["gravity_mean_mps2"][2] == pytest.approx(GRAVITY_MPS2, abs=0.02)
    assert rec.meta["gravity_window_s"] == pytest.approx(4.0, abs=0.01)


def test_axis_map_permutes_and_negates_acc_and_gyro(tmp_path):
    n = 1000
    accel = np.tile([1.0, 2.0, 0.0], (n, 1))
    rate_degps = np.tile([10.0, 20.0, 30.0], (n, 1))
    mount = "x=-y,y=x,z=z"
    folder = write_pvs_folder(tmp_path, duration_s=10.0, seed=0, bumps=(), noise=False,
                              mounting=mount, add_accel_mps2=accel, add_rate_degps=rate_degps)
    header = (folder / GPS).read_text().splitlines()[0].split(",")
    first = [float(v) for v in (folder / GPS).read_text().splitlines()[1].split(",")]
    # vehicle x = -sensor y, vehicle y = sensor x: the file holds sensor (x, y) = (2, -1).
    assert first[header.index("acc_x_dashboard")] == pytest.approx(2.0)
    assert first[header.index("acc_y_dashboard")] == pytest.approx(-1.0)
    assert first[header.index("gyro_x_dashboard")] == pytest.approx(20.0)
    assert first[header.index("gyro_y_dashboard")] == pytest.approx(-10.0)

    rec = load_pvs(folder, axes=AxisMap.parse(mount))
    np.testing.assert_allclose(rec.imu_accel_mps2.mean(axis=0), [1.0, 2.0, GRAVITY_MPS2],
                               atol=1e-4)
    np.testing.assert_allclose(rec.imu_rate_radps.mean(axis=0), np.deg2rad([10, 20, 30]),
                               atol=1e-5)
    assert rec.roll_rate_radps.mean() == pytest.approx(np.deg2rad(10.0), abs=1e-5)
    assert rec.pitch_rate_radps.mean() == pytest.approx(np.deg2rad(20.0), abs=1e-5)
    assert rec.meta["axis_map"] == mount

    wrong = load_pvs(folder, axes="x=x,y=y,z=z")  # identity on that mount: x and y swapped
    np.testing.assert_allclose(wrong.imu_accel_mps2.mean(axis=0)[:2], [2.0, -1.0], atol=1e-4)


def test_an_improper_axis_map_is_rejected(folder):
    with pytest.raises(ValueError, match="determinant is -1"):
        load_pvs(folder, axes="x=y,y=x,z=z")


def test_a_rotated_mount_with_its_map_gives_the_identity_drive(tmp_path):
    plain = load_pvs(write_pvs_folder(tmp_path / "a", duration_s=8.0, seed=5))
    mount = "x=z,y=y,z=-x"
    rotated = load_pvs(write_pvs_folder(tmp_path / "b", duration_s=8.0, seed=5, mounting=mount),
                       axes=mount)
    np.testing.assert_allclose(rotated.imu_accel_mps2, plain.imu_accel_mps2, atol=1e-5)
    np.testing.assert_allclose(rotated.heave_accel_mps2, plain.heave_accel_mps2, atol=1e-5)
    np.testing.assert_allclose(rotated.pitch_rate_radps, plain.pitch_rate_radps, atol=1e-6)


def test_speed_is_interpolated_between_gps_fixes(tmp_path):
    folder = write_pvs_folder(tmp_path, duration_s=6.0, seed=0, bumps=(),
                              speed_mps=[0.0, 10.0, 20.0, 10.0], gps_first_fix_row=37)
    rec = load_pvs(folder)
    # Fix k > 0 first appears on row 37 + 100 k (t = 0.37 + k s); fix 0 fills rows 0..136.
    at = {t: rec.vehicle_speed_mps[round(t * 500)]
          for t in (0.0, 0.822, 1.37, 1.87, 2.37, 2.87, 3.37, 5.5)}
    expected = {0.0: 0.0, 0.822: 6.0, 1.37: 10.0, 1.87: 15.0, 2.37: 20.0, 2.87: 15.0,
                3.37: 10.0, 5.5: 10.0}
    assert at == pytest.approx(expected, abs=1e-9)
    file_speed = np.loadtxt(folder / GPS, delimiter=",", skiprows=1, usecols=31)
    held = np.repeat(file_speed, 5)  # what holding each fix (as the file does) would give
    assert np.abs(held - rec.vehicle_speed_mps).max() > 4.0
    assert rec.wheel_speed_mps.shape == (3000, 4)
    np.testing.assert_array_equal(rec.wheel_speed_mps, np.tile(rec.vehicle_speed_mps[:, None],
                                                               (1, 4)))


def test_bump_labels_become_events_and_match_the_shocks(folder):
    rec = load_pvs(folder)
    assert [(e.kind, e.side) for e in rec.events] == [("speed_bump_asphalt", "both"),
                                                      ("speed_bump_cobblestone", "both")]
    assert [e.time_s for e in rec.events] == pytest.approx([10.0, 20.0])
    assert [e.duration_s for e in rec.events] == pytest.approx([0.5, 1.2])
    col = LABEL_COLUMNS.index("speed_bump_asphalt")
    labels = rec.extras["labels"][:, col]
    assert np.flatnonzero(labels).tolist() == list(range(5000, 5250))
    for event in rec.events:
        i = round(event.time_s * 500)
        assert np.abs(rec.heave_accel_mps2[i:i + 500]).max() > 2.0
        assert np.abs(rec.heave_accel_mps2[i - 1500:i - 100]).max() < 0.5


@pytest.mark.slow
def test_a_drive_of_130k_rows_loads_whole(tmp_path):
    """A full-length drive (PVS 9 has 91 555 rows): every row and event survives. Its load
    time (about 3 s here) is a benchmark figure, not asserted."""
    small = write_pvs_folder(tmp_path / "small", duration_s=10.0, seed=1)
    big = tmp_path / "big"
    big.mkdir()
    lines = (small / GPS).read_text().splitlines()
    body = [line.split(",", 1) for line in lines[1:]]
    start = float(body[0][0])
    out = [lines[0]]
    for k in range(130):
        out += [f"{start + (k * 1000 + i) * 0.01:.2f},{rest}" for i, (_, rest) in enumerate(body)]
    (big / GPS).write_text("\n".join(out) + "\n")
    label_lines = (small / LABELS).read_text().splitlines()
    (big / LABELS).write_text("\n".join(label_lines[:1] + label_lines[1:] * 130) + "\n")
    rec = load_pvs(big)
    assert rec.meta["original_rows"] == 130_000 and len(rec.events) == 260
    assert rec.n_samples == 5 * 130_000


# --- malformed inputs ----------------------------------------------------------------------


@pytest.fixture
def small(tmp_path) -> Path:
    return write_pvs_folder(tmp_path / "PVS 1", duration_s=5.0, seed=1,
                            bumps=(SyntheticBump(2.0),))


def _edit(path: Path, fn) -> None:
    lines = path.read_text().splitlines()
    fn(lines)
    path.write_text("\n".join(lines) + "\n")


def _set_cell(lines: list[str], line_no: int, column: str, value: str) -> None:
    col = lines[0].split(",").index(column)
    fields = lines[line_no - 1].split(",")
    fields[col] = value
    lines[line_no - 1] = ",".join(fields)


def _expect(folder: Path, *fragments: str) -> str:
    with pytest.raises(InputFileError) as info:
        load_pvs(folder)
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_missing_column_is_named(small):
    _edit(small / GPS, lambda ls: ls.__setitem__(0, ls[0].replace("acc_z_dashboard,", "")))
    _expect(small, GPS, "line 1", "acc_z_dashboard")


def test_missing_label_column_is_named(small):
    _edit(small / LABELS, lambda ls: ls.__setitem__(0, ls[0].replace("speed_bump_asphalt",
                                                                      "bump")))
    _expect(small, LABELS, "line 1", "speed_bump_asphalt")


def test_nan_and_empty_cells_report_first_line_and_count(small):
    def edit(ls):
        _set_cell(ls, 100, "acc_z_dashboard", "nan")
        _set_cell(ls, 150, "acc_z_dashboard", "")
        _set_cell(ls, 160, "mag_x_dashboard", "")  # an unused column: ignored
    _edit(small / GPS, edit)
    _expect(small, GPS, "line 100:", "acc_z_dashboard", "2 such")


def test_non_numeric_cell(small):
    _edit(small / GPS, lambda ls: _set_cell(ls, 57, "gyro_y_dashboard", "abc"))
    _expect(small, GPS, "line 57:", "gyro_y_dashboard", "'abc'")


def test_non_monotonic_timestamp(small):
    def edit(ls):
        ls[199] = ls[198].split(",", 1)[0] + "," + ls[199].split(",", 1)[1]
    _edit(small / GPS, edit)
    _expect(small, GPS, "line 200:", "line 199")


def test_a_gap_in_the_timestamps(small):
    for name in (GPS, LABELS):
        _edit(small / name, lambda ls: ls.__delitem__(slice(299, 305)))
    _expect(small, GPS, "line 300:", "0.07 s", "samples are missing")


def test_truncated_last_line_is_dropped_and_recorded(small):
    _edit(small / GPS, lambda ls: ls.__setitem__(-1, ls[-1][: len(ls[-1]) // 2]))
    rec = load_pvs(small)
    assert rec.meta["original_rows"] == 499
    assert rec.n_samples == 5 * 499
    warnings = " ".join(rec.meta["warnings"])
    assert f"{GPS}: dropped truncated final line 501" in warnings
    assert f"{LABELS}: ignored line 501" in warnings


def test_truncated_line_in_the_middle_is_an_error(small):
    _edit(small / GPS, lambda ls: ls.__setitem__(249, ls[249][:40]))
    _expect(small, GPS, "line 250 has", "header (line 1) has 32")


def test_label_row_count_mismatch(small):
    _edit(small / LABELS, lambda ls: ls.__delitem__(slice(-3, None)))
    _expect(small, LABELS, GPS, "line 499", "497 data row(s)")


def test_labels_must_be_zero_or_one(small):
    _edit(small / LABELS, lambda ls: _set_cell(ls, 42, "dirt_road", "2"))
    _expect(small, LABELS, "line 42:")


@pytest.mark.parametrize("name", [GPS, LABELS])
def test_missing_file(small, name):
    (small / name).unlink()
    _expect(small, name, "no such file")


def test_missing_folder(tmp_path):
    with pytest.raises(InputFileError, match="no such folder"):
        load_pvs(tmp_path / "PVS 10")
