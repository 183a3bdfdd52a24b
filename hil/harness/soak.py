"""The soak run (``scripts/soak.py``): the closed loop in real time for an hour or more, the
daemon (``hil run``) and the ECU (``hil ecu``) as processes on a host-local ``udp_multicast``
bus as in ``hil demo``, the plant here, and a client polling the daemon's API once a second
(``/health``, ``/stats``) as a dashboard would. Every ``sample_every_s`` it records both
processes' resident memory and the daemon's last-minute latency, missed cycles and error
counts; at the end it compares the first and the last minutes.

What it shows: resident memory growth per hour (after the first minute, when the caches and
the allocator have settled), latency percentiles at the start and the end, missed deadlines,
and every error count (input faults, decode errors, bus errors, API answers other than 200).
"""

from __future__ import annotations

import dataclasses
import json
import os
import threading
import time
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.canbus.link import CYCLING_MESSAGE
from hil.jsonsafe import json_safe

WARMUP_S = 60.0  # memory growth is measured from here


@dataclass(frozen=True)
class SoakConfig:
    duration_s: float = 3600.0  # of track, in real time
    sample_every_s: float = 10.0
    poll_every_s: float = 1.0
    out_dir: Path = Path("runs/soak")
    speed_kmh: float = 60.0
    total_mass_kg: float = 5500.0


@dataclass
class Sample:
    t_s: float  # since the plant started
    daemon_rss_mib: float
    ecu_rss_mib: float
    cycles: int
    missed: int
    e2e_p50_ms: float | None  # the daemon's last minute
    e2e_p99_ms: float | None
    e2e_max_ms: float | None
    input_faults: int
    decode_errors: int
    bus_errors: int


@dataclass
class SoakReport:
    config: dict[str, Any]
    wall_s: float
    track_s: float
    samples: list[Sample] = field(default_factory=list)
    api_polls: int = 0
    api_errors: dict[str, int] = field(default_factory=dict)  # by endpoint and status
    health_not_ready: int = 0  # /health answered 503
    daemon: dict[str, Any] = field(default_factory=dict)
    ecu: dict[str, Any] = field(default_factory=dict)
    plant_cycles: int = 0
    plant_late_cycles: int = 0

    def growth_mib_per_h(self, which: str) -> float | None:
        """Resident memory growth after the warm-up: a least-squares slope, MiB per hour."""
        pts = [(s.t_s, getattr(s, f"{which}_rss_mib")) for s in self.samples
               if s.t_s >= min(WARMUP_S, self.track_s / 2)]
        if len(pts) < 3:
            return None
        n = len(pts)
        mt = sum(t for t, _ in pts) / n
        mv = sum(v for _, v in pts) / n
        var = sum((t - mt) ** 2 for t, _ in pts)
        if var == 0:
            return None
        return 3600.0 * sum((t - mt) * (v - mv) for t, v in pts) / var

    def summary(self) -> dict[str, Any]:
        s = self.samples
        first = next((x for x in s if x.t_s >= min(WARMUP_S, self.track_s / 2)), None)
        last = s[-1] if s else None
        return {
            "track_s": self.track_s, "wall_s": self.wall_s,
            "daemon_rss_mib": [first.daemon_rss_mib, last.daemon_rss_mib] if first and last
            else None,
            "ecu_rss_mib": [first.ecu_rss_mib, last.ecu_rss_mib] if first and last else None,
            "daemon_rss_growth_mib_per_h": self.growth_mib_per_h("daemon"),
            "ecu_rss_growth_mib_per_h": self.growth_mib_per_h("ecu"),
            "e2e_ms_first_minute": _lat(first), "e2e_ms_last_minute": _lat(last),
            "cycles": self.daemon.get("cycles"),
            "missed_deadlines": self.daemon.get("missed_deadlines"),
            "input_faults": self.daemon.get("input_faults"),
            "decode_errors": self.daemon.get("receiver_rejects"),
            "bus": self.daemon.get("bus"),
            "ecu_missed_deadlines": self.ecu.get("missed_deadlines"),
            "ecu_input_faults": self.ecu.get("input_faults"),
            "ecu_mode_cycles": self.ecu.get("mode_cycles"),
            "api_polls": self.api_polls, "api_errors": self.api_errors,
            "health_not_ready": self.health_not_ready,
            "plant_late_cycles": self.plant_late_cycles, "plant_cycles": self.plant_cycles,
        }

    def as_dict(self) -> dict[str, Any]:
        return {"config": self.config, "summary": self.summary(),
                "samples": [dataclasses.asdict(x) for x in self.samples],
                "daemon": self.daemon, "ecu": self.ecu}


def _lat(sample: Sample | None) -> dict[str, float | None] | None:
    if sample is None:
        return None
    return {"p50": sample.e2e_p50_ms, "p99": sample.e2e_p99_ms, "max": sample.e2e_max_ms}


def rss_mib(pid: int) -> float:
    """Resident memory of a process, from /proc (Linux)."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def _get(url: str, timeout_s: float = 2.0) -> tuple[int, dict[str, Any] | None]:
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as resp:
            return resp.status, json.loads(resp.read())
    except urllib.error.HTTPError as exc:
        return exc.code, None
    except (OSError, ValueError):
        return -1, None


def _ms(summary: dict[str, Any], key: str) -> float | None:
    value = summary.get(key)
    return None if value is None else 1e3 * float(value)


def run_soak(config: SoakConfig, *, status: Callable[[str], None] | None = None,
             stop: threading.Event | None = None) -> SoakReport:
    from hil.harness.demo import DemoConfig, demo_case
    from hil.harness.loop.closed_loop import run_realtime
    from hil.harness.processes import Node, free_port, multicast_group, write_ecu_config

    stop = stop or threading.Event()
    out = config.out_dir
    out.mkdir(parents=True, exist_ok=True)
    demo = DemoConfig(duration_s=config.duration_s, speed_kmh=config.speed_kmh,
                      total_mass_kg=config.total_mass_kg, out_dir=out, compare=False)
    case = demo_case(demo)
    channel = multicast_group()
    bus = ["--interface", "udp_multicast", "--iface", channel]
    port = free_port("127.0.0.1")
    base = f"http://127.0.0.1:{port}"
    ecu_toml = write_ecu_config(case.scenario, out / "ecu.toml")
    for name in ("daemon.json", "ecu.json"):
        (out / name).unlink(missing_ok=True)
    env = dict(os.environ)
    daemon = Node("run", ["run", *bus, "--api-port", str(port), "--status-every", "60",
                          "--json", str(out / "daemon.json")], out / "daemon.log", env)
    ecu = Node("ecu", ["ecu", *bus, "--config", str(ecu_toml), "--mode", "preview",
                       "--json", str(out / "ecu.json")], out / "ecu.log", env)
    report = SoakReport(dataclasses.asdict(config) | {"out_dir": str(out)}, 0.0, 0.0)
    polling = threading.Event()
    t_plant = [0.0]

    def poll() -> None:
        next_sample = time.monotonic()
        while not polling.wait(config.poll_every_s):
            code, _ = _get(f"{base}/health")
            report.api_polls += 1
            if code == 503:  # readiness: not ready (warming up, stale input), no error
                report.health_not_ready += 1
            elif code != 200:
                report.api_errors[f"/health {code}"] = report.api_errors.get(
                    f"/health {code}", 0) + 1
            code, st = _get(f"{base}/stats?histograms=false")
            report.api_polls += 1
            if code != 200 or st is None:
                report.api_errors[f"/stats {code}"] = report.api_errors.get(
                    f"/stats {code}", 0) + 1
                continue
            if time.monotonic() < next_sample or not t_plant[0]:
                continue
            next_sample += config.sample_every_s
            e2e = st["latency_last_minute"]["end_to_end"]
            sample = Sample(
                time.monotonic() - t_plant[0], rss_mib(daemon.proc.pid), rss_mib(ecu.proc.pid),
                st["cycles"], st["missed_cycles"], _ms(e2e, "p50_s"), _ms(e2e, "p99_s"),
                _ms(e2e, "max_s"), sum(st["input_faults"].values()),
                sum(st["decode_errors"].values()), sum(st["bus"]["errors"].values()))
            report.samples.append(sample)
            if status is not None:
                status(f"soak t={sample.t_s:7.0f}s daemon {sample.daemon_rss_mib:.0f} MiB, "
                       f"ECU {sample.ecu_rss_mib:.0f} MiB, e2e p99 {sample.e2e_p99_ms or 0:.1f}"
                       f" ms, missed {sample.missed} of {sample.cycles}")

    poller = threading.Thread(target=poll, name="soak-poll", daemon=True)
    t0 = time.perf_counter()
    try:
        daemon.wait_for(r"API and dashboard on (http://\S+/)", 120)
        daemon.wait_for(f"hil run: {CYCLING_MESSAGE}", 120)
        ecu.wait_for(f"hil ecu: {CYCLING_MESSAGE}", 120)
        poller.start()

        def on_start(_nodes: dict[str, Any]) -> None:
            t_plant[0] = time.monotonic()

        result = run_realtime(case, nodes=("plant",), interface="udp_multicast",
                              channel=channel, stop=stop, on_start=on_start)
    finally:
        polling.set()
        if poller.is_alive():
            poller.join(timeout=10)
        for node in (daemon, ecu):
            node.stop()
    report.wall_s = time.perf_counter() - t0
    report.track_s = result.record.duration_s
    report.plant_cycles, report.plant_late_cycles = result.plant_cycles, result.plant_late_cycles
    for name, attr in (("daemon.json", "daemon"), ("ecu.json", "ecu")):
        path = out / name
        setattr(report, attr, json.loads(path.read_text()) if path.is_file() else {})
    (out / "soak.json").write_text(json.dumps(json_safe(report.as_dict()), indent=1) + "\n",
                                   encoding="utf-8")
    return report


def format_report(r: SoakReport) -> str:
    s = r.summary()

    def pair(v: list[float] | None) -> str:
        return "-" if not v else f"{v[0]:.0f} -> {v[1]:.0f} MiB"

    def rate(v: float | None) -> str:
        return "-" if v is None else f"{v:+.1f} MiB/h"

    def lat(v: dict[str, float | None] | None) -> str:
        if not v or v["p50"] is None:
            return "-"
        return f"p50 {v['p50']:.2f} / p99 {v['p99']:.2f} / max {v['max']:.1f} ms"

    return "\n".join([
        f"soak: {s['track_s']:.0f} s of track in {s['wall_s']:.0f} s wall",
        f"daemon RSS {pair(s['daemon_rss_mib'])} ({rate(s['daemon_rss_growth_mib_per_h'])}), "
        f"ECU RSS {pair(s['ecu_rss_mib'])} ({rate(s['ecu_rss_growth_mib_per_h'])})",
        f"end to end, first minute: {lat(s['e2e_ms_first_minute'])}; last minute: "
        f"{lat(s['e2e_ms_last_minute'])}",
        f"daemon: {s['cycles']} cycles, {s['missed_deadlines']} missed; input faults "
        f"{s['input_faults']}; decode errors {s['decode_errors']}; bus {s['bus']}",
        f"ECU: missed {s['ecu_missed_deadlines']}, input faults {s['ecu_input_faults']}, "
        f"cycles by mode {s['ecu_mode_cycles']}",
        f"API: {s['api_polls']} polls, errors {s['api_errors'] or 'none'}, /health not ready "
        f"{s['health_not_ready']} times",
        f"plant: {s['plant_late_cycles']} of {s['plant_cycles']} cycles late",
    ])
