"""The HTTP API against a running daemon: a real-time daemon on python-can's virtual bus,
fed a simulated drive's sensor frames, and FastAPI's test client on its app."""

from __future__ import annotations

import itertools
import sys
import threading
import time

import pytest
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families

from hil.canbus import make_bus
from hil.canbus.codec import Codec
from hil.canbus.contract import load_contract
from hil.canbus.drive_frames import sensor_frames
from hil.clock import MonotonicClock
from hil.trace.player import Player
from service.api.app import create_app
from service.api.server import SWITCH_INTERVAL_S
from service.config import DaemonConfig
from service.daemon import Daemon, open_runner
from tests.onnx_models import card_for, constant_model, pickle_payload
from tests.waiting import wait_until

#: Against the wall clock (threads, processes, real sleeps): scripts/beside_busy_loop.sh
#: runs these beside a busy loop.
pytestmark = pytest.mark.realtime

TOKEN = "s3cret-token"
DRIVE_S = 6.0
_channels = itertools.count()


@pytest.fixture(scope="module")
def frames():
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    record = simulate(load_scenario("track_b").with_overrides(
        speed_kmh=60, total_mass_kg=5500, duration_s=DRIVE_S))
    return list(sensor_frames(record, Codec(load_contract())))


class Running:
    """The daemon on its thread, the sensors replaying on another, the API's test client."""

    def __init__(self, frames, tmp_path, token: str | None = TOKEN) -> None:  # type: ignore[no-untyped-def]
        channel = f"api-test-{next(_channels)}"
        # A promotion budget a loaded machine meets (the default 5 ms is a real-time figure,
        # a benchmark's): the tests check the rule (1 ns refused, the budget accepted).
        config = DaemonConfig(interface="virtual", channel=channel, status_every_s=0,
                              shadow_max_p99_ms=100.0)
        self.daemon = Daemon(config, open_runner(config))
        self.daemon.models.store_dir = tmp_path / "models"
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.daemon.run, args=(self.stop,))
        self.thread.start()
        assert self.daemon.started.wait(30)
        self.sensors = make_bus("virtual", channel)
        self.player = threading.Thread(target=Player(
            self.sensors, lambda: frames, MonotonicClock(), spin_s=0.0).run)
        self.player.start()
        self.client = TestClient(create_app(self.daemon, token=token))
        # As ApiServer does in hil run: the API thread yields the GIL within 0.5 ms.
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)

    def wait_valid(self, timeout_s: float = 10.0) -> None:
        assert wait_until(lambda: self.daemon.recent and self.daemon.recent[-1].valid,
                          timeout_s), "the daemon never became valid"

    def stop_daemon(self) -> None:
        """Stop the daemon's loop (its final frames sent) and wait for it."""
        self.stop.set()
        self.thread.join(30)
        assert not self.thread.is_alive()

    def close(self) -> None:
        sys.setswitchinterval(self._switch)
        self.player.join(30)
        self.stop.set()
        self.thread.join(30)
        self.sensors.shutdown()


@pytest.fixture
def running(frames, tmp_path):
    r = Running(frames, tmp_path)
    yield r
    r.close()


@pytest.mark.slow
def test_health_stats_and_metrics_tell_the_truth(running):
    client = running.client
    early = client.get("/health")
    assert early.status_code == 503  # warming up: not ready, and it says why
    assert early.json()["checks"]["inputs_fresh"]["ok"] is False
    assert "ReasonWarmingUp" in early.json()["checks"]["inputs_fresh"]["detail"]
    running.wait_valid()
    # Readiness is of the moment (a cycle late by a machine stall reads "not on time"):
    # it must hold within a few tries once the predictions are valid.
    for _ in range(20):
        ok = client.get("/health")
        if ok.status_code == 200:
            break
        time.sleep(0.1)
    assert ok.status_code == 200, ok.json()
    assert all(c["ok"] for c in ok.json()["checks"].values())
    stats = client.get("/stats").json()
    d = running.daemon
    assert stats["cycles"] > 100 and stats["valid_cycles"] > 0
    assert stats["frames_in"]["ImuAccel"] > 500
    assert stats["frames_out"]["PredStatus"] >= stats["cycles"] - 1
    for key in ("latency_since_start", "latency_last_minute"):
        inf = stats[key]["inference"]
        assert inf["count"] > 0 and 0 < inf["p50_s"] <= inf["p99_s"] <= inf["max_s"] < 0.1
        assert sum(b["count"] for b in inf["histogram"]) == inf["count"]
    # A nominal sensor bus: IMU 2 x 500 Hz + wheels 100 Hz of 8-byte frames, about 24 % of
    # 500 kbit/s at worst-case stuffing, averaged over an uptime that began before the drive.
    assert 5.0 < stats["bus_load_pct"] < 30.0
    assert 0 <= stats["input_age_s"] < 0.1
    assert stats["decode_errors"] == {} and stats["model_swaps"] == 0
    collection = stats["garbage_collection"]  # by the cycle, in its slack: not automatic
    assert collection["automatic"] is False and collection["collecting"] is True
    score = stats["online_score"]
    assert score["window_s"] == 60.0 and score["scored_total"] >= score["pairs"] >= 0
    families = {f.name: f for f in text_string_to_metric_families(
        client.get("/metrics").text)}
    cycles = families["hil_cycles"].samples[0].value
    assert stats["cycles"] <= cycles <= d.predictor.counters.cycles
    imu = [s for s in families["hil_frames_in"].samples if s.labels.get("message") == "ImuAccel"]
    assert imu and imu[0].value >= stats["frames_in"]["ImuAccel"]
    buckets = [s for s in families["hil_stage_latency_seconds"].samples
               if s.name.endswith("_bucket") and s.labels["stage"] == "inference"]
    counts = [s.value for s in buckets]
    assert counts == sorted(counts) and counts[-1] > 0  # cumulative, ending at the count
    latest = client.get("/latest").json()
    assert latest["valid"] and len(latest["energy_db"]) == 12 and 0 <= latest["gate"] <= 1


@pytest.mark.slow
def test_model_upload_swap_and_rollback_with_the_token(running):
    client = running.client
    running.wait_valid()
    before = client.get("/model").json()
    assert before["active"]["source"] == "start" and before["previous"] is None
    graph = constant_model(2.0)
    files = {"card": ("model.json", card_for(graph)), "onnx": ("model.onnx", graph)}
    assert client.post("/model", files=files).status_code == 401
    bad = client.post("/model", files=files, headers={"Authorization": "Bearer nope"})
    assert bad.status_code == 401
    ok = client.post("/model", files=files, headers={"Authorization": f"Bearer {TOKEN}"})
    assert ok.status_code == 202, ok.text
    wait_until(lambda: running.daemon.models.swaps >= 1)
    after = client.get("/model").json()
    assert after["active"]["source"] == "upload" and after["previous"]["source"] == "start"
    assert after["active"]["sha256"] != before["active"]["sha256"]
    # A bad file: 400 with the reason, and the uploaded model keeps running.
    nan = constant_model(float("nan"))
    refused = client.post("/model", headers={"Authorization": f"Bearer {TOKEN}"},
                          files={"card": ("c.json", card_for(nan)), "onnx": ("m.onnx", nan)})
    assert refused.status_code == 400 and "non-finite" in refused.json()["detail"]
    assert client.get("/model").json()["active"]["sha256"] == after["active"]["sha256"]
    back = client.post("/model/rollback", headers={"Authorization": f"Bearer {TOKEN}"})
    assert back.status_code == 202
    wait_until(lambda: running.daemon.models.swaps >= 2)
    assert client.get("/model").json()["active"]["sha256"] == before["active"]["sha256"]


def test_mutations_are_refused_without_a_configured_token(frames, tmp_path):
    r = Running(frames[:10], tmp_path, token=None)
    try:
        graph = constant_model(2.0)
        resp = r.client.post("/model", headers={"Authorization": "Bearer anything"},
                             files={"card": ("model.json", card_for(graph)),
                                    "onnx": ("model.onnx", graph)})
        assert resp.status_code == 403 and "no API token" in resp.json()["detail"]
        assert r.client.post("/model/rollback").status_code == 403
        assert r.daemon.models.pending is None
    finally:
        r.close()


def test_a_pickle_upload_is_refused_and_never_runs(frames, tmp_path):
    r = Running(frames[:10], tmp_path)
    target = tmp_path / "pwned"
    try:
        payload = pickle_payload(str(target))
        resp = r.client.post("/model", headers={"Authorization": f"Bearer {TOKEN}"},
                             files={"card": ("model.json", card_for(payload)),
                                    "onnx": ("model.pt", payload)})
        assert resp.status_code == 400 and "pickle" in resp.json()["detail"]
        assert not target.exists()
    finally:
        r.close()


def test_the_openapi_schema_documents_every_endpoint(frames, tmp_path):
    r = Running(frames[:10], tmp_path)
    try:
        paths = r.client.get("/openapi.json").json()["paths"]
        assert {"/health", "/stats", "/metrics", "/model", "/model/rollback", "/stream",
                "/latest"} <= set(paths)
        assert r.client.get("/docs").status_code == 200
    finally:
        r.close()


@pytest.mark.slow
def test_repeated_swaps_under_load_land_one_cycle_each_and_lose_no_frame(running):
    """Ten swaps (upload, rollback, upload, ...) through the API while the daemon runs in
    real time on the sensor traffic and /stats is polled: each lands at one cycle's start,
    and every cycle still sends its frames. (The swap cycle's own cost is measured without
    other threads in test_service_model_swap.py; its real-time figures are printed here and
    in docs/api.md: timing belongs to benchmarks, not to assertions on a shared machine.)"""
    client = running.client
    running.wait_valid()
    headers = {"Authorization": f"Bearer {TOKEN}"}
    d = running.daemon
    for k in range(10):
        if k % 2 == 0:
            graph = constant_model(1.0 + 0.1 * k)
            resp = client.post("/model", headers=headers,
                               files={"card": ("model.json", card_for(graph)),
                                      "onnx": ("model.onnx", graph)})
        else:
            resp = client.post("/model/rollback", headers=headers)
        assert resp.status_code == 202, resp.text
        wait_until(lambda k=k: d.models.swaps >= k + 1, every_s=0.05,
                   meanwhile=lambda: client.get("/stats"))  # the API busy, at 20 Hz
        assert d.models.swaps == k + 1
    time.sleep(0.05)  # the cycle after the last swap fills in its missed count
    assert len(d.swap_log) == 10
    assert [r.source for r in d.swap_log] == ["upload", "rollback"] * 5
    cycles = [r.cycle for r in d.swap_log]
    assert cycles == sorted(set(cycles))  # one swap per cycle, in order
    # No cycle lost a frame: counted with the daemon stopped, since a cycle counts itself
    # before it sends (a loaded run read 164 cycles beside 163 frames mid-cycle). Stopping
    # sends one final invalid PredStatus.
    running.stop_daemon()
    assert d.frames_sent["PredStatus"] == d.predictor.counters.cycles + 1
    work = {k: d.latency.stages[k].percentile(99) for k in ("feature", "inference", "encode",
                                                                  "send")}
    print("swap cycles (ms):", [round(r.cycle_s * 1e3, 2) for r in d.swap_log],
          "missed at swaps:", sum(r.missed > 0 for r in d.swap_log),
          "missed during the run:", d.keeper.missed_total, "of", d.predictor.counters.cycles,
          "p99 per stage (ms):", {k: round(v * 1e3, 3) for k, v in work.items()})


@pytest.mark.slow
def test_a_shadow_model_runs_beside_is_scored_and_promoted_if_fast_enough(running):
    client = running.client
    d = running.daemon
    running.wait_valid()
    headers = {"Authorization": f"Bearer {TOKEN}"}
    assert client.post("/model/promote", headers=headers).status_code == 409  # no shadow
    graph = constant_model(0.7)
    resp = client.post("/model/shadow", headers=headers,
                       files={"card": ("model.json", card_for(graph)),
                              "onnx": ("model.onnx", graph)})
    assert resp.status_code == 202, resp.text
    active_before = d.models.active.sha256
    wait_until(lambda: d.shadow is not None and d.shadow.latency.count >= 150
               and d.scorer.scored.get("shadow"), timeout_s=10)
    model = client.get("/model").json()
    shadow = model["shadow"]
    assert shadow is not None and shadow["runs"] >= 150 and shadow["errors"] == 0
    lat = shadow["latency_ms"]
    assert 0 < lat["p50_s"] <= lat["p99_s"] <= lat["max_s"]
    assert shadow["online_score"]["scored_total"] > 0
    assert model["active"]["sha256"] == active_before  # the shadow changed nothing
    # Its scores beside the active one's, in /stats: a constant predictor has no R.
    stats = client.get("/stats").json()
    assert stats["online_score_shadow"]["pairs"] > 0
    assert all(v is None for v in stats["online_score_shadow"]["pearson_r"].values())
    # Too slow for a budget of 1 ns: refused, and it keeps running as the shadow.
    from service.model_swap import ModelRejected

    with pytest.raises(ModelRejected, match="does not fit"):
        d.promote_shadow(max_p99_s=1e-9)
    assert d.shadow is not None
    ok = client.post("/model/promote", headers=headers)
    assert ok.status_code == 202, ok.text
    wait_until(lambda: d.models.active.source == "promoted")
    assert d.models.active.source == "promoted" and d.models.active.sha256 != active_before
    assert client.get("/model").json()["shadow"] is None
