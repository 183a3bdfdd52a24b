"""``hil demo``: simulator, daemon, damper ECU and the API in real time on the virtual bus,
the comparison runs beside it, and the summary, JSON and HTML report at the end."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.harness.demo import COMPARED, Comparison, DemoConfig, format_summary, run_demo

#: Against the wall clock (threads, processes, real sleeps): scripts/beside_busy_loop.sh
#: runs these beside a busy loop.
pytestmark = pytest.mark.realtime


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
    # CPU cores over the real-time part, from /proc: each node busy (the daemon cycles every
    # 10 ms, the ECU every 5 ms, the plant every 1 ms), none over the machine, the total theirs.
    cores = dict(report.cpu_cores)
    total = cores.pop("total")
    assert set(cores) == {"plant (this process)", "hil run", "hil ecu"}, cores
    assert all(0.01 < v < os.cpu_count() for v in cores.values()), cores
    assert total == pytest.approx(sum(cores.values()))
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
                        lead=False, out_dir=tmp_path, status_every_s=0.2)
    status: list[str] = []
    report = run_demo(config, status=status.append)
    assert report.daemon["cycles"] > 300 and report.plant_cycles > 0
    assert set(report.comfort) == {"preview (real time)"}
    assert status and "t=" in status[-1]
    # --no-lead: no offline model run, said so; the page has the other three plots.
    assert report.phase_lead == {} and "not computed (--no-lead)" in format_summary(report)
    assert (tmp_path / "demo.html").read_text().count("<img") == 3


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


def _ignored_signals(pid: int) -> set[int]:
    mask = next(int(line.split()[1], 16) for line in Path(f"/proc/{pid}/status").read_text()
                .splitlines() if line.startswith("SigIgn:"))
    return {n + 1 for n in range(64) if mask >> n & 1}


def test_the_comparison_worker_outlives_group_signals_and_close_ends_it():
    """Ctrl-C in a terminal and timeout(1) signal the whole process group: the lockstep
    worker must not die of them (the demo then failed with BrokenProcessPool), and the
    demo, not the signal, ends it."""
    comparison = Comparison(DemoConfig(duration_s=30.0))
    try:
        pid = comparison.proc.pid
        deadline = time.monotonic() + 30.0
        while not {signal.SIGINT, signal.SIGTERM} <= _ignored_signals(pid):
            assert comparison.proc.is_alive() and time.monotonic() < deadline
            time.sleep(0.05)
        os.kill(pid, signal.SIGTERM)
        os.kill(pid, signal.SIGINT)
        time.sleep(0.3)
        assert comparison.proc.is_alive()
        stop = threading.Event()
        stop.set()  # a Ctrl-C or SIGTERM of the demo itself
        assert comparison.results(stop) is None
    finally:
        comparison.close()
    assert not comparison.proc.is_alive() and comparison.proc.exitcode == -signal.SIGKILL


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="Linux scheduling classes")
def test_the_comparison_runs_idle_beside_the_real_time_part_and_normal_after_it():
    """Beside the real-time nodes the lockstep runs take only idle time; once the demo only
    waits for them they run at its own priority (on a busy machine an idle-class process
    can wait minutes), where the kernel lets a process raise a priority."""
    comparison = Comparison(DemoConfig(duration_s=30.0))
    try:
        pid = comparison.proc.pid
        deadline = time.monotonic() + 30.0
        while os.sched_getscheduler(pid) != os.SCHED_IDLE:
            assert comparison.proc.is_alive() and time.monotonic() < deadline
            time.sleep(0.05)
        comparison.hurry()
        if os.geteuid() == 0:  # allowed: back to the demo's class and nice value
            assert os.sched_getscheduler(pid) == os.SCHED_OTHER
            assert os.getpriority(os.PRIO_PROCESS, pid) == os.getpriority(os.PRIO_PROCESS, 0)
        else:  # refused without CAP_SYS_NICE: still idle, and no error
            assert os.sched_getscheduler(pid) in (os.SCHED_IDLE, os.SCHED_OTHER)
    finally:
        comparison.close()


def _session_processes(sid: int) -> list[int]:
    """The live processes of session ``sid`` (a zombie has ended)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[3]) == sid and fields[0] != "Z":  # state ppid pgrp session ...
            pids.append(int(entry.name))
    return pids


def _hold_the_comparison(session: int, held: threading.Event, timeout_s: float = 60.0) -> None:
    """SIGSTOP the demo's comparison worker (multiprocessing's spawned child) once it
    appears in ``session``; not multiprocessing's resource tracker, which the demo's exit
    waits for."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for pid in _session_processes(session):
            try:
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
            except OSError:
                continue
            if b"spawn_main" in cmdline:
                os.kill(pid, signal.SIGSTOP)
                held.set()
                return
        time.sleep(0.02)


@pytest.mark.slow
@pytest.mark.parametrize(("duration", "marker", "to_group"), [
    # kill PID in the real-time part: the plant, hil run and hil ecu are running
    ("30s", "daemon and ECU running as processes", False),
    # timeout(1) or a service manager: the whole group, while the lockstep runs are awaited
    ("4s", "waiting for the passive and skyhook runs", True),
], ids=["real-time-part", "comparison-group"])
def test_sigterm_ends_the_demo_as_ctrl_c_does(tmp_path, duration, marker, to_group):
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil", "demo", "--duration", duration, "--no-api", "--out",
         str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)  # its own session: every process it starts is counted
    assert proc.stderr is not None
    err_lines = []
    held = threading.Event()
    if to_group:
        # The lockstep runs held (SIGSTOP) from their start: the demo must then still be
        # waiting for them when the real-time part ends, as on a busy machine (on two idle
        # cores they finish first, and nothing is awaited).
        threading.Thread(target=_hold_the_comparison, args=(proc.pid, held),
                         daemon=True).start()
    try:
        for line in proc.stderr:
            err_lines.append(line)
            if marker in line:
                break
        assert marker in err_lines[-1], "".join(err_lines)
        children = [p for p in _session_processes(proc.pid) if p != proc.pid]
        assert children, "no child processes to stop"  # the worker (and hil run, hil ecu)
        if not to_group:
            # Some track driven (a stop in the plant's lead-in has no track to report): the
            # ECU leaves fail-safe once the plant's frames arrive, 2 s before the track.
            deadline = time.monotonic() + 60.0
            while "mode failsafe -> " not in (tmp_path / "ecu.log").read_text():
                assert time.monotonic() < deadline, "the ECU never heard the plant"
                time.sleep(0.2)
            time.sleep(8.0)
        if to_group:
            assert held.is_set(), "the comparison process was never seen"
            os.killpg(proc.pid, signal.SIGTERM)
        else:
            proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    err = "".join(err_lines) + err
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "BrokenProcessPool" not in err, err
    first = out.splitlines()[0]
    assert first.startswith("hil demo: ") and first.endswith("(interrupted)"), out
    for needle in ("daemon latency", "preview (real time)", "phase lead",
                   f"wrote {tmp_path / 'demo.json'}"):
        assert needle in out, out
    assert "(lockstep)" not in out  # neither comparison run was waited for
    saved = json.loads((tmp_path / "demo.json").read_text())
    assert saved["interrupted"] is True and (tmp_path / "demo.html").is_file()
    assert saved["daemon"]["cycles"] > 0  # hil run ended with its summary
    deadline = time.monotonic() + 5.0
    while (left := _session_processes(proc.pid)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert left == [], f"processes left behind: {left}"
