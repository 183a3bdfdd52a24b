"""The runtime install (pyproject's dependencies, no extras) has no torch, matplotlib or
asammdf, and the runtime commands never import them.

Each check runs ``hil`` in a child process where those packages cannot be imported (an
import finder first on ``sys.meta_path`` raises ModuleNotFoundError for them, as an
install without them would) and which reports every attempt to import one. The container
image is the real install without them: tests/test_docker_run.py runs it.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from hil.child import hil_env
from hil.harness.processes import multicast_group

ROOT = Path(__file__).resolve().parents[1]
LEFT_OUT = ("torch", "matplotlib", "asammdf", "ray")
RUNNER = r'''
import atexit, importlib, importlib.abc, json, sys

left_out, report, argv = set(sys.argv[1].split(",")), sys.argv[2], sys.argv[3:]
tried = []


class LeftOut(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in left_out:
            tried.append(name)
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None


sys.meta_path.insert(0, LeftOut())
atexit.register(lambda: open(report, "w").write(json.dumps(sorted(set(tried)))))
if argv[0] == "--import":  # as a node's start-up does: python-can's MF4 support left out
    from hil.startup import prune
    prune(["run"])
    for module in argv[1:]:
        importlib.import_module(module)
    sys.exit(0)
sys.argv = ["hil", *argv]
from hil.__main__ import main
sys.exit(main())
'''
#: What a node's process imports: the daemon and its API, the ECU, replay and record.
NODE_MODULES = ("hil.cli", "service.daemon", "service.api.app", "sim_ecu.node",
                "hil.cli.replay", "hil.cli.record", "hil.trace.player", "hil.trace.recorder",
                "hil.model.runner", "service.model_swap")


def _start(tmp_path: Path, name: str, *argv: str) -> tuple[subprocess.Popen[str], Path]:
    runner = tmp_path / "lean_runner.py"
    runner.write_text(RUNNER, encoding="utf-8")
    report = tmp_path / f"{name}.tried.json"
    proc = subprocess.Popen([sys.executable, "-P", str(runner), ",".join(LEFT_OUT), str(report),
                             *argv], cwd=tmp_path, env=hil_env(), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL)
    return proc, report


def _lean(tmp_path: Path, name: str, *argv: str, timeout: float = 120.0
          ) -> tuple[int, str, list[str]]:
    """(exit status, stderr, the left-out modules it tried to import) of ``hil ARGV``."""
    proc, report = _start(tmp_path, name, *argv)
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, err, json.loads(report.read_text())


def test_the_runtime_dependencies_leave_the_training_stack_to_extras():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    names = {re.split(r"[<>=!\[ ;]", dep, maxsplit=1)[0].lower() for dep in project["dependencies"]}
    assert not names & set(LEFT_OUT), names & set(LEFT_OUT)
    extras = project["optional-dependencies"]
    assert any(d.startswith("torch==") for d in extras["train"])
    assert any(d.startswith("matplotlib") for d in extras["train"])
    assert any(d.startswith("asammdf") for d in extras["mf4"])
    assert any(d.startswith("ray[tune]==") for d in extras["ray"])
    # the developer install (scripts/setup.sh) keeps everything
    setup = (ROOT / "scripts" / "setup.sh").read_text()
    assert re.search(r'^EXTRAS="train,mf4,ray,dev"$', setup, flags=re.M)


def test_a_node_process_imports_nothing_of_the_training_stack(tmp_path):
    rc, err, tried = _lean(tmp_path, "imports", "--import", *NODE_MODULES)
    assert rc == 0, err
    assert tried == []


def test_the_check_sees_an_import_of_torch(tmp_path):
    """The same check on a module that does import torch: it is seen, and it fails."""
    rc, err, tried = _lean(tmp_path, "checkpoint", "--import", "hil.model.checkpoint")
    assert rc != 0 and "No module named 'torch'" in err
    assert tried and tried[0] == "torch"


@pytest.mark.parametrize(("argv", "package", "extra"), [
    (("train", "configs/pigcnn-cpu.toml"), "torch", "train"),
    (("export", "hil/model/bundled/model.json", "--out", "out"), "torch", "train"),
])
def test_a_command_of_the_training_stack_says_in_one_line_what_it_needs(tmp_path, argv,
                                                                       package, extra):
    argv = tuple(str(ROOT / a) if a.endswith((".toml", ".json")) else a for a in argv)
    rc, err, _ = _lean(tmp_path, argv[0], *argv)
    assert rc == 1
    assert err.strip().splitlines() == [
        f"hil {argv[0]}: error: this needs {package}, which the runtime install leaves out "
        f"(pip install 'pigcnn-hil[{extra}]')"], err


@pytest.mark.slow
@pytest.mark.realtime
def test_run_ecu_replay_record_and_dbc_work_without_the_training_stack(tmp_path):
    """The five runtime commands, for real, on one host-local bus: a short drive replayed
    into the daemon and the ECU while it is recorded."""
    drive = tmp_path / "drive.log"
    made = subprocess.run([sys.executable, "-P", "-m", "hil", "convert", "sim", "track_a",
                           "--speed-kmh", "60", "--duration-s", "4", "--out", str(drive)],
                          cwd=tmp_path, env=hil_env(), capture_output=True, text=True,
                          timeout=300)
    assert made.returncode == 0, made.stderr
    bus = ("--interface", "udp_multicast", "--iface", multicast_group())
    rc, err, tried = _lean(tmp_path, "dbc", "dbc")
    assert (rc, tried) == (0, []), err
    nodes = {
        "run": _start(tmp_path, "run", "run", *bus, "--no-api", "--duration", "10s",
                      "--quiet", "--json", "run.json"),
        "ecu": _start(tmp_path, "ecu", "ecu", *bus, "--duration", "10s", "--quiet",
                      "--json", "ecu.json"),
        "record": _start(tmp_path, "record", "record", *bus, "--out", "bench.log",
                         "--duration", "9s", "--quiet"),
    }
    # the nodes are up once they have printed their first line (on stderr)
    for name, (proc, _) in nodes.items():
        assert proc.stderr is not None
        assert proc.stderr.readline(), f"hil {name} printed nothing"
    rc, err, tried = _lean(tmp_path, "replay", "replay", str(drive), *bus, "--quiet")
    assert (rc, tried) == (0, []), err
    for name, (proc, report) in nodes.items():
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, f"hil {name}: {err}"
        assert json.loads(report.read_text()) == [], name
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["frames_stored"].get("ImuAccel", 0) > 0  # the daemon heard the replay
    assert (tmp_path / "bench.log").stat().st_size > 0
