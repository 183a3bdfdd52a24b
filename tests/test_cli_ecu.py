"""``hil ecu`` and ``hil loop`` from the command line: the summaries, their JSON and plots,
one-line errors."""

from __future__ import annotations

import json

import pytest

from tests.cli_run import run_cli


def test_ecu_on_an_idle_virtual_bus_holds_the_fail_safe_current(capsys, tmp_path):
    report = tmp_path / "ecu.json"
    rc, out, err = run_cli(capsys, "ecu", "--interface", "virtual", "--iface", "cli-ecu",
                           "--duration", "0.5s", "--quiet", "--json", str(report))
    assert rc == 0, err
    assert "cycles per mode: FAILSAFE" in out
    data = json.loads(report.read_text())
    # Nothing on the bus: no IMU, no travel; fail-safe from the first cycle, and it says why.
    # 100 deadlines in 0.5 s, each run or counted as missed (a busy machine misses some).
    assert 99 <= data["cycles"] + data["missed_deadlines"] <= 101 and data["cycles"] > 20
    assert data["mode_cycles"] == {"FAILSAFE": data["cycles"]}
    assert data["fault_cycles"]["FaultImuLost"] == data["cycles"]
    assert data["fault_cycles"]["FaultActuator"] == data["cycles"]
    assert data["frames_sent"]["DamperCmd"] == data["cycles"] + 1  # + the final command
    assert [t["to"] for t in data["transitions"]] == ["failsafe"]


def test_ecu_bad_config_is_one_line(capsys, tmp_path):
    cfg = tmp_path / "ecu.toml"
    cfg.write_text("[ecu.control]\nskyhook_ns_per_m = -5\n")
    rc, _, err = run_cli(capsys, "ecu", "--config", str(cfg))
    assert rc == 1
    assert err.strip().count("\n") == 0 and "skyhook_ns_per_m must not be negative" in err


@pytest.mark.slow
def test_loop_writes_the_table_its_json_and_the_plot(capsys, tmp_path):
    rc, out, err = run_cli(capsys, "loop", "track_a", "--controllers", "passive,skyhook",
                           "--speeds", "60", "--loads", "5500", "--lags", "25",
                           "--duration", "2s", "--out", str(tmp_path))
    assert rc == 0, err
    assert "| track_a | 60 | 5500 kg | passive | – |" in out
    data = json.loads((tmp_path / "comparison.json").read_text())
    assert [r["controller"] for r in data["rows"]] == ["passive", "skyhook"]
    assert data["rows"][1]["wk_change_pct"] is None  # the baseline itself
    assert data["rows"][0]["wk_change_pct"] is not None
    assert (tmp_path / "comparison.png").stat().st_size > 10_000
    assert (tmp_path / "comparison.md").read_text().startswith("Made by `hil loop")


@pytest.mark.parametrize("argv, message", [
    (["--controllers", "groundhook"], "controllers are passive, skyhook, preview, oracle"),
    (["--speeds", "fast"], "not a comma-separated list of numbers"),
    (["--inject", "stale@ten"], "not a fault: 'stale@ten'"),
    (["--realtime"], "--realtime runs one case; this selection has 40"),
    (["--duration", "1s"], "the ride metrics skip the track's first second"),
    (["--controllers", "mpc", "--mpc-period-ms", "7"], "a whole number of 5 ms cycles"),
])
def test_loop_bad_arguments_are_one_line(capsys, argv, message):
    rc, _, err = run_cli(capsys, "loop", *argv)
    assert rc in (1, 2) and message in err and err.strip().count("\n") == 0


def test_loop_labels_the_clairvoyant_controller_non_causal(capsys, tmp_path):
    rc, out, err = run_cli(capsys, "loop", "dev_rough", "--controllers", "skyhook,mpc",
                           "--speeds", "50", "--loads", "4500", "--lags", "30",
                           "--duration", "1.5s", "--mpc-horizon-ms", "40", "--mpc-per-axle",
                           "--jobs", "1", "--out", str(tmp_path))
    assert rc == 0, err
    assert "| dev_rough | 50 | 4500 kg | mpc (NON-CAUSAL) | 30 |" in out
    assert "mpc (NON-CAUSAL) vs skyhook Wk RMS" in out
