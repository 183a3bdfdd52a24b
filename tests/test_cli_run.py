"""``hil run`` from the command line: configuration layering, one-line errors, the summary
and its JSON, a clean stop on SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.cli_run import run_cli

#: Against the wall clock (threads, processes, real sleeps): scripts/beside_busy_loop.sh
#: runs these beside a busy loop.
pytestmark = pytest.mark.realtime

ROOT = Path(__file__).resolve().parent.parent


def test_run_on_an_idle_virtual_bus_reports_stale_and_writes_json(capsys, tmp_path):
    report = tmp_path / "run.json"
    rc, out, err = run_cli(capsys, "run", "--interface", "virtual", "--iface", "cli-idle",
                           "--duration", "0.5s", "--quiet", "--json", str(report))
    assert rc == 0, err
    assert "latency per stage:" in out and "end_to_end" in out
    data = json.loads(report.read_text())
    # Nothing to receive: every cycle is stale and warming up, and still sends its frames.
    assert 40 <= data["cycles"] <= 51
    assert data["valid_cycles"] == 0
    assert data["cycles_with_reason"]["ReasonStaleInput"] == data["cycles"]
    assert data["frames_sent"]["PredStatus"] == data["cycles"] + 1  # + the final one
    assert data["config"]["channel"] == "cli-idle"
    assert data["model"]["backend"] == "onnxruntime" and data["model"]["threads"] == 1


def test_flags_override_the_config_file(capsys, tmp_path):
    cfg = tmp_path / "d.toml"
    cfg.write_text('[daemon]\ninterface = "virtual"\nchannel = "from-file"\ncycle_ms = 20.0\n'
                   "status_every_s = 0\n")
    report = tmp_path / "run.json"
    rc, _, err = run_cli(capsys, "run", "--config", str(cfg), "--cycle-ms", "25",
                         "--duration", "0.3s", "--json", str(report))
    assert rc == 0, err
    data = json.loads(report.read_text())
    assert data["config"]["channel"] == "from-file" and data["config"]["cycle_ms"] == 25.0
    assert 10 <= data["cycles"] <= 13


def test_a_bad_config_is_one_line_naming_file_and_key(capsys, tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[daemon]\ncycle_ms = -5\n")
    rc, out, err = run_cli(capsys, "run", "--config", str(cfg))
    assert rc == 1 and not out
    assert err.count("\n") == 1 and "bad.toml" in err and "cycle_ms" in err


def test_an_unknown_interface_and_a_missing_model_are_one_line(capsys, tmp_path):
    rc, _, err = run_cli(capsys, "run", "--interface", "nosuchbus")
    assert rc == 1 and "nosuchbus" in err and err.count("\n") == 1
    rc, _, err = run_cli(capsys, "run", "--interface", "virtual",
                         "--model", str(tmp_path / "none.json"))
    assert rc == 1 and "none.json" in err and err.count("\n") == 1


def test_a_non_causal_model_is_refused_in_one_line(capsys, tmp_path):
    from tests.onnx_models import non_causal_copy

    card = non_causal_copy(tmp_path / "paper")
    rc, out, err = run_cli(capsys, "run", "--interface", "virtual", "--model", str(card))
    assert rc == 1 and not out and err.count("\n") == 1
    assert str(card) in err and "NON-CAUSAL" in err and "live bus" in err


def test_sigterm_stops_cleanly_with_a_summary(tmp_path):
    report = tmp_path / "run.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil", "run", "--interface", "virtual", "--status-every", "0.2s",
         "--json", str(report)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        deadline = time.monotonic() + 60
        assert proc.stderr is not None
        while time.monotonic() < deadline:  # wait for the first status line: it is cycling
            if "cycles=" in proc.stderr.readline():
                break
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "latency per stage:" in out
    data = json.loads(report.read_text())
    assert data["cycles"] > 0 and data["frames_sent"]["PredStatus"] == data["cycles"] + 1
    assert data["frames_sent"]["PredHeartbeat"] >= 2  # at least one, plus Stopping
