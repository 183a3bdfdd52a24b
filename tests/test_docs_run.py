"""Every ``hil`` command line the README and docs/ show, run.

Each runs as its own process in one working folder, in the order of the workflows below (a
later command uses what an earlier one wrote, as a reader following the docs would), and
must exit 0. Where a command as written would take minutes to hours here, its step says the
one way it is shortened (a duration, an epoch of a few hundred samples, the offline drive's
length); the downloaded PVS 9 folder is a synthetic one in the real layout
(:func:`hil.pvs.layout.write_pvs_folder`). Commands that name ``vcan0``, or a config that
does, run on a host-local udp_multicast group drawn per workflow, and the API and fault-API
ports on free ones: the vcan suite (tests/vcan, in the VM) runs ``hil run``, ``ecu``,
``replay``, ``record``, ``demo`` and ``loop --nodes plant`` on vcan0 itself.

:func:`test_every_docs_command_line_has_a_step` fails for a docs command that no step runs
(and for a step whose command the docs no longer show): a new or changed line cannot go
unrun. tests/test_docs_commands.py checks every mention in the prose against the parser.
"""

from __future__ import annotations

import json
import os
import random
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from hil.canbus.link import CYCLING_MESSAGE
from tests.test_docs_commands import LINES

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

ROOT = Path(__file__).resolve().parents[1]
PVS_DRIVE_S = 12.0  # the synthetic PVS 9 (the real one is 915 s)
START_TIMEOUT_S = 120.0
# The console script a reader runs, not ``python -m hil``: that would put the working folder
# first on the import path, where ``hil export --out hil/model/bundled`` has made a ``hil/``.
HIL = [str(Path(sys.executable).with_name("hil"))]
RUN_TIMEOUT_S = 600.0


@dataclass(frozen=True)
class Step:
    """One command of a workflow.

    ``doc``: the command exactly as the docs show it (None: a step of ours between the docs'
    lines, ``argv`` then names it). ``subs``: (as written, as run) text replacements, each of
    which must apply. ``background``: started, then left running until ``ready`` shows in
    its output; it gets SIGINT after ``hold_s`` (0: when the workflow ends) and must then
    exit 0. ``files``: what must exist, non-empty, afterwards; ``expect``: what its output
    must show, where exit 0 alone would not prove the workflow did its work.
    """

    doc: str | None
    subs: tuple[tuple[str, str], ...] = ()
    argv: str | None = None
    control: str = ""  # "stop" / "wait": SIGINT / await the last background ``argv``; "call"
    background: bool = False
    ready: str = ""
    hold_s: float = 0.0
    env: dict[str, str] = field(default_factory=dict)
    files: tuple[str, ...] = ()
    expect: str = ""  # a regex its output (stdout and stderr) must show
    then: Callable[[Path, dict[str, int]], None] | None = None

    @property
    def command(self) -> str:
        text = self.doc if self.doc is not None else self.argv
        assert text is not None
        for old, new in self.subs:
            assert old in text, f"{text!r}: the step's substitution {old!r} no longer applies"
            text = text.replace(old, new)
        return text


def short(doc: str, *subs: tuple[str, str], **kw) -> Step:  # type: ignore[no-untyped-def]
    return Step(doc, subs=subs, **kw)


def ours(argv: str, **kw) -> Step:  # type: ignore[no-untyped-def]
    return Step(None, argv=argv, **kw)


def stop(sub: str) -> Step:
    """SIGINT the last background ``hil SUB`` (the README's ``kill -INT %2``)."""
    return Step(None, argv=f"hil {sub}", control="stop")


def wait(sub: str) -> Step:
    """Let the last background ``hil SUB`` end by itself."""
    return Step(None, argv=f"hil {sub}", control="wait")


def call(fn: Callable[[Path, dict[str, int]], None]) -> Step:
    return Step(None, argv=fn.__name__, control="call", then=fn)


# Up once its bus is open: the first lines come before.
DAEMON_UP = f"hil run: {CYCLING_MESSAGE}"
ECU_UP = f"hil ecu: {CYCLING_MESSAGE}"
RECORD_UP = r"hil record: "
TRAIN_SHORT = "--epochs 1 --samples 256 --val-samples 256"
EVAL_SHORT = " --tracks track_b --speeds 60 --masses 5500 --duration-s 8"
PAPER_EVAL = ('hil eval --protocol paper --model "PI-GCNN (bundled)=hil/model/bundled/model.json" '
              "--model causal=runs/paper-causal/model.json --model "
              '"paper protocol=runs/paper-protocol/model.json" --tracks track_b --masses 5500 '
              "--json eval-paper.json")


def train(doc: str, config: str) -> Step:
    return short(doc, (config, config + " " + TRAIN_SHORT),
                 files=(f"{_train_out(config)}/model.json",))


def _train_out(config: str) -> str:
    text = (ROOT / config).read_text(encoding="utf-8")
    m = re.search(r'^out\s*=\s*"([^"]+)"', text, flags=re.M)
    assert m, config
    return m.group(1)


def _post_fault(port_key: str) -> Callable[[Path, dict[str, int]], None]:
    """The README's curl line: one fault posted to the running replay's fault API, once the
    daemon beside it predicts: its first window is about 1.3 s of input, and on a loaded
    machine a stalled replay may restart it (StaleInput): the endpoint's ``prediction``
    says when it is valid."""

    def post(_: Path, ports: dict[str, int]) -> None:
        url = f"http://127.0.0.1:{ports[port_key]}/faults"
        deadline = time.monotonic() + 8.0
        while True:
            with urllib.request.urlopen(url, timeout=10) as resp:
                prediction = json.loads(resp.read())["prediction"]
            if (prediction and prediction["valid"]) or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        assert prediction and prediction["valid"], f"no valid prediction in 8 s: {prediction}"
        body = json.dumps({"fault": "corrupt-crc:ImuRate@+0+0.05"}).encode()
        request = urllib.request.Request(
            url, data=body, method="POST",
            headers={"Authorization": "Bearer change-me", "Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=10) as resp:
            assert resp.status in (200, 201), resp.status
            assert "corrupt-crc" in resp.read().decode()

    return post


def _write_my_road(work: Path, _: dict[str, int]) -> None:
    """docs/simulator.md's scenario file, taken from its own code block."""
    doc = (ROOT / "docs/simulator.md").read_text(encoding="utf-8")
    m = re.search(r"## Scenario files.*?```toml\n(.*?)```", doc, flags=re.S)
    assert m, "docs/simulator.md lost its example scenario"
    (work / "my_road.toml").write_text(m.group(1), encoding="utf-8")


# The workflows, in the order they run; the docs they come from in the comments.
WORKFLOWS: dict[str, list[Step]] = {
    # README "Workflows"
    "contract": [
        short("hil dbc"),
        short("hil dbc --vectors"),
        short("hil demo --bus-only --duration 5 --record /tmp/demo.log",
              ("/tmp/demo.log", "demo.log"), files=("demo.log",)),
        short("hil demo --bus-only --iface vcan0", (" --iface vcan0", " --iface vcan0 "
                                                     "--duration 3")),
        short("hil demo --bus-only"),  # docs/demo.md
    ],
    # README "Simulate, build the training set, read a PVS drive"; docs/simulator.md
    "simulate": [
        short("hil sim track_b --out runs/b.npz --plot runs/b.png",
              files=("runs/b.npz", "runs/b.png")),
        short("hil sim track_a --speed-kmh 120 --mass-kg 3000 --out runs/a.npz",
              files=("runs/a.npz",)),
        short("hil sim track_b --out runs/track_b.npz --plot runs/track_b.png",
              files=("runs/track_b.npz", "runs/track_b.png")),
        short("hil sim track_a --speed-kmh 120 --mass-kg 3000 --out runs/a_120_3000.npz",
              files=("runs/a_120_3000.npz",)),
        call(_write_my_road),
        short("hil sim my_road.toml --seed 7 --out runs/mine.npz", files=("runs/mine.npz",)),
        short("hil dataset --out data/train", ("data/train", "data/train --runs 6 "
                                                "--duration-s 10"),
              files=("data/train/manifest.json",)),
        short("hil dataset --info data/train"),
        short('hil pvs "PVS 9" --axes x=x,y=y,z=z --out runs/pvs9.npz',
              files=("runs/pvs9.npz",)),
    ],
    # README "Train, export and score the model"; docs/model.md
    "train": [
        short("hil dataset --out data/train-quiet --steady-keep 0.2 --quiet-runs 24",
              ("--quiet-runs 24", "--quiet-runs 2 --runs 6 --duration-s 10"),
              files=("data/train-quiet/manifest.json",)),
        train("hil train configs/pigcnn-level.toml", "configs/pigcnn-level.toml"),
        short("hil export runs/pigcnn-level/model.json --out runs/pigcnn-level",
              files=("runs/pigcnn-level/model.onnx",)),
        short("hil eval --model runs/pigcnn-level/model.json --plots eval-plots",
              ("--plots eval-plots", "--plots eval-plots" + EVAL_SHORT)),
        train("hil train configs/pigcnn-cpu.toml", "configs/pigcnn-cpu.toml"),
        train("hil train configs/baseline-bilstm.toml", "configs/baseline-bilstm.toml"),
        train("hil train configs/ablation-m0.toml", "configs/ablation-m0.toml"),
        ours("hil train configs/ablation-full.toml " + TRAIN_SHORT,
             files=("runs/ablation-full/model.json",)),
        short("hil eval --model M0=runs/ablation-m0/model.json "
              "--model full=runs/ablation-full/model.json",
              ("full=runs/ablation-full/model.json",
               "full=runs/ablation-full/model.json" + EVAL_SHORT)),
        short('hil eval --pvs "data/PVS 9"'),
        train("hil train configs/pigcnn.toml", "configs/pigcnn.toml"),
        train("hil train configs/baseline-cnn1d.toml", "configs/baseline-cnn1d.toml"),
        train("hil train configs/choice-window64.toml", "configs/choice-window64.toml"),
        ours("hil train configs/ablation-m1.toml " + TRAIN_SHORT),
        ours("hil train configs/ablation-m2.toml " + TRAIN_SHORT),
        short("hil export runs/pigcnn-level/model.json --out hil/model/bundled",
              files=("hil/model/bundled/model.onnx",)),
        # The previous bundled model of the doc's table is a git revision: ours is in the repo.
        short('hil eval --model "20 × 64k=/tmp/d64377b/hil/model/bundled/model.json" '
              "--model full=runs/ablation-full/model.json --model M0=runs/ablation-m0/model.json"
              " --model M1=runs/ablation-m1/model.json --model M2=runs/ablation-m2/model.json "
              "--json eval1.json",
              ("/tmp/d64377b/hil/model/bundled/model.json",
               str(ROOT / "hil/model/bundled/model.json")),
              ("--json eval1.json", "--json eval1.json" + EVAL_SHORT), files=("eval1.json",)),
        short("hil eval --model 1D-CNN=runs/baseline-cnn1d/model.json --model "
              'Bi-LSTM=runs/baseline-bilstm/model.json --model "full + road '
              'gain=runs/pigcnn-cpu/model.json" --plots plots2 --json eval2.json',
              ("--json eval2.json", "--json eval2.json" + EVAL_SHORT), files=("eval2.json",)),
        short('hil eval --speeds 30 --model "full + road gain (bundled)='
              'runs/pigcnn-cpu/model.json" --model 1D-CNN=runs/baseline-cnn1d/model.json '
              "--model Bi-LSTM=runs/baseline-bilstm/model.json --model "
              "full=runs/ablation-full/model.json --model M0=runs/ablation-m0/model.json "
              "--model M1=runs/ablation-m1/model.json --model M2=runs/ablation-m2/model.json "
              "--plots plots3 --json eval3.json",
              ("--json eval3.json", "--json eval3.json --tracks track_b --masses 5500 "
               "--duration-s 12"), files=("eval3.json",)),
        ours("hil export runs/pigcnn-cpu/model.json --out runs/x"),  # docs/daemon.md's model
        # docs/evaluation.md: the causal ceiling and the ridge, by speed
        short("hil eval --tracks track_b --masses 5500 --json eval-ceiling.json",
              ("--json eval-ceiling.json", "--json eval-ceiling.json --speeds 60 "
               "--duration-s 8"), files=("eval-ceiling.json",)),
        # docs/model.md "Reproducing the paper": the causal twin, the buffered model, both
        train("hil train configs/paper-causal.toml", "configs/paper-causal.toml"),
        train("hil train configs/paper-protocol.toml", "configs/paper-protocol.toml"),
        short(PAPER_EVAL, ("--json eval-paper.json", "--json eval-paper.json --speeds 60 "
                           "--lead-speed-kmh 60 --duration-s 8"), files=("eval-paper.json",)),
    ],
    # README "Run the predictor daemon"; docs/daemon.md
    "daemon": [
        short("hil run --iface vcan0", background=True, ready=DAEMON_UP, hold_s=2),
        short("hil run --config configs/daemon.toml --json run.json", background=True,
              ready=DAEMON_UP, hold_s=2, files=("run.json",)),
        short("hil run --interface virtual --duration 10s", ("10s", "3s")),
        short("hil run --config configs/daemon.toml --model runs/x/model.json --backend "
              "torch --json run.json", background=True, ready=DAEMON_UP, hold_s=2),
        short("hil bench cwt"),
        short("hil bench daemon --duration 600s", ("600s", "3s")),
        short("hil bench ingest --duration 60s", ("60s", "3s")),
        short("hil bench suite", ("suite", "suite --duration 3s --drive 8s")),
        short("hil bench offline", ("offline", "offline --drive 8s"),  # docs/benchmarks.md
              expect=r"x real time"),
        short("hil bench trace --trace-file runs/pvs9-bench-915.blf",
              ("--trace-file", "--drive 8s --trace-file"), files=("runs/pvs9-bench-915.blf",),
              expect=r"MiB resident"),
        short("hil bench loop --duration 30s", ("30s", "3s"),  # docs/demo.md
              expect=r"CPU cores plant \(this process\) \d\.\d\d, hil run \d\.\d\d, hil ecu "
                     r"\d\.\d\d, total \d\.\d\d"),
    ],
    # README "Run the damper ECU and close the loop"; docs/ecu.md
    "ecu": [
        short("hil ecu --iface vcan0", background=True, ready=ECU_UP, hold_s=2),
        short("hil ecu --iface vcan0 --mode skyhook --config configs/ecu.toml --json ecu.json",
              background=True, ready=ECU_UP, hold_s=2, files=("ecu.json",)),
        short("hil loop track_b --speeds 60 --loads 5500 --lags 25",
              ("--lags 25", "--lags 25 --duration 3s")),
        # The whole comparison is 40 runs of whole tracks: two short cases, in this process
        # like every sweep here.
        short("hil loop --out runs/loop",
              ("hil loop", "hil loop track_b --speeds 60 --loads 5500 --lags 25 --duration 3s "
                           "--controllers skyhook,passive"),
              files=("runs/loop/comparison.md", "runs/loop/comparison.json")),
        # One trial of the first stage on cut roads: the search, its table and its ECU file.
        short("hil tune --trials 12 --out runs/tune",
              ("--trials 12", "--stages skyhook --trials 1 --duration 6s"),
              files=("runs/tune/tune.md", "runs/tune/ecu.toml")),
        short("hil loop --ecu-config runs/tune/ecu.toml --out runs/loop-tuned",
              ("hil loop", "hil loop track_b --speeds 60 --loads 5500 --lags 25 --duration 3s "
                           "--controllers skyhook --jobs 1"),
              files=("runs/loop-tuned/comparison.md",)),
        short("hil loop", ("hil loop", "hil loop track_a --speeds 60 --loads 5500 --lags 20 "
                                       "--duration 2s --out runs/loop2")),  # docs/ecu.md
        short("hil loop track_a --controllers preview --speeds 60 --loads 5500 --lags 25 "
              "--duration 20s --inject stale@10-10.5 --inject corrupt@15-15.01",
              ("20s", "9s"), ("@10-10.5", "@5-5.5"), ("@15-15.01", "@7-7.01")),
        short("hil loop track_b --controllers preview --speeds 60 --loads 5500 --lags 25 "
              "--realtime",
              ("--realtime", "--realtime --duration 3s")),
        # The NON-CAUSAL bound (docs/ecu.md): minutes per case as written; one cut road, a
        # short horizon and the per-axle plans here.
        *(short(f"hil loop dev_rough dev_proving --controllers {who} --speeds {speeds} "
                f"--loads 4500 --lags 30{extra} --jobs 1 --out runs/{out}",
                ("dev_rough dev_proving", "dev_rough"),
                ("--lags 30", "--lags 30 --duration 1.5s --mpc-horizon-ms 40 --mpc-per-axle"),
                files=(f"runs/{out}/comparison.md",))
          for who, speeds, extra, out in (
              ("passive,skyhook,oracle,mpc", "25", "", "mpc-bound-25"),
              ("passive,skyhook,oracle,mpc", "50", "", "mpc-bound-50"),
              ("skyhook,mpc_rear", "25,50", "", "mpc-bound-rear"),
              ("skyhook,oracle", "25,50", " --ecu-config configs/ecu-axle.toml",
               "mpc-bound-axle"))),
        # Three processes: the daemon and the ECU in the background, the plant in front.
        short("hil run --iface vcan0", background=True, ready=DAEMON_UP),
        short("hil ecu --iface vcan0", background=True, ready=ECU_UP,
              expect=r"predictions used [1-9]"),  # the daemon's, while the plant drove
        short("hil loop track_b --realtime --iface vcan0 --nodes plant --controllers preview "
              "--speeds 60 --loads 5500 --lags 25", ("--lags 25", "--lags 25 --duration 4s")),
    ],
    # README "Replay a recorded drive"; docs/traces.md; docs/docker.md
    "replay": [
        # simulate's run, made here too: the two halves of the docs run share no folder.
        ours("hil sim track_b --out runs/b.npz"),
        short('hil convert pvs "data/PVS 9" --out runs/pvs9.blf --verify',
              files=("runs/pvs9.blf",)),
        short("hil run --iface vcan0", background=True, ready=DAEMON_UP),
        short("hil record --iface vcan0 --out runs/pvs9-bench.blf", background=True,
              ready=RECORD_UP),
        short("hil replay runs/pvs9.blf --iface vcan0"),
        stop("record"),  # kill -INT %2
        ours("hil eval --trace runs/pvs9-bench.blf", expect=r"\| daemon \(recorded\) \| -?\d"),
        short("hil convert sim track_b --speed-kmh 60 --out runs/b.log", files=("runs/b.log",)),
        ours("hil convert trace runs/pvs9-bench.blf --out candump-2026-12-15.log"),
        short("hil replay candump-2026-12-15.log --iface vcan0 --speed 2 --start 120s "
              "--duration 30s", ("120s", "4s"), ("30s", "6s")),
        short("hil replay runs/pvs9-bench.blf --iface vcan0 --inputs-only --loop",
              background=True, ready=r"hil replay: ", hold_s=3),
        short("hil bench replay --duration 60s", ("60s", "3s")),
        short('hil convert pvs "data/PVS 9" --out runs/pvs9.blf', files=("runs/pvs9.blf",)),
        short("hil convert sim runs/b.npz --out runs/b.log"),
        short("hil convert sim track_a --speed-kmh 60 --out runs/a.asc", files=("runs/a.asc",)),
        short("hil convert trace candump-2026-12-15.log --out bench.blf", files=("bench.blf",)),
        short('hil convert pvs "data/PVS 9" --out runs/pvs9.mf4 --verify',
              files=("runs/pvs9.mf4",)),
        short('hil convert pvs "data/PVS 9" --out traces/pvs9.blf', files=("traces/pvs9.blf",)),
        # docs/traces.md's bench session: record while the daemon predicts on a replay.
        stop("run"),
        short("hil run --iface vcan0", background=True, ready=DAEMON_UP),
        short("hil record --iface vcan0 --out bench.blf", background=True, ready=RECORD_UP),
        ours("hil replay runs/pvs9.blf --iface vcan0"),
        stop("record"),
        short("hil record --iface vcan0 --out bench.log --duration 60s --json bench.json",
              ("60s", "8s"), background=True, ready=RECORD_UP, files=("bench.json",)),
        ours("hil replay runs/pvs9.blf --iface vcan0 --duration 6s"),
        wait("record"),
        short("hil replay bench.log --iface vcan0 --speed 2 --start 120s --duration 30s",
              ("120s", "1s"), ("30s", "4s")),
        short("hil replay bench.blf --iface vcan0 --inputs-only --loop", background=True,
              ready=r"hil replay: ", hold_s=3),
        short("hil replay bench.blf --iface vcan0 --only ImuAccel,ImuRate --exclude 0B0"),
        short("hil eval --trace bench.blf --json bench-eval.json --plots bench-plots",
              files=("bench-eval.json",), expect=r"\| daemon \(recorded\) \| -?\d"),
    ],
    # README "Faults on purpose"; docs/faults.md
    "faults": [
        short("hil loop track_a --controllers preview --speeds 60 --loads 5500 --lags 20 "
              "--duration 10s --inject stick:ImuAccel.AccelZ_mps2@4+0.5 "
              "--inject slow:WheelSpeeds=2@6+1"),
        short("hil loop track_a --controllers preview --speeds 60 --loads 5500 --lags 20 "
              "--duration 10s --inject stick:ImuAccel.AccelZ_mps2@4+0.5"),
        short("hil run --iface vcan0", background=True, ready=DAEMON_UP),
        short("hil replay runs/pvs9.blf --iface vcan0 --inject drop:ImuAccel@30+0.1",
              ("@30+", "@8+")),
        short("hil replay runs/pvs9.blf --iface vcan0 --inject slow:ImuAccel=2@30+2 --inject "
              "slow:ImuRate=2@30+2 --json r.json", ("@30+", "@8+"), files=("r.json",)),
        short("hil replay runs/pvs9.blf --iface vcan0 --fault-api 8090",
              ("8090", "{fault_api}"), env={"HIL_API_TOKEN": "change-me"}, background=True,
              ready=r"fault endpoint on ", then=_post_fault("fault_api"),
              # the posted fault's outcome: its frames, and the daemon's flag for it
              expect=r"corrupt-crc:ImuRate@\+0\+0\.05\s+[1-9]\d*\s+\d+ \S*InputE2E"),
        wait("replay"),
        short("hil bench faults", ("faults", "faults --only stuck")),
        short("hil bench restart"),
    ],
    # docs/demo.md
    "demo": [
        short("hil demo", ("hil demo", "hil demo --duration 4s")),
        short("hil demo --duration 20s --no-compare --out runs/demo-short", ("20s", "4s"),
              files=("runs/demo-short/demo.html",)),
        short("hil demo --iface vcan0", (" --iface vcan0", " --iface vcan0 --duration 4s "
                                                           "--no-compare")),
        short("hil demo --interface virtual", ("virtual", "virtual --duration 4s "
                                                          "--no-compare")),
    ],
}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _on_group(argv: list[str], group: str) -> list[str]:
    """vcan0 (named, or in the config) -> a host-local multicast group; the API on a free
    port rather than 8080, which a reader's machine may have in use."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] == "--iface" and argv[i + 1] == "vcan0":
            out += ["--interface", "udp_multicast", "--iface", group]
            i += 2
            continue
        out.append(argv[i])
        i += 1
    sub = out[1]
    if sub in ("run", "ecu", "record", "replay") and "--interface" not in out:
        out += ["--interface", "udp_multicast", "--iface", group]
    if sub in ("run", "demo") and "--api-port" not in out and "--bus-only" not in out:
        out += ["--api-port", str(_free_port())]
    return out


class _Background:
    def __init__(self, step: Step, argv: list[str], work: Path, env: dict[str, str]) -> None:
        self.step, self.argv = step, argv
        self.since = time.monotonic()
        self.log = work / f".bg-{len(list(work.glob('.bg-*')))}.log"
        self._file = self.log.open("w", encoding="utf-8")
        self.proc = subprocess.Popen([*HIL, *argv[1:]], cwd=work,
                                     stdout=self._file, stderr=subprocess.STDOUT, env=env,
                                     stdin=subprocess.DEVNULL)

    def output(self) -> str:
        return self.log.read_text(encoding="utf-8", errors="replace")

    def wait_ready(self) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not re.search(self.step.ready, self.output()):
            assert self.proc.poll() is None, f"`{shlex.join(self.argv)}` ended before it was " \
                f"up:\n{self.output()[-3000:]}"
            assert time.monotonic() < deadline, f"`{shlex.join(self.argv)}` not up in " \
                f"{START_TIMEOUT_S:g} s:\n{self.output()[-3000:]}"
            time.sleep(0.1)

    def finish(self, interrupt: bool = True, check: bool = True) -> None:
        if interrupt and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            rc = self.proc.wait(RUN_TIMEOUT_S)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
            self._file.close()
        assert rc == 0 or not check, \
            f"`{shlex.join(self.argv)}` exited {rc}:\n{self.output()[-3000:]}"


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A reader's checkout: the configs and the DBC where the docs say, a PVS folder."""
    from hil.pvs.layout import write_pvs_folder

    work = tmp_path_factory.mktemp("docs-run")
    for name in ("configs", "dbc"):
        (work / name).symlink_to(ROOT / name)
    write_pvs_folder(work / "data/PVS 9", duration_s=PVS_DRIVE_S, seed=9)
    (work / "PVS 9").symlink_to(work / "data/PVS 9")
    return work


def _check(step: Step, work: Path, output: str) -> None:
    for name in step.files:
        path = work / name
        assert path.is_file() and path.stat().st_size > 0, f"`{step.command}` wrote no {name}"
    if step.expect:
        assert re.search(step.expect, output), \
            f"`{step.command}` did not show {step.expect!r}:\n{output[-3000:]}"


#: The workflows in two halves that share no file (each in its own working folder), one per
#: test file, so pytest-xdist's workers take one each (scripts/test.sh: --dist loadfile);
#: tests/test_docs_run_second.py runs the second.
FIRST_HALF = ("simulate", "train", "daemon")
SECOND_HALF = ("contract", "ecu", "replay", "faults", "demo")


@pytest.mark.parametrize("name", FIRST_HALF)
def test_docs_workflow_runs(name: str, work: Path) -> None:
    run_workflow(name, work)


def run_workflow(name: str, work: Path) -> None:
    group = f"239.74.{random.randint(1, 254)}.{random.randint(1, 254)}"
    ports = {"fault_api": _free_port()}
    # The sweeps in this process: each would start a local Ray (some 10 s), and what runs
    # here is the command line, not Ray (tests/test_ray_cluster.py and the fan-out tests
    # check that). hil tune needs Ray Tune: it starts its local Ray.
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "HIL_JOBS": "1"}
    running: list[_Background] = []
    took: list[str] = []

    def end(bg: _Background, interrupt: bool) -> None:
        running.remove(bg)
        bg.finish(interrupt)
        _check(bg.step, work, bg.output())
        took.append(f"{shlex.join(bg.argv)} (background) {time.monotonic() - bg.since:.1f} s")

    try:
        for step in WORKFLOWS[name]:
            started = time.monotonic()
            if step.control == "call":
                assert step.then is not None
                step.then(work, ports)
                continue
            if step.control in ("stop", "wait"):
                sub = step.command.split()[1]
                end(next(b for b in reversed(running) if b.argv[1] == sub),
                    interrupt=step.control == "stop")
                continue
            argv = _on_group(shlex.split(step.command.format(**ports)), group)
            step_env = {**env, **step.env}
            if step.background:
                bg = _Background(step, argv, work, step_env)
                running.append(bg)
                bg.wait_ready()
                if step.then is not None:
                    step.then(work, ports)
                if step.hold_s:
                    time.sleep(step.hold_s)
                    end(bg, interrupt=True)
                continue
            out = subprocess.run([*HIL, *argv[1:]], cwd=work,
                                 env=step_env, capture_output=True, text=True,
                                 timeout=RUN_TIMEOUT_S, stdin=subprocess.DEVNULL)
            assert out.returncode == 0, (f"`{shlex.join(argv)}` exited {out.returncode}:\n"
                                         f"{out.stdout[-2000:]}\n{out.stderr[-3000:]}")
            _check(step, work, out.stdout + out.stderr)
            took.append(f"{shlex.join(argv)} {time.monotonic() - started:.1f} s")
        while running:
            end(running[-1], interrupt=True)
    finally:
        print(f"\n{name}: " + "; ".join(took))
        for bg in running:  # after a failure: stop what still runs
            bg.finish(interrupt=True, check=False)


def test_every_docs_command_line_has_a_step() -> None:
    assert sorted(FIRST_HALF + SECOND_HALF) == sorted(WORKFLOWS)  # each workflow runs once
    shown = {command for _, command in LINES}
    steps = {step.doc for steps in WORKFLOWS.values() for step in steps if step.doc}
    missing = sorted(shown - steps)
    assert not missing, "docs command lines no test runs (add a step to WORKFLOWS):\n" + \
        "\n".join(f"{where}: {cmd}" for where, cmd in LINES if cmd in missing)
    stale = sorted(steps - shown)
    assert not stale, f"steps for commands the docs no longer show: {stale}"
    for step in (step for steps in WORKFLOWS.values() for step in steps):
        assert step.command  # each substitution still applies to its line
