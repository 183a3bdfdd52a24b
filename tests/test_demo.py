"""``hil demo``: simulator, daemon, damper ECU and the API in real time on the virtual bus,
the comparison runs beside it, and the summary, JSON and HTML report at the end."""

from __future__ import annotations

import json
import threading
import time
import urllib.request

import numpy as np
import pytest

from hil.cli import main
from hil.harness.demo import COMPARED, DemoConfig, format_summary, run_demo


@pytest.mark.slow
def test_the_demo_runs_the_whole_loop_serves_the_dashboard_and_reports(tmp_path):
    """The default layout: hil run and hil ecu as processes on udp_multicast, the plant here,
    the comparison runs in an idle-priority process."""
    config = DemoConfig(duration_s=9.0, api_port=0, out_dir=tmp_path, status_every_s=0.2)
    said: list[str] = []
    status: list[str] = []
    seen: dict[str, object] = {}

    def poll(url: str) -> None:  # the dashboard's own calls, while the demo runs
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(url + "latest", timeout=2) as resp:
                    latest = json.loads(resp.read())
                if latest["valid"]:
                    seen["latest"] = latest
                    with urllib.request.urlopen(url, timeout=2) as page:
                        seen["page"] = page.read().decode()
                    return
            except OSError:
                pass
            time.sleep(0.2)

    def say(line: str) -> None:
        said.append(line)
        if line.startswith("dashboard: "):
            threading.Thread(target=poll, args=(line.split()[1],), daemon=True).start()

    report = run_demo(config, status=status.append, say=say)
    assert any(line.startswith("dashboard: http://127.0.0.1:") for line in said)
    latest = seen.get("latest")
    assert latest is not None, "the API never served a valid prediction while the demo ran"
    assert len(latest["energy_db"]) == 12 and 0 <= latest["gate"] <= 1
    assert "<html" in str(seen["page"]).lower()
    assert status and "cycle p50" in status[-1] and "ECU" in status[-1]
    assert (tmp_path / "daemon.log").is_file() and (tmp_path / "ecu.log").is_file()
    assert not report.interrupted and report.track_s == pytest.approx(9.0, abs=0.05)
    d = report.daemon
    assert d["cycles"] > 300 and d["valid_cycles"] > 0
    assert report.ecu["mode_cycles"].get("PREVIEW", 0) > 0  # the ECU used the predictions
    assert set(report.comfort) == {"preview (real time)", *(f"{c} (lockstep)" for c in COMPARED)}
    for metrics in report.comfort.values():
        assert np.isfinite(metrics["wk_rms_mps2"]) and metrics["wk_rms_mps2"] > 0.1
    # Track A's first bump (60 m, 3.6 s in) is timed in at least one band.
    assert any(axles for axles in report.phase_lead.values())
    saved = json.loads((tmp_path / "demo.json").read_text())
    assert saved["daemon"]["cycles"] == d["cycles"]
    page = (tmp_path / "demo.html").read_text()
    assert page.count("data:image/png;base64,") == 4
    text = format_summary(report)
    for needle in ("daemon latency", "end_to_end", "ride comfort", "passive (lockstep)",
                   "skyhook (lockstep)", "phase lead", str(tmp_path / "demo.html")):
        assert needle in text


@pytest.mark.slow
def test_the_demo_in_one_process_on_the_virtual_bus(tmp_path):
    """--interface virtual: the nodes as threads of this process (overloaded on two cores,
    docs/demo.md: only that it runs and reports is checked)."""
    config = DemoConfig(duration_s=4.0, interface="virtual", api_port=0, compare=False,
                        out_dir=tmp_path, status_every_s=0.2)
    status: list[str] = []
    report = run_demo(config, status=status.append)
    assert report.daemon["cycles"] > 300 and report.plant_cycles > 0
    assert set(report.comfort) == {"preview (real time)"}
    assert status and "t=" in status[-1]
    assert (tmp_path / "demo.html").is_file()


def test_bus_demo_options_need_bus_only(capsys):
    assert main(["demo", "--record", "x.log"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == ("hil demo: error: --record and --no-faults belong to the bus demo "
                       "(--bus-only)")


@pytest.mark.slow
def test_a_taken_dashboard_port_is_one_clear_error(tmp_path):
    import socket

    from hil.errors import HilError

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        config = DemoConfig(duration_s=2.0, api_port=port, compare=False, out_dir=tmp_path)
        with pytest.raises(HilError) as err:
            run_demo(config)
    message = str(err.value)
    assert message.startswith("hil run did not start") and str(port) in message
    assert "daemon.log" in message
