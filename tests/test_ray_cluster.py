"""A real two-node Ray cluster on 127.0.0.1: a head and one more worker node, each its own
``ray start`` (one CPU each). A small loop sweep and a two-trial tune go through
``--ray-address`` and must give exactly what the local paths give."""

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


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)  # --block: ray stops its node's processes
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:  # the head's drain can hang once its GCS is gone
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
        for proc in (worker, head):
            if proc is not None:
                _stop(proc)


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


def test_a_two_trial_tune_on_the_cluster_equals_the_local_ray(cluster, tmp_path):
    _hil(*TUNE, "--ray-address", cluster, "--out", "cluster", cwd=tmp_path)
    _hil(*TUNE, "--jobs", "2", "--out", "here", cwd=tmp_path)

    def found(folder: str) -> dict:
        data = json.loads((tmp_path / folder / "tune.json").read_text())
        trials = sorted(data["stages"]["skyhook"], key=lambda t: t["config"]["skyhook_ns_per_m"])
        for t in trials:  # everything but how long each run took
            t["rows"] = [{k: v for k, v in r.items() if k != "wall_s"} for r in t["rows"]]
        return {"trials": trials, "chosen": data["chosen"], "shipped": data["shipped"]}

    cluster_found, here_found = found("cluster"), found("here")
    assert len(here_found["trials"]) == 2
    assert cluster_found == here_found
    toml = (tmp_path / "cluster" / "ecu.toml").read_text()
    from sim_ecu.config import load_config

    control = load_config(tmp_path / "cluster" / "ecu.toml").control
    for key, value in cluster_found["chosen"].items():
        assert getattr(control, key) == pytest.approx(value, abs=1e-6), (key, toml)
