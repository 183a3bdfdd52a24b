"""``hil convert``, ``hil replay`` and ``hil record`` from the command line, on python-can's
in-process virtual bus: what goes onto the bus is the file, what the recorder writes is
what was on the bus, and bad input is one line."""

from __future__ import annotations

import json
import threading
import time

import can
import pytest

from hil.canbus.codec import Codec
from hil.canbus.contract import load_contract
from hil.clock import MonotonicClock
from hil.pvs.layout import write_pvs_folder
from hil.trace.compare import compare_traces
from hil.trace.formats import load_trace, write_trace
from hil.trace.player import play
from tests.cli_run import drain, run_cli

#: Against the wall clock (threads, processes, real sleeps): scripts/beside_busy_loop.sh
#: runs these beside a busy loop.
pytestmark = pytest.mark.realtime

CODEC = Codec(load_contract())


@pytest.fixture(scope="module")
def pvs_folder(tmp_path_factory):
    return write_pvs_folder(tmp_path_factory.mktemp("pvs") / "PVS 9", duration_s=4.0, seed=9)


def test_convert_pvs_writes_a_verified_trace_at_the_drive_start(capsys, tmp_path, pvs_folder):
    out = tmp_path / "pvs9.blf"
    rc, stdout, err = run_cli(capsys, "convert", "pvs", str(pvs_folder), "--out", str(out),
                              "--verify", "--json")
    assert rc == 0, err
    info = json.loads(stdout)
    assert info["frames"] == 4400 and info["by_message"] == {
        "ImuAccel": 2000, "ImuRate": 2000, "WheelSpeeds": 400}
    assert info["verified"].startswith("4400 frames equal")
    frames = load_trace(out)
    from hil.pvs.loader import load_pvs

    assert frames[0].timestamp == pytest.approx(load_pvs(pvs_folder).meta["start_unix_s"])
    assert info["duration_s"] == pytest.approx(3.998)


def test_convert_sim_from_a_saved_run_and_trace_to_trace(capsys, tmp_path):
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    run = tmp_path / "a.npz"
    simulate(load_scenario("track_a").with_overrides(
        speed_kmh=60, total_mass_kg=5500, duration_s=1.0)).save(run)
    rc, stdout, err = run_cli(capsys, "convert", "sim", str(run), "--out",
                              str(tmp_path / "a.log"), "--json")
    assert rc == 0, err
    assert json.loads(stdout)["by_message"]["SuspensionTravel"] == 200
    rc, stdout, err = run_cli(capsys, "convert", "trace", str(tmp_path / "a.log"), "--out",
                              str(tmp_path / "a.asc"), "--verify")
    assert rc == 0, err
    assert "1300 frames equal" in stdout
    rc, _, err = run_cli(capsys, "convert", "sim", str(run), "--speed-kmh", "30", "--out",
                         str(tmp_path / "b.log"))
    assert rc == 1 and "apply to a scenario" in err


@pytest.mark.parametrize("argv, message", [
    (["pvs", "{tmp}/nope", "--out", "{tmp}/x.blf"], "no such folder"),
    (["pvs", "{pvs}", "--out", "{tmp}/x.wav"], "unknown trace format '.wav'"),
    (["trace", "{tmp}/missing.log", "--out", "{tmp}/x.blf"], "no such file"),
    (["sim", "no_such_scenario", "--out", "{tmp}/x.blf"], "no_such_scenario"),
])
def test_convert_errors_are_one_line(capsys, tmp_path, pvs_folder, argv, message):
    argv = [a.format(tmp=tmp_path, pvs=pvs_folder) for a in argv]
    rc, _, err = run_cli(capsys, "convert", *argv)
    assert rc == 1, err
    assert err.count("\n") == 1 and message in err


def _frames(n: int = 300) -> list[can.Message]:
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario
    from hil.trace.convert import drive_frames

    record = simulate(load_scenario("track_a").with_overrides(
        speed_kmh=60, total_mass_kg=5500, duration_s=0.5))
    return list(drive_frames(record, CODEC, start_s=1_765_785_600.0))[:n]


def test_replay_sends_the_file_in_its_timing_and_filters(capsys, tmp_path):
    frames = _frames()
    trace = tmp_path / "in.blf"
    write_trace(trace, frames)
    channel = "cli-replay"
    rx = can.Bus(interface="virtual", channel=channel)  # the queue fills while replay runs
    try:
        report = tmp_path / "replay.json"
        rc, out, err = run_cli(capsys, "replay", str(trace), "--interface", "virtual",
                               "--iface", channel, "--speed", "2", "--quiet",
                               "--json", str(report))
        got = drain(rx)
        assert rc == 0, err
        # Every frame, in order, unchanged; at twice the speed (a loose bound: timing
        # figures are the benchmark's, docs/traces.md).
        result = compare_traces(frames, got, tolerance_s=1.0)
        assert result.equal, str(result)
        span_trace = frames[-1].timestamp - frames[0].timestamp
        assert got[-1].timestamp - got[0].timestamp == pytest.approx(span_trace / 2, abs=0.05)
        data = json.loads(report.read_text())
        assert data["sent"] == len(frames) and data["sent_by_message"]["ImuAccel"] > 100
        assert data["send_lateness_s"]["count"] == len(frames)
        assert "sent        300 frames" in out
        # --only keeps one message; --inputs-only drops what the sensors do not send.
        rc, _, err = run_cli(capsys, "replay", str(trace), "--interface", "virtual",
                             "--iface", channel, "--only", "ImuRate,0B0", "--quiet")
        assert rc == 0, err
        got = drain(rx)
        assert {m.arbitration_id for m in got} == {0x0A1, 0x0B0}
        assert len(got) == sum(m.arbitration_id in (0x0A1, 0x0B0) for m in frames)
    finally:
        rx.shutdown()


def test_replay_inputs_only_drops_recorded_predictions(capsys, tmp_path):
    frames = _frames(40)
    pred = [can.Message(timestamp=frames[k].timestamp, arbitration_id=0x200, data=bytes(8),
                        is_extended_id=False) for k in range(0, 40, 10)]
    trace = tmp_path / "bench.log"
    write_trace(trace, sorted([*frames, *pred], key=lambda m: m.timestamp))
    channel = "cli-replay-inputs"
    rx = can.Bus(interface="virtual", channel=channel)
    try:
        rc, out, err = run_cli(capsys, "replay", str(trace), "--interface", "virtual",
                               "--iface", channel, "--inputs-only", "--quiet")
        got = drain(rx)
    finally:
        rx.shutdown()
    assert rc == 0, err
    assert len(got) == 40 and 0x200 not in {m.arbitration_id for m in got}
    assert "skipped     4 (filtered)" in out


@pytest.mark.parametrize("argv, message", [
    (["{tmp}/missing.blf"], "no such file"),
    (["{tmp}/x.mp3"], "unknown trace format"),
    (["{tmp}/ok.log", "--only", "NotAMessage"], "neither a frame id nor a message"),
    (["{tmp}/ok.log", "--iface", "vcan7"], "cannot open"),
])
def test_replay_errors_are_one_line(capsys, tmp_path, argv, message):
    write_trace(tmp_path / "ok.log", _frames(5))
    rc, _, err = run_cli(capsys, "replay", *[a.format(tmp=tmp_path) for a in argv])
    assert rc == 1, err
    assert err.count("\n") == 1 and message in err


def test_record_writes_what_was_on_the_bus_and_tallies_it(capsys, tmp_path):
    frames = _frames(200)
    end_s = frames[-1].timestamp
    bad = can.Message(timestamp=end_s + 0.002, arbitration_id=0x0A0, data=bytes(8),
                      is_extended_id=False)  # its CRC does not check
    foreign = can.Message(timestamp=end_s + 0.004, arbitration_id=0x7A5, data=b"\x01",
                          is_extended_id=False)
    channel = "cli-record"
    sender = can.Bus(interface="virtual", channel=channel)
    sent: list[can.Message] = []

    def traffic() -> None:
        time.sleep(0.3)  # the recorder's bus is open by then
        play(sender, [*frames, bad, foreign], MonotonicClock())
        sent.extend([*frames, bad, foreign])

    thread = threading.Thread(target=traffic)
    thread.start()
    out_file = tmp_path / "bench.blf"
    try:
        rc, out, err = run_cli(capsys, "record", "--interface", "virtual", "--iface", channel,
                               "--out", str(out_file), "--duration", "1.5s", "--quiet",
                               "--json", str(tmp_path / "rec.json"))
    finally:
        thread.join()
        sender.shutdown()
    assert rc == 0, err
    got = load_trace(out_file)
    result = compare_traces(sent, got, tolerance_s=0.05)
    assert result.equal, str(result)
    tally = json.loads((tmp_path / "rec.json").read_text())
    assert tally["frames"] == 202
    assert tally["by_message"]["ImuAccel"] == sum(m.arbitration_id == 0x0A0 for m in frames) + 1
    assert tally["by_message"]["0x7A5"] == 1
    assert tally["rejects"] == {"bad_crc": 1, "unknown_id": 1}
    assert "failed      1 bad_crc" in out
