"""``hil pvs``: summary, JSON, saving, one-line errors."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from hil.cli import SUBCOMMANDS
from hil.drive import load_drive
from hil.pvs import SyntheticBump, write_pvs_folder
from tests.cli_run import run_cli


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return write_pvs_folder(tmp_path_factory.mktemp("cli") / "PVS 9", duration_s=12.0, seed=2,
                            speed_mps=[4.0, 6.0, 8.0],
                            bumps=(SyntheticBump(3.0), SyntheticBump(8.0,
                                                                     "speed_bump_cobblestone")))


def test_pvs_is_a_subcommand(capsys):
    assert "pvs" in SUBCOMMANDS
    rc, out, _ = run_cli(capsys, "pvs", "--help")
    assert rc == 0
    for option in ("--side", "--sensor", "--axes", "--out", "--json", "FOLDER"):
        assert option in out


def test_summary_and_save(capsys, folder, tmp_path):
    out_file = tmp_path / "drive.npz"
    rc, out, err = run_cli(capsys, "pvs", str(folder), "--out", str(out_file))
    assert rc == 0 and err == ""
    assert "PVS 9  left dashboard  axes x=x,y=y,z=z" in out
    assert "1200 at 100 Hz -> 6000 at 500 Hz (12.00 s)" in out
    assert "4.00 .. 8.00 m/s" in out
    assert "2 labelled speed-bump event(s)" in out
    assert re.search(r"gravity .* z \+9\.8[01]\d m/s²", out)
    rec = load_drive(out_file)
    assert rec.n_samples == 6000 and len(rec.events) == 2


def test_json_output(capsys, folder):
    rc, out, _ = run_cli(capsys, "pvs", str(folder), "--json", "--side", "right",
                         "--sensor", "above_suspension", "--axes", "x=-y,y=x,z=z")
    assert rc == 0
    info = json.loads(out)
    assert info["side"] == "right" and info["sensor"] == "above_suspension"
    assert info["axis_map"] == "x=-y,y=x,z=z"
    assert info["rows"] == 1200 and info["samples"] == 6000
    assert info["bump_events"] == 2 and info["out"] is None
    assert np.isclose(info["gravity_mean_mps2"][2], 9.807, atol=0.02)


def test_improper_axes_is_a_one_line_argument_error(capsys, folder):
    rc, out, err = run_cli(capsys, "pvs", str(folder), "--axes", "x=y,y=x,z=z")
    assert rc == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "determinant is -1" in err


def test_bad_folder_is_a_one_line_error(capsys, tmp_path, folder):
    rc, _, err = run_cli(capsys, "pvs", str(tmp_path / "nope"))
    assert rc == 1 and err.strip() == f"hil pvs: error: {tmp_path / 'nope'}: no such folder " \
        "(point at a 'PVS n' folder)"
    broken = tmp_path / "PVS 2"
    broken.mkdir()
    (broken / "dataset_gps_mpu_left.csv").write_text(
        (folder / "dataset_gps_mpu_left.csv").read_text())
    rc, _, err = run_cli(capsys, "pvs", str(broken))
    assert rc == 1 and "dataset_labels.csv: no such file" in err
    assert len(err.strip().splitlines()) == 1
