"""``hil sim``: scenario in, drive record (and plot) out, reproducible bytes, one-line errors.

Runs are 2 s of simulated time (plus the scenario's lead-in) so the file stays fast.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil.cli import SUBCOMMANDS, main
from hil.drive import load_drive
from hil.errors import HilError
from tests.cli_run import run_cli

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"




def test_sim_is_a_subcommand():
    assert "sim" in SUBCOMMANDS


@pytest.fixture(scope="module")
def track_b_run(tmp_path_factory):
    """One 2 s run of track B, written twice to compare bytes."""
    folder = tmp_path_factory.mktemp("sim")
    paths = [folder / "b1.npz", folder / "b2.npz"]
    rcs = [main(["sim", "track_b", "--duration-s", "2", "--out", str(p)]) for p in paths]
    return rcs, paths


def test_track_b_writes_a_loadable_500_hz_record(track_b_run):
    rcs, (path, _) = track_b_run
    assert rcs[0] == 0
    record = load_drive(path)
    assert record.n_samples == 1000
    assert record.sample_rate_hz == 500.0
    assert record.duration_s == pytest.approx(2.0)
    np.testing.assert_allclose(record.time_s, np.arange(1000) / 500.0)
    assert record.imu_accel_mps2.shape == (1000, 3)
    assert record.wheel_speed_mps.shape == (1000, 4)
    np.testing.assert_allclose(record.vehicle_speed_mps, 60 / 3.6)
    # Smooth road and no obstacle in the first 33 m: the IMU reads about +g on z.
    assert np.mean(record.imu_accel_mps2[:, 2]) == pytest.approx(9.80665, abs=0.05)
    assert record.meta["scenario"]["name"] == "track_b"
    assert record.meta["source"] == "simulator"
    assert set(record.extras) >= {"road_height_m", "tyre_load_n"}


def test_the_same_run_gives_the_same_bytes(track_b_run):
    rcs, (first, second) = track_b_run
    assert rcs == [0, 0]
    assert first.read_bytes() == second.read_bytes()


def test_seed_changes_the_road_but_not_the_shape(capsys, tmp_path):
    paths = {seed: tmp_path / f"a{seed}.npz" for seed in (1, 2)}
    for seed, path in paths.items():
        rc, _, _ = run_cli(capsys, "sim", "track_a", "--duration-s", "2", "--seed", str(seed),
                           "--out", str(path))
        assert rc == 0
    assert paths[1].read_bytes() != paths[2].read_bytes()
    one, two = (load_drive(p) for p in paths.values())
    assert one.meta["scenario"]["seed"] == 1 and two.meta["scenario"]["seed"] == 2
    assert one.n_samples == two.n_samples == 1000
    for name in ("imu_accel_mps2", "imu_rate_radps", "wheel_speed_mps", "heave_accel_mps2"):
        assert getattr(one, name).shape == getattr(two, name).shape
    assert set(one.extras) == set(two.extras)
    # A class D random road: the seed draws another profile, not just other sensor noise.
    road1, road2 = one.extras["road_height_m"], two.extras["road_height_m"]
    assert road1.shape == road2.shape == (1000, 4)
    assert np.std(road1) > 1e-3 and np.std(road2) > 1e-3
    assert np.max(np.abs(road1 - road2)) > 1e-3
    assert not np.allclose(one.heave_accel_mps2, two.heave_accel_mps2)


def test_plot_writes_a_png(capsys, tmp_path):
    png = tmp_path / "plots" / "b.png"
    png.parent.mkdir()
    rc, out, _ = run_cli(capsys, "sim", "track_b", "--duration-s", "2", "--plot", str(png))
    assert rc == 0
    data = png.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > 10_000
    assert str(png) in out
    assert not list(tmp_path.glob("*.npz"))  # --plot alone writes no record


def test_nothing_to_write_is_a_one_line_error(capsys):
    rc, out, err = run_cli(capsys, "sim", "track_b", "--duration-s", "2")
    assert rc == 1
    assert out == ""
    assert len(err.strip().splitlines()) == 1
    assert err.startswith("hil sim: error: nothing to write")
    assert "--out" in err and "Traceback" not in err
    with pytest.raises(HilError):
        main(["--debug", "sim", "track_b", "--duration-s", "2"])


def test_unknown_scenario_is_named(capsys, tmp_path):
    rc, _out, err = run_cli(capsys, "sim", "track_q", "--out", str(tmp_path / "q.npz"))
    assert rc == 1
    assert len(err.strip().splitlines()) == 1
    assert err.startswith("hil sim: error: track_q: ")
    assert "track_a" in err and "track_b" in err
    assert not (tmp_path / "q.npz").exists()


def test_malformed_scenario_file_is_a_one_line_error(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario]\nduration_s = 2\n")
    rc, _, err = run_cli(capsys, "sim", str(bad), "--out", str(tmp_path / "x.npz"))
    assert rc == 1
    assert err.strip() == f"hil sim: error: {bad}: missing table [speed]"


def test_json_summary(capsys, tmp_path):
    out_file = tmp_path / "b.npz"
    rc, out, _ = run_cli(capsys, "sim", "track_b", "--duration-s", "2", "--speed-kmh", "90",
                         "--mass-kg", "9000", "--out", str(out_file), "--json")
    assert rc == 0
    doc = json.loads(out)
    assert doc["samples"] == 1000
    assert doc["duration_s"] == 2.0
    assert doc["scenario"] == "track_b"
    assert doc["speed_kmh"] == "90"
    assert doc["vehicle"].startswith("lcf_van, 9000 kg (payload 6000 kg)")
    assert doc["road"] == "smooth"
    assert doc["out"] == str(out_file)
    assert doc["out_bytes"] == out_file.stat().st_size
    record = load_drive(out_file)
    np.testing.assert_allclose(record.vehicle_speed_mps, 90 / 3.6)
    assert record.meta["vehicle"]["total_mass_kg"] == pytest.approx(9000.0)


def test_bad_option_values_end_in_one_line(capsys, tmp_path):
    rc, _, err = run_cli(capsys, "sim", "track_b", "--duration-s", "-2", "--out",
                         str(tmp_path / "x.npz"))
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "error:" in err


def test_help_mentions_the_builtin_scenarios(capsys):
    rc, out, _ = run_cli(capsys, "sim", "--help")
    assert rc == 0
    assert "track_a" in out and "track_b" in out
    for option in ("--out", "--plot", "--seed", "--duration-s", "--json"):
        assert option in out
