"""``hil dataset`` from the command line."""

from __future__ import annotations

import json

import pytest

from hil.cli import main
from tests.cli_run import run_cli


def test_build_then_info(tmp_path, capsys) -> None:
    out = tmp_path / "ds"
    assert main(["dataset", "--out", str(out), "--runs", "6", "--duration-s", "10",
                 "--workers", "1", "--json"]) == 0
    built = json.loads(capsys.readouterr().out)
    assert built["runs"] == 6 and built["rows"] == 6 * 10 * 500
    assert main(["dataset", "--info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "runs                 6" in text and "transient" in text
    # A second build into the same folder is refused without --force.
    assert main(["dataset", "--out", str(out), "--runs", "6", "--duration-s", "10"]) == 1
    err = capsys.readouterr().err
    assert "exists" in err and "--force" in err and len(err.strip().splitlines()) == 1


def test_bad_arguments_are_one_line_errors(tmp_path, capsys) -> None:
    assert main(["dataset"]) == 1
    assert "--out" in capsys.readouterr().err
    assert main(["dataset", "--out", str(tmp_path / "x"), "--duration-s", "5"]) == 1
    assert "run_duration_s" in capsys.readouterr().err
    assert main(["dataset", "--info", str(tmp_path)]) == 1
    assert "not a dataset" in capsys.readouterr().err


SHORT = ("--runs", "6", "--duration-s", "10")


def _contents(folder) -> tuple[dict[str, bytes], dict]:
    """Every array byte for byte, and the manifest less its timing."""
    arrays = {p.name: p.read_bytes() for p in sorted(folder.glob("*.npy"))}
    manifest = json.loads((folder / "manifest.json").read_text())
    del manifest["build_time_s"]
    return arrays, manifest


@pytest.mark.slow  # starts a local Ray: the fast loop leaves it to the suite
def test_in_this_process_and_on_a_local_ray_the_same_dataset_byte_for_byte(tmp_path, capsys):
    built = {}
    for jobs in ("1", "2"):
        out = tmp_path / f"jobs{jobs}"
        rc, _, err = run_cli(capsys, "dataset", "--out", str(out), *SHORT, "--jobs", jobs)
        assert rc == 0, err
        assert not (tmp_path / f"jobs{jobs}.cases").exists()  # its kept runs go once built
        built[jobs] = _contents(out)
    assert "6 runs on a local Ray, 2 workers" in err
    assert len(built["1"][0]) == 8 and built["1"][1]["runs"][5]["index"] == 5
    assert built["1"] == built["2"]


def test_a_stopped_build_resumes_from_its_kept_runs_and_simulates_none(tmp_path, capsys,
                                                                       monkeypatch):
    import hil.dataset.build
    import hil.sim.run
    from hil.dataset import DatasetPlan
    from hil.dataset.build import build_dataset

    out, kept = tmp_path / "ds", tmp_path / "kept"
    argv = ("dataset", "--out", str(out), *SHORT, "--workers", "1", "--results-dir", str(kept))

    def stop(*args, **kwargs):
        raise RuntimeError("stopped after the runs")

    with monkeypatch.context() as m:
        m.setattr(hil.dataset.build, "_manifest", stop)
        with pytest.raises(RuntimeError, match="stopped"):
            main(list(argv))
    assert "--workers is now --jobs" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "ds.building").exists()
    assert len(list(kept.glob("*.pkl"))) == 6

    def simulate(*args, **kwargs):
        raise AssertionError("a kept run simulated again")

    with monkeypatch.context() as m:
        m.setattr(hil.sim.run, "simulate", simulate)
        rc, _, err = run_cli(capsys, *argv)
    assert rc == 0, err
    assert "6 runs taken from" in err
    assert not kept.exists()  # the kept runs go once the dataset is built
    reference = tmp_path / "reference"
    build_dataset(reference, DatasetPlan(runs=6, run_duration_s=10.0))
    assert _contents(out) == _contents(reference)
