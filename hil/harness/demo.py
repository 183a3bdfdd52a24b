"""``hil demo``: the whole system in one command.

The simulator drives Track A in closed loop and in real time: the plant sends the IMU,
wheel-speed and suspension-travel frames, the daemon (``hil run``, the bundled model)
predicts, the damper ECU (``hil ecu``, preview mode) commands the dampers, and the plant
feels them; the daemon's API and dashboard serve it live.

By default the three are separate processes on python-can's ``udp_multicast`` bus, kept
on this host (time to live 0, a group of its own per run): no CAN hardware and no vcan, and
each node has a core's interpreter to itself. ``--iface vcan0`` runs the same processes on
SocketCAN. ``--interface virtual`` runs them as threads of one process on the in-process
bus (``hil loop --realtime``); on two cores that one interpreter is overloaded (docs/demo.md
has the figures), so it is not the default.

Beside it, in a low-priority process, the same drive runs in lockstep with the passive and
skyhook controllers, so the summary compares the three on the same road. At the end:
latency percentiles, missed cycles, ECU modes, the ride comfort of the three, the model's
phase lead on the obstacles crossed, a JSON file and an HTML report with plots.
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import html
import io
import json
import multiprocessing
import os
import re
import signal
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.canbus.link import CYCLING_MESSAGE
from hil.errors import HilError
from hil.harness.processes import Node, free_port, multicast_group, write_ecu_config
from hil.jsonsafe import json_safe

COMPARED = ("passive", "skyhook")


@dataclass(frozen=True)
class DemoConfig:
    duration_s: float = 60.0  # of track, after the simulator's lead-in
    track: str = "track_a"
    speed_kmh: float = 60.0
    total_mass_kg: float = 5500.0
    lag_ms: float = 20.0  # the dampers' coil time constant
    interface: str = "udp_multicast"  # or "socketcan" (vcan0), or "virtual" (one process)
    channel: str | None = None  # udp_multicast: a fresh group per run
    api_host: str = "127.0.0.1"
    api_port: int | None = 8080  # None: no API; 0: any free port
    api_token: str | None = None
    compare: bool = True  # passive and skyhook in lockstep beside it
    lead: bool = True  # the bundled model's phase lead on this drive, offline, at the end
    out_dir: Path = Path("runs/demo")
    status_every_s: float = 0.5
    start_timeout_s: float = 60.0  # for hil run and hil ecu to come up (imports, model load)


@dataclass
class DemoReport:
    config: DemoConfig
    interrupted: bool
    wall_s: float
    track_s: float
    api_url: str | None
    daemon: dict[str, Any]
    ecu: dict[str, Any]
    plant_cycles: int
    plant_late_cycles: int
    comfort: dict[str, dict[str, Any]]  # controller -> ride metrics
    phase_lead: dict[str, Any]
    files: dict[str, str] = field(default_factory=dict)
    #: CPU cores each process used over the real-time part (CPU seconds per second), and
    #: their total.
    cpu_cores: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["config"]["out_dir"] = str(self.config.out_dir)
        return json_safe(d)


def demo_case(config: DemoConfig, controller: str = "preview"):  # type: ignore[no-untyped-def]
    from hil.harness.loop.closed_loop import LoopCase
    from hil.sim.mr_damper import MRDamperParams
    from hil.sim.scenario import load_scenario

    scenario = load_scenario(config.track).with_overrides(
        speed_kmh=config.speed_kmh, total_mass_kg=config.total_mass_kg,
        duration_s=config.duration_s)
    damper = dataclasses.replace(MRDamperParams(), lag_s=config.lag_ms * 1e-3)
    return LoopCase(scenario, controller, damper)


def _lower_priority() -> None:
    """The comparison runs take only what the real-time nodes leave: SCHED_IDLE where the
    kernel has it (nice 19 alone still cost the plant thousands of late cycles)."""
    os.nice(19)
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_IDLE"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


def _lockstep_metrics(config: DemoConfig, controller: str) -> dict[str, Any]:
    """One comparison run (in the worker process)."""
    from hil.harness.loop.closed_loop import run_case

    result = run_case(demo_case(config, controller))
    return {"metrics": result.metrics.as_dict(), "wall_s": result.wall_s,
            "heave_accel_mps2": result.record.heave_accel_mps2.astype(np.float32),
            "time_s": result.record.time_s.astype(np.float32)}


def _compare_worker(config: DemoConfig, conn: Any) -> None:
    """The worker process: each comparison run in turn, its result (or the failure's
    traceback) sent back as ``(controller, result, traceback)``.

    It ignores SIGINT and SIGTERM: a Ctrl-C in the terminal, ``timeout`` or a service
    manager signal the whole process group, and the demo, not the signal, decides whether
    the comparison is still wanted (and ends this process when it is not)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _lower_priority()
    for controller in COMPARED:
        try:
            conn.send((controller, _lockstep_metrics(config, controller), None))
        except Exception:
            conn.send((controller, None, traceback.format_exc()))
            return


class Comparison:
    """The passive and skyhook runs of the demo's drive, in lockstep, in one low-priority
    process started beside the real-time part."""

    def __init__(self, config: DemoConfig) -> None:
        # spawn, not fork: this process holds (or will hold) ONNX Runtime's and torch's
        # threads. A pipe, not a queue: no semaphore, so no resource-tracker process either.
        ctx = multiprocessing.get_context("spawn")
        self._conn, child_conn = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(target=_compare_worker, args=(config, child_conn),
                                name="hil-demo-compare", daemon=True)
        self.proc.start()
        child_conn.close()  # the child's end: EOF here once the child is gone

    def results(self, stop: threading.Event,
                poll_s: float = 0.2) -> dict[str, dict[str, Any]] | None:
        """Every run's result, or None as soon as ``stop`` is set."""
        out: dict[str, dict[str, Any]] = {}
        while len(out) < len(COMPARED):
            if stop.is_set():
                return None
            if not self._conn.poll(poll_s):
                continue
            try:
                controller, result, failure = self._conn.recv()
            except EOFError:
                self.proc.join(1.0)
                raise RuntimeError(f"the comparison process ended (exit code "
                                   f"{self.proc.exitcode}) before the "
                                   f"{' and '.join(c for c in COMPARED if c not in out)} "
                                   "run") from None
            if failure is not None:
                raise RuntimeError(f"the {controller} lockstep run failed:\n{failure}")
            out[controller] = result
        return out

    def hurry(self) -> None:
        """Back to normal priority, once the real-time part is over and the demo only waits
        for these runs: at SCHED_IDLE they would wait for an idle core, which a busy
        machine may not have for minutes. Where the kernel refuses (raising a priority
        needs CAP_SYS_NICE or an RLIMIT_NICE), they stay low."""
        if not (hasattr(os, "sched_setscheduler") and self.proc.pid and self.proc.is_alive()):
            return
        base = os.getpriority(os.PRIO_PROCESS, 0)
        try:
            tasks = [int(t) for t in os.listdir(f"/proc/{self.proc.pid}/task")]
        except OSError:
            tasks = [self.proc.pid]
        for tid in tasks:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                os.setpriority(os.PRIO_PROCESS, tid, base)

    def close(self) -> None:
        """End the worker, whether or not it has finished (SIGKILL: it ignores SIGTERM, and
        holds nothing but its computation)."""
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join()
        self._conn.close()


class StatusLine(threading.Thread):
    """The live one-liner, every ``every_s``: ``line()`` builds it (a failure skips one)."""

    def __init__(self, line: Callable[[], str], emit: Callable[[str], None], every_s: float,
                 stop: threading.Event) -> None:
        super().__init__(name="demo-status", daemon=True)
        self.line, self.emit, self.every_s, self.stop_event = line, emit, every_s, stop

    def run(self) -> None:
        while not self.stop_event.wait(self.every_s):
            try:
                self.emit(self.line())
            except Exception:  # a status line must never end the demo
                continue


def _comfort_so_far(plant) -> str | None:  # type: ignore[no-untyped-def]
    """RMS of the IMU's vertical acceleration so far, gravity removed."""
    accel = plant.imu_accel_so_far()
    if accel is None:
        return None
    z = accel[:, 2] - 9.80665
    return f"vertical RMS {float(np.sqrt(np.mean(z * z))):.2f} m/s²"


def _local_line(nodes: dict[str, Any]) -> str:
    """Track time, cycle latency and missed cycles, ECU mode, comfort: all nodes here."""
    plant, daemon, ecu = nodes["plant"], nodes["daemon"], nodes["ecu"]
    parts = [f"t={plant.time_at(plant.k):6.1f} s"]
    if daemon is not None:
        e2e = daemon.latency.stages["end_to_end"]
        p50, p99 = (e2e.percentile(50), e2e.percentile(99)) if e2e.count else (None, None)
        parts.append(f"cycle p50 {_ms(p50)} ms p99 {_ms(p99)} ms, missed "
                     f"{daemon.keeper.missed_total if daemon.keeper else 0}/"
                     f"{daemon.predictor.counters.cycles}")
    if ecu is not None and ecu.last is not None:
        parts.append(f"ECU {ecu.last.mode.name.lower()}")
    return " | ".join(p for p in (*parts, _comfort_so_far(plant)) if p)


def _remote_line(plant, api_url: str | None, ecu: Node) -> str:  # type: ignore[no-untyped-def]
    """The same with the daemon and ECU as processes: the daemon's numbers from its API,
    the ECU's mode from its last logged transition."""
    import urllib.request

    parts = [f"t={plant.time_at(plant.k):6.1f} s"]
    if api_url:
        with urllib.request.urlopen(api_url + "stats?histograms=false", timeout=1) as resp:
            st = json.loads(resp.read())
        e2e = st["latency_since_start"]["end_to_end"]
        parts.append(f"cycle p50 {_ms(e2e.get('p50_s'))} ms p99 {_ms(e2e.get('p99_s'))} ms, "
                     f"missed {st['missed_cycles']}/{st['cycles']}")
    modes = re.findall(r"mode \w+ -> (\w+)", ecu.text())
    if modes:
        parts.append(f"ECU {modes[-1]}")
    return " | ".join(p for p in (*parts, _comfort_so_far(plant)) if p)


def run_demo(config: DemoConfig, *, status: Callable[[str], None] | None = None,
             say: Callable[[str], None] | None = None,
             stop: threading.Event | None = None) -> DemoReport:
    say = say or (lambda _line: None)
    stop = stop or threading.Event()
    if config.interface not in ("udp_multicast", "socketcan", "virtual"):
        raise HilError(f"hil demo runs on udp_multicast (default), socketcan or virtual, not "
                       f"{config.interface!r}")
    case = demo_case(config)
    config.out_dir.mkdir(parents=True, exist_ok=True)
    comparison = Comparison(config) if config.compare else None
    # The nodes' own stop: run_realtime sets it when the track ends, and ``stop`` must still
    # tell a later Ctrl-C or SIGTERM (while the comparison is awaited) from that.
    nodes_stop = threading.Event()
    threading.Thread(target=_forward, args=(stop, nodes_stop), name="demo-stop",
                     daemon=True).start()
    t0 = time.perf_counter()
    try:
        run = _in_process if config.interface == "virtual" else _apart
        result, daemon, ecu, api_url, cpu_cores = run(config, case, say, status, nodes_stop)
        wall_s = time.perf_counter() - t0
        interrupted = stop.is_set() and result.record.duration_s < config.duration_s - 0.1
        comfort = {"preview (real time)": result.metrics.as_dict()}
        traces = {"preview (real time)": (result.record.time_s, result.record.heave_accel_mps2)}
        if comparison is not None and not interrupted:
            say("waiting for the passive and skyhook runs of the same drive (lockstep)")
            comparison.hurry()
            runs = comparison.results(stop)
            if runs is None:  # stopped while waiting: the summary without them
                interrupted = True
            else:
                for controller, out in runs.items():
                    comfort[f"{controller} (lockstep)"] = out["metrics"]
                    traces[f"{controller} (lockstep)"] = (out["time_s"],
                                                          out["heave_accel_mps2"])
    finally:
        nodes_stop.set()  # ends the forwarding too
        if comparison is not None:
            comparison.close()
    lead: dict[str, Any] = {}
    pred = None
    if config.lead:
        say("phase lead of the model on the obstacles crossed (offline, on this drive)")
        lead, pred = phase_lead(result.record)
    report = DemoReport(config, interrupted, wall_s, result.record.duration_s, api_url,
                        daemon, ecu, result.plant_cycles, result.plant_late_cycles, comfort,
                        lead, cpu_cores=cpu_cores)
    json_path = config.out_dir / "demo.json"
    json_path.write_text(json.dumps(report.as_dict(), indent=1) + "\n", encoding="utf-8")
    html_path = config.out_dir / "demo.html"
    html_path.write_text(html_report(report, traces, result.record, pred), encoding="utf-8")
    report.files = {"json": str(json_path), "html": str(html_path)}
    return report


def _forward(source: threading.Event, target: threading.Event, poll_s: float = 0.05) -> None:
    """Set ``target`` once ``source`` is set; return when ``target`` is set either way."""
    while not target.wait(poll_s):
        if source.is_set():
            target.set()


def _in_process(config, case, say, status, stop):  # type: ignore[no-untyped-def]
    """Plant, daemon and ECU as threads of this process on the virtual bus."""
    from hil.harness.loop.closed_loop import run_realtime
    from hil.harness.loop.compare import _runner

    api = None
    api_url: list[str | None] = [None]
    watch_stop = threading.Event()

    def on_start(nodes: dict[str, Any]) -> None:
        nonlocal api
        daemon = nodes["daemon"]
        if config.api_port is not None and daemon is not None:
            from service.api.server import ApiServer

            api = ApiServer(daemon, config.api_host, config.api_port, config.api_token)
            api.start()
            api_url[0] = f"http://{config.api_host}:{api.bound_port}/"
            say(f"dashboard: {api_url[0]}  (API docs at {api_url[0]}docs)")
        if status is not None:
            StatusLine(lambda: _local_line(nodes), status, config.status_every_s,
                       watch_stop).start()

    try:
        cpu0, t0 = time.process_time(), time.perf_counter()
        result = run_realtime(case, interface="virtual", channel=config.channel,
                              runner=_runner(), stop=stop, on_start=on_start)
        cores = (time.process_time() - cpu0) / max(time.perf_counter() - t0, 1e-9)
    finally:
        watch_stop.set()
        if api is not None:
            api.stop()
    return (result, result.daemon or {}, result.ecu or {}, api_url[0],
            {"all (one process)": cores, "total": cores})


def _apart(config, case, say, status, stop):  # type: ignore[no-untyped-def]
    """The daemon and the ECU as ``hil run`` and ``hil ecu`` processes, the plant here."""
    from hil.harness.loop.closed_loop import run_realtime

    out = config.out_dir
    channel = config.channel or (
        multicast_group() if config.interface == "udp_multicast" else "vcan0")
    bus = ["--interface", config.interface, "--iface", channel]
    ecu_toml = write_ecu_config(case.scenario, out / "ecu.toml")
    if config.api_port is None:
        api = ["--no-api"]
    else:  # 0: any free port (hil run's own 0 means no API)
        port = config.api_port or free_port(config.api_host)
        api = ["--api-host", config.api_host, "--api-port", str(port)]
    env = dict(os.environ)
    if config.api_token:
        env["HIL_API_TOKEN"] = config.api_token
    for name in ("daemon.json", "ecu.json"):
        (out / name).unlink(missing_ok=True)
    daemon = Node("run", ["run", *bus, *api, "--json", str(out / "daemon.json")],
                  out / "daemon.log", env)
    ecu = Node("ecu", ["ecu", *bus, "--config", str(ecu_toml), "--mode", "preview",
                       "--json", str(out / "ecu.json")], out / "ecu.log", env)
    nodes = [daemon, ecu]
    watch_stop = threading.Event()
    api_url = None
    try:
        if config.api_port is not None:
            m = daemon.wait_for(r"API and dashboard on (http://\S+/)", config.start_timeout_s)
            api_url = m.group(1)
            say(f"dashboard: {api_url}  (API docs at {api_url}docs)")
        # Both buses open before the plant sends: a node's first lines come before its bus
        # opens, and what is sent before that never reaches it.
        daemon.wait_for(f"hil run: {CYCLING_MESSAGE}", config.start_timeout_s)
        ecu.wait_for(f"hil ecu: {CYCLING_MESSAGE}", config.start_timeout_s)
        say(f"daemon and ECU running as processes on {config.interface} {channel} "
            f"(logs in {out})")

        def on_start(local: dict[str, Any]) -> None:
            if status is not None:
                StatusLine(lambda: _remote_line(local["plant"], api_url, ecu), status,
                           config.status_every_s, watch_stop).start()

        before = _cpu_now(nodes)
        result = run_realtime(case, nodes=("plant",), interface=config.interface,
                              channel=channel, stop=stop, on_start=on_start)
        cpu_cores = _cores(before, _cpu_now(nodes))
    finally:
        watch_stop.set()
        for node in nodes:
            node.stop()
    summaries = []
    for name in ("daemon.json", "ecu.json"):
        path = out / name
        summaries.append(json.loads(path.read_text()) if path.is_file() else {})
    return result, summaries[0], summaries[1], api_url, cpu_cores


def _cpu_now(nodes: list[Node]) -> tuple[float, dict[str, float | None]]:
    """The wall clock, and the CPU seconds so far of this process (the plant) and of
    each node's."""
    return time.perf_counter(), {"plant (this process)": time.process_time(),
                                 **{f"hil {n.name}": n.cpu_s() for n in nodes}}


def _cores(before: tuple[float, dict[str, float | None]],
           after: tuple[float, dict[str, float | None]]) -> dict[str, float]:
    """CPU seconds per second between two :func:`_cpu_now` readings, each process's and
    their total (a process gone by the second reading is left out)."""
    wall_s = max(after[0] - before[0], 1e-9)
    cores = {name: (after[1][name] - t0) / wall_s for name, t0 in before[1].items()
             if t0 is not None and after[1].get(name) is not None}
    return {**cores, "total": sum(cores.values())}


def phase_lead(record) -> tuple[dict[str, Any], Any]:  # type: ignore[no-untyped-def]
    """The bundled model's lead on each obstacle hit of ``record`` (heave bands), per axle."""
    from hil.model.bundled import default_model_card
    from hil.model.checkpoint import load_model
    from hil.model.evaluate import evaluate_drive
    from hil.model.features import FeatureConfig
    from hil.model.plots import channel_name
    from hil.model.report import lead_timings
    from hil.model.shock_timing import lead_summary

    model, card = load_model(default_model_card())
    pred = evaluate_drive(record, {"PI-GCNN": (model, FeatureConfig.from_dict(card["features"]))})
    timings = lead_timings([pred])
    return {channel_name(ch): lead_summary(t) for ch, t in timings.items()}, pred


def _lead(summary: dict[str, Any]) -> str:
    median = summary.get("median_s")
    return "-" if median is None or not np.isfinite(median) else f"{median:+.3f} s"


def _ms(s: float | None) -> str:
    return "-" if s is None else f"{s * 1e3:.2f}"


def format_summary(r: DemoReport) -> str:
    d = r.daemon
    lat = d.get("latency_s", {})
    lines = [f"hil demo: {r.track_s:.1f} s of {r.config.track} at {r.config.speed_kmh:g} km/h, "
             f"{r.config.total_mass_kg:g} kg, in {r.wall_s:.1f} s"
             + (" (interrupted)" if r.interrupted else ""), "",
             "daemon latency (ms)   count      p50      p90      p99      max"]
    for stage in ("input_age", "feature", "inference", "encode", "send", "end_to_end"):
        s = lat.get(stage)
        if s and s.get("count"):
            lines.append(f"  {stage:<18} {s['count']:6d} {_ms(s['p50_s']):>8} "
                         f"{_ms(s['p90_s']):>8} {_ms(s['p99_s']):>8} {_ms(s['max_s']):>8}")
    after = d.get("cycles_from_first_valid", 0)
    share = f" ({100 * d.get('valid_cycles', 0) / after:.1f} % after the warm-up)" if after else ""
    lines.append(f"  cycles {d.get('cycles', 0)}, missed deadlines {d.get('missed_deadlines', 0)}"
                 f", valid {d.get('valid_cycles', 0)}{share}; plant cycles {r.plant_cycles}, "
                 f"late {r.plant_late_cycles}")
    modes = r.ecu.get("mode_cycles", {})
    if modes:
        total = sum(modes.values())
        lines.append("  ECU modes: " + ", ".join(f"{k.lower()} {100 * v / total:.0f} %"
                                                  for k, v in sorted(modes.items())))
    if r.cpu_cores:
        lines.append("  CPU cores in real time: " + ", ".join(
            f"{name} {v:.2f}" for name, v in r.cpu_cores.items()))
    lines += ["", "ride comfort (ISO 2631-1)      Wk RMS [m/s²]   VDV [m/s^1.75]   peak [m/s²]"]
    for name, m in r.comfort.items():
        lines.append(f"  {name:<28} {m['wk_rms_mps2']:13.3f} {m['vdv_mps175']:16.2f} "
                     f"{m['peak_accel_mps2']:13.2f}")
    lines += ["", "phase lead on the obstacles, the bundled model offline on this drive "
              "(median; > 0: the prediction peaked first)"]
    if not r.config.lead:
        lines.append("  not computed (--no-lead)")
    for channel, axles in r.phase_lead.items():
        for axle, names in axles.items():
            model = names.get("PI-GCNN", {})
            oracle = names.get("oracle", {})
            lines.append(f"  {channel:<14} {axle:<6} PI-GCNN {_lead(model)} "
                         f"({model.get('shocks', 0)} hits), perfect forecast {_lead(oracle)}")
    if r.files:
        lines += ["", f"wrote {r.files['json']} and {r.files['html']}"]
    return "\n".join(lines)


def _png(fig) -> str:  # type: ignore[no-untyped-def]
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _prediction_plot(pred, record) -> str:  # type: ignore[no-untyped-def]
    import matplotlib.pyplot as plt

    from hil.model.plots import channel_name

    fig, ax = plt.subplots(figsize=(11, 3.6), constrained_layout=True)
    ax.plot(pred.time_s, pred.target[:, 1], lw=0.8, label="realised next 0.5 s (target)")
    ax.plot(pred.time_s, pred.predictions["PI-GCNN"][:, 1], lw=0.8, label="PI-GCNN")
    ax.plot(pred.time_s, pred.predictions["persistence"][:, 1], lw=0.6, alpha=0.7,
            label="persistence")
    for ev in record.events:
        ax.axvline(ev.time_s, color="0.85", lw=0.6, zorder=0)
    ax.set_xlabel("time on track [s]")
    ax.set_ylabel(f"log(1 + E), {channel_name(1)}")
    ax.set_title("Predicted vibration energy of the next 0.5 s (the bundled model on this drive)")
    ax.legend(fontsize=8)
    return _png(fig)


def html_report(r: DemoReport, traces: dict[str, tuple[np.ndarray, np.ndarray]], record,  # type: ignore[no-untyped-def]
                pred) -> str:
    """One self-contained page: the summary and four plots (inline PNG, no network)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    images = []
    fig, ax = plt.subplots(figsize=(11, 3.6), constrained_layout=True)
    for name, (t, a) in traces.items():
        ax.plot(t, a, lw=0.6, label=name)
    for ev in record.events:
        ax.axvline(ev.time_s, color="0.85", lw=0.6, zorder=0)
    ax.set_xlabel("time on track [s]")
    ax.set_ylabel("heave acceleration [m/s²]")
    ax.set_title("Body heave acceleration, the three controllers (grey: obstacles)")
    ax.legend(fontsize=8)
    images.append(_png(fig))
    if pred is not None:
        images.append(_prediction_plot(pred, record))
    names = list(r.comfort)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.2), constrained_layout=True)
    axes[0].bar(names, [r.comfort[n]["wk_rms_mps2"] for n in names], color="tab:blue")
    axes[0].set_ylabel("Wk-weighted RMS [m/s²]")
    axes[1].bar(names, [r.comfort[n]["vdv_mps175"] for n in names], color="tab:orange")
    axes[1].set_ylabel("VDV [m/s^1.75]")
    for ax in axes:
        ax.tick_params(axis="x", labelsize=8, rotation=10)
    fig.suptitle("Ride comfort on the same drive (lower is better)")
    images.append(_png(fig))
    lat = r.daemon.get("latency_s", {})
    fig, ax = plt.subplots(figsize=(11, 3.2), constrained_layout=True)
    stages = [s for s in ("feature", "inference", "encode", "send", "end_to_end")
              if lat.get(s, {}).get("count")]
    for i, key in enumerate(("p50_s", "p99_s", "max_s")):
        ax.bar(np.arange(len(stages)) + (i - 1) * 0.27, [lat[s][key] * 1e3 for s in stages],
               width=0.27, label=key.removesuffix("_s"))
    ax.axhline(r.daemon.get("config", {}).get("cycle_ms", 10.0), color="red", lw=0.8,
               label="cycle period")
    ax.set_xticks(range(len(stages)), stages)
    ax.set_ylabel("ms")
    ax.set_title("Daemon latency per stage")
    ax.legend(fontsize=8)
    images.append(_png(fig))
    body = "".join(f'<p><img alt="plot" src="data:image/png;base64,{img}"></p>'
                   for img in images)
    return ("<!doctype html><html><head><meta charset='utf-8'><title>hil demo</title>"
            "<style>body{font-family:sans-serif;max-width:1040px;margin:2em auto}"
            "pre{background:#f4f4f4;padding:1em;overflow-x:auto}img{max-width:100%}</style>"
            "</head><body><h1>hil demo</h1><pre>" + html.escape(format_summary(r))
            + "</pre>" + body + "</body></html>\n")
