"""``hil eval`` end to end: the tables, the JSON report, the figures, a PVS folder."""

from __future__ import annotations

import json

import pytest

from hil.pvs.layout import SyntheticBump, write_pvs_folder
from tests.cli_run import run_cli

pytestmark = pytest.mark.usefixtures("torch_one_thread")


def test_track_tables_json_and_plots(capsys, tmp_path) -> None:
    plots, report = tmp_path / "plots", tmp_path / "eval.json"
    rc, out, err = run_cli(capsys, "eval", "--tracks", "track_b", "--speeds", "60",
                           "--masses", "5500", "--lead-speed-kmh", "30", "--duration-s", "40",
                           "--stride", "10", "--plots", str(plots), "--json", str(report),
                           "--jobs", "1", "--results-dir", str(tmp_path / "cases"))
    assert rc == 0, err
    # 60 km/h is the R grid; 30 km/h is added for the phase lead.
    assert "+ 30 km/h for the phase lead" in out
    for heading in ("Pearson R per channel", "phase lead", "silent baseline"):
        assert heading in out
    data = json.loads(report.read_text())["track_b"]
    assert [c["speed_kmh"] for c in data["conditions"]] == [60.0]
    r = data["pearson_r"]
    assert set(r) == {"PI-GCNN (bundled)", "real-time baseline", "persistence",
                      "ridge (wheelbase term)"}
    # The stated spaces, with the causal ceiling and each fraction of it.
    scores = data["scores"]
    assert scores["ceiling"] == "causal ceiling" and len(scores["floor_si"]) == 3
    for space in ("log_floor", "linear"):
        s = scores[space]
        assert set(s["pearson_r"]) == set(r) | {"causal ceiling"}
        assert s["fraction_of_ceiling"]["causal ceiling"] == 1.0
        assert set(s["by_speed"]["persistence"]) == {"60"}
        assert s["pearson_r"]["persistence"][8:] == [None] * 4
    best = scores["log_floor"]["mean_r"]
    assert best["causal ceiling"] > max(v for k, v in best.items() if k != "causal ceiling")
    # The bundled model follows the truth on this run (0.75 in heave 0-3 Hz when written)
    # and is ahead of persistence on every heave and pitch band.
    assert r["PI-GCNN (bundled)"][0] > 0.6
    assert all(m > p for m, p in zip(r["PI-GCNN (bundled)"][:8], r["persistence"][:8],
                                     strict=True))
    assert r["persistence"][8:] == [None] * 4  # no roll on bilateral Track B
    lead = data["phase_lead"]
    assert lead["speed_kmh"] == 30.0
    by_axle = lead["by_channel"]["heave 3–8Hz"]
    assert set(by_axle) == {"front", "rear"}
    assert by_axle["rear"]["oracle"]["shocks"] >= 1
    # A perfect forecaster of the next 0.5 s peaks before the realised energy does.
    assert by_axle["rear"]["oracle"]["median_s"] > 0.05
    # Nothing causal sees the front-axle hit coming: the real-time baseline lags it.
    assert by_axle["front"]["real-time baseline"]["median_s"] < 0
    flat = data["flat_road"]
    assert flat["rows"] > 100
    assert flat["any_false_trigger_rate"]["real-time baseline"] < 0.05
    for name in ("pearson-r", "track_b-prediction", "track_b-shock", "track_b-lead"):
        png = plots / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_a_pvs_folder_is_scored_with_its_bump_labels_as_shocks(capsys, tmp_path) -> None:
    folder = write_pvs_folder(tmp_path / "PVS 9", duration_s=30.0, seed=4, speed_mps=8.0,
                              bumps=(SyntheticBump(10.0), SyntheticBump(20.0)))
    report = tmp_path / "pvs.json"
    rc, out, err = run_cli(capsys, "eval", "--pvs", str(folder), "--json", str(report),
                           "--stride", "10", "--results-dir", str(tmp_path / "cases"))
    assert rc == 0, err
    assert "PVS 9 (PVS; the truth is its own IMU motion)" in out
    assert "track_a" not in out  # --pvs alone scores only the folder
    data = json.loads(report.read_text())["PVS 9"]
    assert data["flat_road"] is None
    by_axle = data["phase_lead"]["by_channel"]["heave 0–3Hz"]
    assert set(by_axle) == {"unknown"}
    assert by_axle["unknown"]["oracle"]["shocks"] + by_axle["unknown"]["oracle"]["no_peak"] == 2


def test_a_labelled_model_and_a_missing_card(capsys, tmp_path) -> None:
    rc, _, err = run_cli(capsys, "eval", "--model", str(tmp_path / "nope" / "model.json"))
    assert rc != 0 and "model.json" in err and "Traceback" not in err


def test_a_card_that_is_not_json_names_the_file(capsys, tmp_path) -> None:
    card = tmp_path / "model.json"
    card.write_text("{not json")
    rc, _, err = run_cli(capsys, "eval", "--model", f"mine={card}")
    assert rc != 0 and str(card) in err and "not a model card" in err


@pytest.mark.slow  # starts a local Ray: the fast loop leaves it to the suite
def test_conditions_and_a_pvs_folder_the_same_here_and_on_a_local_ray_and_kept(
        capsys, tmp_path) -> None:
    """Each condition (the phase-lead run too) and the PVS folder is a task: in this
    process and on a local Ray the tables and every number are the same, and the same
    command again takes every case from the kept results and runs none."""
    folder = write_pvs_folder(tmp_path / "PVS 9", duration_s=15.0, seed=4, speed_mps=8.0,
                              bumps=(SyntheticBump(8.0),))

    def run(jobs: str, kept: str) -> tuple[str, dict, str]:
        report = tmp_path / f"eval-{jobs}-{kept}.json"
        rc, out, err = run_cli(capsys, "eval", "--tracks", "track_b", "--speeds", "60",
                               "--masses", "5500", "--duration-s", "12", "--stride", "20",
                               "--pvs", str(folder), "--json", str(report), "--jobs", jobs,
                               "--results-dir", str(tmp_path / kept))
        assert rc == 0, err
        return out, json.loads(report.read_text()), err

    here, numbers, err = run("1", "here")
    assert "3 cases in this process" in err
    on_ray, ray_numbers, err = run("2", "ray")
    assert "3 cases on a local Ray, 2 workers" in err
    assert set(numbers) == {"track_b", "PVS 9"}
    assert numbers["track_b"]["pearson_r"]["persistence"][0] is not None
    assert ray_numbers == numbers and on_ray == here  # exactly: floats as JSON writes them
    kept = sorted((tmp_path / "here").glob("*.pkl"))
    stamps = [(p.stat().st_ino, p.stat().st_mtime_ns) for p in kept]
    assert len(kept) == 3
    again, again_numbers, err = run("1", "here")
    assert "3 cases taken from" in err
    assert again_numbers == numbers and again == here
    assert [(p.stat().st_ino, p.stat().st_mtime_ns) for p in kept] == stamps


@pytest.mark.slow
def test_the_paper_protocol_titles_every_table_non_causal_beside_the_causal_rows(
        capsys, tmp_path) -> None:
    from tests.onnx_models import non_causal_copy

    card = non_causal_copy(tmp_path / "paper")  # the bundled weights on buffered maps
    report = tmp_path / "eval.json"
    rc, out, err = run_cli(capsys, "eval", "--protocol", "paper", "--model", f"paper={card}",
                           "--tracks", "track_b", "--speeds", "60", "--masses", "5500",
                           "--lead-speed-kmh", "60", "--duration-s", "12", "--stride", "10",
                           "--json", str(report),
                           "--jobs", "1", "--results-dir", str(tmp_path / "cases"))
    assert rc == 0, err
    titles = [line for line in out.splitlines()
              if "track_b: " in line and not line.startswith("track_b: 1 conditions")]
    assert len(titles) == 6  # log(1+E), log(E+floor), linear E, by speed, lead, flat road
    assert all(t.startswith("NON-CAUSAL (the paper's buffer-and-crop") for t in titles)
    assert out.count("the causal ceiling bounds causal predictors only") == 3
    data = json.loads(report.read_text())["track_b"]
    protocol = data["protocol"]
    assert protocol["name"] == "paper" and protocol["causal"] is False
    assert "NON-CAUSAL" in protocol["label"] and protocol["right_buffer_s"] == 0.5
    nc = {"paper [NON-CAUSAL]", "real-time baseline [NON-CAUSAL]",
          "persistence [NON-CAUSAL]", "ridge (wheelbase term) [NON-CAUSAL]"}
    causal = {"real-time baseline", "persistence", "ridge (wheelbase term)"}
    assert set(protocol["non_causal_predictors"]) == nc
    assert set(protocol["causal_predictors"]) == causal
    assert set(data["pearson_r"]) == nc | causal
    mean = data["scores"]["log_floor"]["mean_r"]
    # Seeing 0.5 s ahead is worth more than any causal window of the same map.
    assert mean["real-time baseline [NON-CAUSAL]"] > mean["real-time baseline"]


def test_the_causal_protocol_refuses_a_non_causal_model_in_one_line(capsys, tmp_path) -> None:
    from tests.onnx_models import non_causal_copy

    card = non_causal_copy(tmp_path / "paper")
    rc, out, err = run_cli(capsys, "eval", "--model", str(card), "--tracks", "track_b")
    assert rc == 1 and not out and err.count("\n") == 1
    assert str(card) in err and "NON-CAUSAL" in err and "--protocol paper" in err
