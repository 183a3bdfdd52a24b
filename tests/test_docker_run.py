"""The image, built and run: real containers on a real Docker daemon, on the host network.

scripts/docker_stage.sh starts the daemon, builds the image and runs this file (scripts/test.sh
runs that as its own stage); run by hand, it needs a daemon at ``DOCKER_HOST`` with the
image ``HIL_DOCKER_IMAGE`` (default pigcnn-hil) built, and skips without them (fails with
``HIL_REQUIRE_DOCKER=1``, as in CI). The containers talk over python-can's host-local
``udp_multicast`` bus on a group drawn per test, which this process hears too: it decodes
the daemon's PredStatus and the ECU's DamperStatus frames itself (CRC and counter checked).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest

from hil.canbus import make_bus
from hil.canbus.codec import Codec, Decoded
from hil.canbus.contract import load_contract
from hil.harness.processes import free_port, multicast_group

pytestmark = [pytest.mark.docker, pytest.mark.slow, pytest.mark.realtime]

ROOT = Path(__file__).resolve().parents[1]
IMAGE = os.environ.get("HIL_DOCKER_IMAGE", "pigcnn-hil")
COMPOSE = ROOT / "docker" / "compose.yaml"
SIZE_GOAL_BYTES = 400e6
DRIVE_S = 20.0  # the replayed drive, looped
HEALTHY_WITHIN_S = 90.0
STOP_WITHIN_S = 5.0
PREVIEW = 2  # DamperMode's value table in the DBC: 2 "Preview"


def _docker(*args: str, timeout: float = 120.0, check: bool = True
            ) -> subprocess.CompletedProcess[str]:
    out = subprocess.run(["docker", *args], capture_output=True, text=True, timeout=timeout,
                         stdin=subprocess.DEVNULL)
    if check and out.returncode != 0:
        raise AssertionError(f"docker {' '.join(args)}: exit {out.returncode}: "
                             f"{(out.stderr or out.stdout).strip()[-2000:]}")
    return out


def _unavailable(why: str) -> None:
    if os.environ.get("HIL_REQUIRE_DOCKER") == "1":
        pytest.fail(f"{why} (HIL_REQUIRE_DOCKER=1)")
    pytest.skip(f"{why}: scripts/docker_stage.sh starts a daemon, builds the image, runs these")


@pytest.fixture(scope="module")
def image() -> str:
    if shutil.which("docker") is None:
        _unavailable("no docker command")
    info = _docker("info", "--format", "{{.ServerVersion}}", check=False, timeout=30)
    if info.returncode != 0:
        _unavailable(f"no Docker daemon at {os.environ.get('DOCKER_HOST', 'the default socket')}")
    if _docker("image", "inspect", IMAGE, check=False).returncode != 0:
        _unavailable(f"no image {IMAGE}")
    return IMAGE


@pytest.fixture(scope="module")
def traces() -> Iterator[Path]:
    """A folder the containers' user (uid 10001) can read, with a short simulated drive."""
    folder = Path(tempfile.mkdtemp(prefix="hil-docker-traces-"))
    folder.chmod(0o755)
    drive = folder / "drive.log"
    out = subprocess.run([sys.executable, "-m", "hil", "convert", "sim", "track_a",
                          "--speed-kmh", "60", "--duration-s", f"{DRIVE_S:g}", "--out",
                          str(drive)], capture_output=True, text=True, timeout=300, cwd=folder)
    assert out.returncode == 0, out.stderr
    drive.chmod(0o644)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture
def out_dir() -> Iterator[Path]:
    """A folder the containers write their JSON summaries into."""
    folder = Path(tempfile.mkdtemp(prefix="hil-docker-out-"))
    folder.chmod(0o777)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


class BusWatch:
    """This process on the containers' bus: valid PredStatus frames and DamperStatus modes."""

    def __init__(self, group: str) -> None:
        self._codec = Codec(load_contract())
        self._bus = make_bus("udp_multicast", group)
        self.valid_predictions = 0
        self.invalid_predictions = 0
        self.modes: Counter[int] = Counter()
        self.rejected = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self._bus.recv(timeout=0.2)
            if msg is None:
                continue
            frame = self._codec.decode(msg)
            if not isinstance(frame, Decoded):
                self.rejected += 1
            elif frame.name == "PredStatus":
                if frame.values["PredValid"] == 1:
                    self.valid_predictions += 1
                else:
                    self.invalid_predictions += 1
            elif frame.name == "DamperStatus":
                self.modes[int(frame.values["DamperMode"])] += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self._bus.shutdown()


@pytest.fixture
def group() -> Iterator[tuple[str, BusWatch]]:
    name = multicast_group()
    watch = BusWatch(name)
    yield name, watch
    watch.close()


def _wait(what: str, ok, timeout_s: float, detail=lambda: "") -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if ok():
            return
        time.sleep(0.5)
    raise AssertionError(f"{what}: not within {timeout_s:g} s; {detail()}")


def _health(container: str) -> str:
    return _docker("inspect", "-f", "{{.State.Health.Status}}", container).stdout.strip()


def _stop_within(container: str) -> float:
    """``docker stop`` (SIGTERM, SIGKILL after the limit), timed; the container must have
    ended by itself with status 0 well inside the limit."""
    t0 = time.monotonic()
    _docker("stop", "--time", f"{STOP_WITHIN_S + 5:g}", container, timeout=60)
    took = time.monotonic() - t0
    state = json.loads(_docker("inspect", "-f", "{{json .State}}", container).stdout)
    logs = _docker("logs", "--tail", "5", container, check=False)
    assert state["ExitCode"] == 0 and not state["OOMKilled"], (container, state, logs.stderr)
    assert took < STOP_WITHIN_S, f"{container}: SIGTERM to exit took {took:.1f} s"
    return took


def _run_detached(name: str, *args: str, health: bool = False, env: dict[str, str] | None = None,
                  volumes: tuple[str, ...] = ()) -> str:
    argv = ["run", "-d", "--name", name, "--network", "host"]
    if not health:
        argv.append("--no-healthcheck")
    for key, value in (env or {}).items():
        argv += ["-e", f"{key}={value}"]
    for volume in volumes:
        argv += ["-v", volume]
    _docker(*argv, IMAGE, *args)
    return name


def test_the_image_is_lean_torch_free_and_runs_as_a_user(image):
    size = int(_docker("image", "inspect", "-f", "{{.Size}}", image).stdout)
    print(f"\nimage {image}: {size / 1e6:.0f} MB")
    assert size <= SIZE_GOAL_BYTES, f"{size / 1e6:.0f} MB"
    probe = ("import importlib.util, os, sys; "
             "print(os.getuid(), [n for n in ('torch', 'matplotlib', 'asammdf') "
             "if importlib.util.find_spec(n)])")
    out = _docker("run", "--rm", "--network", "none", "--entrypoint", "python", image, "-c",
                  probe)
    assert out.stdout.split(None, 1) == ["10001", "[]\n"], out.stdout
    # a command of the training stack says in one line what it needs
    train = _docker("run", "--rm", "--network", "none", image, "train", "x.toml", check=False)
    assert train.returncode == 1, train
    assert train.stderr.strip().splitlines() == [
        "hil train: error: this needs torch, which the runtime install leaves out "
        "(pip install 'pigcnn-hil[train]')"], train.stderr
    assert "PredStatus" in _docker("run", "--rm", "--network", "none", image, "dbc").stdout


def test_daemon_ecu_and_replay_containers_predict_and_stop_on_sigterm(image, traces, out_dir,
                                                                      group):
    channel, watch = group
    port = free_port("127.0.0.1")
    bus = ["--interface", "udp_multicast", "--iface", channel]
    tag = f"hil-test-{os.getpid()}-{port}"
    names: list[str] = []
    try:
        names.append(_run_detached(
            f"{tag}-daemon", "run", *bus, "--api-port", str(port), "--json",
            "/data/out/run.json", health=True, env={"HIL_API_PORT": str(port)},
            volumes=(f"{out_dir}:/data/out",)))
        names.append(_run_detached(
            f"{tag}-ecu", "ecu", *bus, "--mode", "preview", "--json", "/data/out/ecu.json",
            volumes=(f"{out_dir}:/data/out",)))
        names.append(_run_detached(
            f"{tag}-replay", "replay", "/data/traces/drive.log", *bus, "--loop",
            "--inputs-only", "--quiet", volumes=(f"{traces}:/data/traces:ro",)))
        daemon, ecu, replay = names
        _wait("the daemon container healthy", lambda: _health(daemon) == "healthy",
              HEALTHY_WITHIN_S, lambda: f"health {_health(daemon)}; " +
              _docker("logs", "--tail", "3", daemon, check=False).stderr)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=5) as resp:
            assert resp.status == 200
        _wait("valid predictions on the bus", lambda: watch.valid_predictions >= 100, 60,
              lambda: f"{watch.valid_predictions} valid, {watch.invalid_predictions} invalid")
        _wait("the ECU in preview", lambda: watch.modes[PREVIEW] >= 10, 60,
              lambda: f"DamperStatus modes {dict(watch.modes)}")
        assert watch.rejected == 0  # every frame on the bus decodes, CRC and all
        took = {name: _stop_within(name) for name in (replay, ecu, daemon)}
        print(f"\nvalid PredStatus seen {watch.valid_predictions}, "
              f"invalid {watch.invalid_predictions}; DamperStatus modes {dict(watch.modes)}; "
              "SIGTERM to exit: " + ", ".join(f"{n.rsplit('-', 1)[1]} {s:.2f} s"
                                              for n, s in took.items()))
    finally:
        for name in names:
            _docker("rm", "-f", name, check=False)
    run = json.loads((out_dir / "run.json").read_text())
    assert run["valid_cycles"] > 0 and run["cycles"] > 0
    ecu_summary = json.loads((out_dir / "ecu.json").read_text())
    assert ecu_summary["mode_cycles"].get("PREVIEW", 0) > 0, ecu_summary["mode_cycles"]


def _compose_command() -> list[str]:
    plugin = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True)
    if plugin.returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    _unavailable("neither 'docker compose' nor docker-compose")
    raise AssertionError  # not reached


def test_compose_brings_the_loop_up_and_down(image, traces, group):
    channel, watch = group
    port = free_port("127.0.0.1")
    project = f"hil-smoke-{os.getpid()}-{port}"
    env = dict(os.environ, HIL_INTERFACE="udp_multicast", HIL_CHANNEL=channel,
               HIL_API_PORT=str(port), HIL_TRACES=str(traces), HIL_TRACE="drive.log")
    compose = [*_compose_command(), "-p", project, "-f", str(COMPOSE)]

    def run(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
        out = subprocess.run([*compose, *args], capture_output=True, text=True, env=env,
                             timeout=180, stdin=subprocess.DEVNULL)
        assert not check or out.returncode == 0, (args, out.stdout, out.stderr)
        return out

    try:
        run("up", "-d", "--no-build")
        ids = {svc: run("ps", "-q", svc).stdout.strip() for svc in ("daemon", "ecu", "replay")}
        assert all(ids.values()), ids
        _wait("the compose daemon healthy", lambda: _health(ids["daemon"]) == "healthy",
              HEALTHY_WITHIN_S, lambda: f"health {_health(ids['daemon'])}; " +
              run("logs", "--tail", "3", check=False).stdout)
        _wait("valid predictions on the bus", lambda: watch.valid_predictions >= 50, 60,
              lambda: f"{watch.valid_predictions} valid, {watch.invalid_predictions} invalid")
        _wait("the ECU in preview", lambda: watch.modes[PREVIEW] >= 10, 60,
              lambda: f"DamperStatus modes {dict(watch.modes)}")
        t0 = time.monotonic()
        run("stop", "-t", f"{STOP_WITHIN_S + 5:g}")
        took = time.monotonic() - t0
        for svc, cid in ids.items():
            state = json.loads(_docker("inspect", "-f", "{{json .State}}", cid).stdout)
            assert state["ExitCode"] == 0, (svc, state)
        # the three are stopped one after another
        assert took < 3 * STOP_WITHIN_S, f"compose stop took {took:.1f} s"
        print(f"\ncompose: valid PredStatus seen {watch.valid_predictions}; "
              f"stop of the three {took:.2f} s")
    finally:
        run("down", "-v", "-t", "5", check=False)
