"""A real two-node Ray cluster on 127.0.0.1: a head and one more worker node, each its own
``ray start`` (one CPU each). A small loop sweep and a two-trial tune go through
``--ray-address`` and must give exactly what the same work gives in this process."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.ray, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
# A rough development road: each controller's ride differs within its first 4 s.
LOOP = ["loop", "dev_rough", "--speeds", "50", "--loads", "4500", "--lags", "25",
        "--controllers", "passive,skyhook,oracle,preview", "--duration", "4s"]
TUNE = ["tune", "--stages", "skyhook", "--trials", "2", "--duration", "6s", "--seed", "3"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(*argv: str, log: Path) -> subprocess.Popen:
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    # Ports of their own for the agents a node starts (their defaults are fixed numbers,
    # which the other node, or a local Ray of another test, may hold).
    ports = [arg for name in ("--dashboard-agent-listen-port", "--dashboard-agent-grpc-port",
                              "--metrics-export-port", "--runtime-env-agent-port")
             for arg in (name, str(_free_port()))]
    return subprocess.Popen([str(BIN / "ray"), "start", "--block", "--disable-usage-stats",
                             "--node-ip-address", "127.0.0.1", "--num-cpus", "1",
                             "--object-store-memory", str(200 * 1024 ** 2), *ports, *argv],
                            stdout=log.open("w"), stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)


def _alive_nodes(address: str) -> int:
    import ray

    ray.init(address=address, logging_level="error", log_to_driver=False)
    try:
        return sum(1 for n in ray.nodes() if n["Alive"])
    finally:
        ray.shutdown()


def _stop(*procs: subprocess.Popen | None) -> None:
    """SIGTERM to each ``--block`` process at once (ray stops its node's processes), then
    SIGKILL to any still there after 5 s (the head's drain can hang once its GCS is gone)."""
    running = [p for p in procs if p is not None and p.poll() is None]
    for proc in running:
        os.killpg(proc.pid, signal.SIGTERM)
    deadline = time.monotonic() + 5
    for proc in running:
        try:
            proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    logs = tmp_path_factory.mktemp("ray-cluster")
    port = _free_port()
    address = f"127.0.0.1:{port}"
    head = _start("--head", "--port", str(port), "--include-dashboard=false",
                  log=logs / "head.log")
    worker = None
    try:
        deadline = time.monotonic() + 60
        while True:  # the head's GCS listening
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert head.poll() is None, (logs / "head.log").read_text()[-2000:]
                assert time.monotonic() < deadline, "the Ray head did not start in 60 s"
                time.sleep(0.5)
        worker = _start("--address", address, log=logs / "worker.log")
        while _alive_nodes(address) < 2:
            assert worker.poll() is None, (logs / "worker.log").read_text()[-2000:]
            assert time.monotonic() < deadline, "the second node did not join in 60 s"
            time.sleep(0.5)
        yield address
    finally:
        _stop(worker, head)


def _hil(*argv: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    proc = subprocess.run([str(BIN / "hil"), *argv], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _rows(out: Path) -> list[dict]:
    rows = json.loads((out / "comparison.json").read_text())["rows"]
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_a_loop_sweep_on_the_two_node_cluster_equals_the_single_process_run(cluster, tmp_path):
    on_cluster = _hil(*LOOP, "--ray-address", cluster, "--out", "cluster", cwd=tmp_path)
    assert f"on the Ray cluster at {cluster}" in on_cluster.stderr
    _hil(*LOOP, "--jobs", "1", "--out", "here", cwd=tmp_path)
    cluster_rows, here_rows = _rows(tmp_path / "cluster"), _rows(tmp_path / "here")
    assert [r["controller"] for r in here_rows] == ["passive", "skyhook", "oracle", "preview"]
    assert all(r["wk_rms_mps2"] > 0 for r in here_rows)
    assert len({r["wk_rms_mps2"] for r in here_rows}) == 4  # four different rides
    assert cluster_rows == here_rows  # exactly: same seeds, same numbers
    assert len(list((tmp_path / "cluster" / "cases").glob("*.pkl"))) == 4


def test_a_two_trial_tune_on_the_cluster_equals_this_process(cluster, tmp_path):
    from hil.harness.loop import tune
    from hil.jsonsafe import json_safe
    from sim_ecu.config import load_config

    _hil(*TUNE, "--ray-address", cluster, "--out", "cluster", cwd=tmp_path)
    data = json.loads((tmp_path / "cluster" / "tune.json").read_text())
    trials = data["stages"]["skyhook"]
    assert len(trials) == 2
    shipped = [t for t in trials if t["config"] == tune.defaults("skyhook")]
    drawn = [t for t in trials if t["config"] != tune.defaults("skyhook")]
    assert len(shipped) == len(drawn) == 1
    assert shipped[0]["objective"] == 0.0  # the shipped skyhook against itself

    # The drawn trial again, in this process, against the cluster's reference rows (the
    # shipped trial's: tests/test_loop_tune.py shows they are what a run gives).
    stage = tune.Stage("skyhook", tune.development_cases(6.0), "skyhook", shipped[0]["rows"],
                       None)
    here = json.loads(json.dumps(json_safe(tune.run_trial(stage, drawn[0]["control"]))))

    def no_wall(rows: list[dict]) -> list[dict]:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]

    assert no_wall(drawn[0]["rows"]) == no_wall(here["rows"])  # exactly: same seeds
    for key in ("objective", "wk_change_pct", "tyre_change_pct", "stop_hits", "feasible"):
        assert drawn[0][key] == here[key], key
    best = min(trials, key=lambda t: t["objective"])
    assert data["chosen"] == tune._control_only(best["control"])
    control = load_config(tmp_path / "cluster" / "ecu.toml").control
    for key, value in data["chosen"].items():
        assert getattr(control, key) == pytest.approx(value, abs=1e-6), key
