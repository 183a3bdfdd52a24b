"""``hil dataset`` from the command line."""

from __future__ import annotations

import json

from hil.cli import main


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
