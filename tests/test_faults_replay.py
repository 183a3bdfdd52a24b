"""Faults on a live bus: ``hil replay --inject`` and the fault endpoint, on python-can's
in-process virtual bus."""

from __future__ import annotations

import json

import can
import pytest
from fastapi.testclient import TestClient

from hil.canbus.codec import Codec, Decoded, Packer
from hil.canbus.contract import load_contract
from hil.clock import ManualClock
from hil.faults.api import create_fault_app
from hil.faults.bus import FaultBus
from hil.faults.injector import FaultInjector
from hil.faults.monitor import FaultMonitor
from hil.trace.formats import write_trace
from tests.cli_run import drain, run_cli

CONTRACT = load_contract()
CODEC = Codec(CONTRACT)
TOKEN = "s3cret-token"


def sensor_frames(n: int, t0: float = 10.0) -> list[can.Message]:
    packer = Packer(CODEC)
    out = []
    for k in range(n):
        t = t0 + 0.002 * k
        out.append(packer.pack("ImuAccel", {"AccelX_mps2": 0.0, "AccelY_mps2": 0.0,
                                            "AccelZ_mps2": 9.8 + k * 1e-2},
                               timestamp=t).message)
        out.append(packer.pack("ImuRate", {"RateX_dps": 0.0, "RateY_dps": 0.0,
                                           "RateZ_dps": k * 0.1}, timestamp=t).message)
    return out


def test_replay_with_an_injected_fault(capsys, tmp_path):
    frames = sensor_frames(250)  # 0.5 s
    trace = tmp_path / "in.log"
    write_trace(trace, frames)
    channel = "faults-replay"
    rx = can.Bus(interface="virtual", channel=channel)
    try:
        report = tmp_path / "replay.json"
        rc, out, err = run_cli(capsys, "replay", str(trace), "--interface", "virtual",
                               "--iface", channel, "--quiet", "--json", str(report),
                               "--inject", "drop:ImuAccel@0.2+0.1",
                               "--inject", "stick:ImuRate.RateZ_dps=5@0.1+0.05")
        got = drain(rx)
    finally:
        rx.shutdown()
    assert rc == 0, err
    accel = [m for m in got if m.arbitration_id == 0x0A0]
    rate = [CODEC.decode(m) for m in got if m.arbitration_id == 0x0A1]
    # 50 ImuAccel frames (0.1 s at 500 Hz) never reached the bus, give or take one at each
    # edge (the window is on the replay's clock, the frames on the trace's).
    assert 48 <= 250 - len(accel) <= 52
    assert len(rate) == 250 and all(isinstance(d, Decoded) for d in rate)
    stuck = [d for d in rate if d.values["RateZ_dps"] == 5.0]
    assert 24 <= len(stuck) <= 26
    data = json.loads(report.read_text())
    faults = {f["fault"]: f for f in data["faults"]}
    assert faults["drop:ImuAccel@0.2+0.1"]["frames"] == 250 - len(accel)
    assert faults["stick:ImuRate.RateZ_dps=5@0.1+0.05"]["frames"] == len(stuck)
    # Nobody on the bus answered: no flag, no fallback, and the table says so.
    assert faults["drop:ImuAccel@0.2+0.1"]["detected_after_s"] is None
    assert "drop:ImuAccel@0.2+0.1" in out


def test_replay_refuses_a_bad_fault_in_one_line(capsys, tmp_path):
    write_trace(tmp_path / "ok.log", sensor_frames(5))
    rc, _, err = run_cli(capsys, "replay", str(tmp_path / "ok.log"), "--inject",
                         "stick:ImuRate.Yaw@1")
    assert rc == 2 and err.strip().count("\n") == 0
    assert "not a fault: 'stick:ImuRate.Yaw@1'" in err and "ImuRate.RateZ_dps" in err


@pytest.fixture
def endpoint():
    clock = ManualClock(0.0)
    inner = can.Bus(interface="virtual", channel="faults-api", preserve_timestamps=True)
    rx = can.Bus(interface="virtual", channel="faults-api")
    bus = FaultBus(inner, FaultInjector(CODEC), clock)
    monitor = FaultMonitor(CODEC, bus.run_time_s)
    client = TestClient(create_fault_app(bus, monitor, CONTRACT, TOKEN))
    yield clock, bus, rx, client
    bus.shutdown()
    rx.shutdown()


def test_endpoint_adds_a_fault_from_now(endpoint):
    clock, bus, rx, client = endpoint
    frames = sensor_frames(100, t0=0.0)
    for msg in frames[:40]:  # the first 0.04 s
        clock.sleep_until(msg.timestamp)
        bus.send(msg)
    auth = {"Authorization": f"Bearer {TOKEN}"}
    r = client.post("/faults", json={"fault": "drop:ImuRate@+0.01+0.02"}, headers=auth)
    assert r.status_code == 201, r.text
    (added,) = r.json()["added"]
    assert added["start_s"] == pytest.approx(0.038 + 0.01) and added["kind"] == "drop"
    for msg in frames[40:]:
        clock.sleep_until(msg.timestamp)
        bus.send(msg)
    got = []
    while (m := rx.recv(0)) is not None:
        got.append(m)
    rate_times = [m.timestamp for m in got if m.arbitration_id == 0x0A1]
    assert len(rate_times) == 100 - 10
    assert not any(0.048 - 1e-9 <= t < 0.068 - 1e-9 for t in rate_times)
    listing = client.get("/faults").json()
    (state,) = listing["faults"]
    assert state["frames"] == 10 and state["active"] is False
    assert state["detected_after_s"] is None  # no daemon on this bus


def test_endpoint_needs_the_token_and_says_what_is_wrong(endpoint):
    _, bus, _, client = endpoint
    body = {"fault": "drop:ImuRate@+0+1"}
    assert client.post("/faults", json=body).status_code == 401
    assert client.post("/faults", json=body,
                       headers={"Authorization": "Bearer nope"}).status_code == 401
    bad = client.post("/faults", json={"fault": "drop:Nothing@+0"},
                      headers={"Authorization": f"Bearer {TOKEN}"})
    assert bad.status_code == 422 and "no message 'Nothing'" in bad.json()["detail"]
    assert client.get("/faults").json()["faults"] == []  # nothing was added
    closed = TestClient(create_fault_app(bus, None, CONTRACT, None))
    assert closed.post("/faults", json=body,
                       headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 403


def test_endpoint_says_whether_the_prediction_is_valid_now():
    """GET /faults carries the daemon's latest PredStatus (valid, reasons), so a fault can be
    aimed at a valid prediction; None before the first one."""
    clock = ManualClock(0.0)
    inner = can.Bus(interface="virtual", channel="faults-api-prediction")
    bus = FaultBus(inner, FaultInjector(CODEC), clock)
    monitor = FaultMonitor(CODEC, bus.run_time_s)
    client = TestClient(create_fault_app(bus, monitor, CONTRACT, TOKEN))
    status = Packer(CODEC)
    reasons = dict.fromkeys((s for s in CONTRACT.message("PredStatus").payload_signals
                             if s.startswith("Reason")), 0)
    base = {**reasons, "ModelVersion": 1, "GateLevel": 0.5, "Horizon_ms": 500,
            "InputCounter": 0}
    try:
        assert client.get("/faults").json()["prediction"] is None
        for t, valid, warming in ((0.01, 0, 1), (0.02, 1, 0), (0.03, 1, 0)):
            clock.sleep_until(t)
            monitor.observe(status.pack("PredStatus", {**base, "PredValid": valid,
                                                       "ReasonWarmingUp": warming}).message,
                            clock.now())
        assert client.get("/faults").json()["prediction"] == {
            "valid": True, "reasons": [], "since_s": pytest.approx(0.02)}
        monitor.observe(status.pack("PredStatus", {**base, "PredValid": 0,
                                                   "ReasonStaleInput": 1}).message, 0.04)
        assert client.get("/faults").json()["prediction"] == {
            "valid": False, "reasons": ["StaleInput"], "since_s": pytest.approx(0.04)}
    finally:
        bus.shutdown()
