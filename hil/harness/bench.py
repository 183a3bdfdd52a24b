"""Benchmarks of the daemon (``hil bench``): numbers to report, not tests.

* ``cwt``: the incremental CWT per 10 ms cycle (5 new samples, then the window's maps)
  against ``pywt.cwt(method="fft")`` of the same window, and their largest difference.
* ``daemon``: the daemon in real time on a ``virtual`` bus that carries the DBC's nominal
  traffic (a simulated drive's IMU and wheel-speed frames, and the damper ECU's DamperCmd
  and DamperStatus), with the process pinned to one CPU core: traffic generator and
  daemon share it, which is the harder case. Per-stage latency, missed deadlines.
* ``ingest``: the same with extra DamperCmd frames up to ``ingest_fps`` (about 4,000
  frames/s, the classic-CAN maximum at 500 kbit/s) and the kernel filters off, so every
  frame goes through the daemon's full decode path; frames sent vs. received.
"""

from __future__ import annotations

import dataclasses
import os
import resource
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil.canbus import make_bus
from hil.canbus.bus_facts import (
    CURRENT_SIGNALS,
    DAMPER_CMD_MESSAGE,
    DAMPER_MODE_SIGNAL,
    DAMPER_STATUS_MESSAGE,
    MODE_TRANSITIONS_SIGNAL,
    DamperMode,
    FaultBit,
)
from hil.canbus.codec import Codec, Packer
from hil.canbus.contract import load_contract
from hil.canbus.drive_frames import sensor_frames
from hil.clock import MonotonicClock
from hil.errors import HilError
from hil.trace.player import play
from service.config import DaemonConfig
from service.daemon import Daemon, open_runner
from service.latency import stage_table
from service.report import summary_dict

CHUNK_S = 60.0  # the drive that is looped; 60 s keeps every alive counter continuous
TAIL_S = 0.2


def pin_to_cpu(cpu: int | None) -> list[int]:
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    return sorted(os.sched_getaffinity(0))


def bench_jitter(duration_s: float, cpu: int | None = 0) -> dict[str, Any]:
    """The platform's own scheduling jitter: a 1 ms sleep loop, nothing else. A stall it
    shows also delays the daemon; it is the floor under the missed-deadline figure."""
    cpus = pin_to_cpu(cpu)
    gaps = []
    end = time.perf_counter() + duration_s
    last = time.perf_counter()
    while last < end:
        time.sleep(0.001)
        now = time.perf_counter()
        gaps.append(now - last)
        last = now
    g = np.array(gaps)
    return {"bench": "jitter", "cpus": cpus, "duration_s": duration_s, "sleeps": len(g),
            "p50_s": float(np.median(g)), "p99_s": float(np.percentile(g, 99)),
            "p999_s": float(np.percentile(g, 99.9)), "max_s": float(g.max()),
            "over_5ms": int((g > 0.005).sum()), "over_8ms": int((g > 0.008).sum())}


def bench_ecu(duration_s: float, cpu: int | None = 0) -> dict[str, Any]:
    """The damper ECU's cycle compute (take the inputs, step the controller) in a lockstep
    closed loop: Track B, skyhook, ``duration_s`` of track (at most the track's length)."""
    from hil.harness.loop.closed_loop import LoopCase, run_case
    from hil.sim.mr_damper import MRDamperParams
    from hil.sim.scenario import load_scenario

    if duration_s < 2.0:
        raise HilError(f"ecu: --duration {duration_s:g}s is too short (the ride "
                       "metrics of the loop skip its first second; give 2s or more)")
    cpus = pin_to_cpu(cpu)
    scenario = load_scenario("track_b")
    scenario = scenario.with_overrides(duration_s=min(duration_s, scenario.run_duration_s()))
    result = run_case(LoopCase(scenario, "skyhook", MRDamperParams()))
    return {"scenario": scenario.name, "track_s": scenario.run_duration_s(), "cpus": cpus,
            "cycles": result.ecu["cycles"], "step": result.ecu["step"],
            "loop_wall_s": result.wall_s}


def bench_loop(duration_s: float, interface: str = "udp_multicast",
               channel: str | None = None) -> dict[str, Any]:
    """The whole loop in real time as ``hil demo`` runs it (the plant here, ``hil run`` and
    ``hil ecu`` as processes; no API, no comparison runs, no phase lead), ``duration_s`` of
    track: the CPU cores each node used over the real-time part and their total, beside the
    share of valid cycles and of late plant cycles."""
    import tempfile

    from hil.harness.demo import DemoConfig, run_demo

    with tempfile.TemporaryDirectory(prefix="hil-bench-loop-") as out:
        config = DemoConfig(duration_s=duration_s, interface=interface, channel=channel,
                            api_port=None, compare=False, lead=False, out_dir=Path(out))
        r = run_demo(config)
    from hil.sim.kernel import describe

    d = r.daemon
    cycles = d.get("cycles", 0)
    return {"track_s": r.track_s, "wall_s": r.wall_s, "interface": interface,
            "plant_kernel": describe(),
            "cpu_cores": r.cpu_cores, "daemon_cycles": cycles,
            "valid_fraction": d.get("valid_cycles", 0) / cycles if cycles else 0.0,
            "valid_after_warmup_fraction": (d.get("valid_cycles", 0) / after
                                            if (after := d.get("cycles_from_first_valid"))
                                            else 0.0),
            "missed_deadlines": d.get("missed_deadlines", 0), "plant_cycles": r.plant_cycles,
            "plant_late_fraction": r.plant_late_cycles / max(r.plant_cycles, 1),
            "ecu_mode_cycles": r.ecu.get("mode_cycles", {})}


def format_loop(r: dict[str, Any]) -> str:
    cores = ", ".join(f"{name} {v:.2f}" for name, v in r["cpu_cores"].items())
    return (f"loop in real time ({r['track_s']:g} s of track on {r['interface']}, "
            f"{r['wall_s']:.1f} s wall): CPU cores {cores}; daemon {r['daemon_cycles']} cycles, "
            f"{100 * r['valid_fraction']:.1f} % valid "
            f"({100 * r.get('valid_after_warmup_fraction', 0.0):.1f} % after the warm-up), "
            f"{r['missed_deadlines']} missed; plant "
            f"{100 * r['plant_late_fraction']:.1f} % of {r['plant_cycles']} cycles late; "
            f"{r.get('plant_kernel', 'plant kernel: ?')}")


def format_ecu(r: dict[str, Any]) -> str:
    st = r["step"]
    return (f"ECU step (inputs + controller, skyhook) over {r['cycles']} cycles of "
            f"{r['track_s']:g} s of {r['scenario']}: p50 {st['p50_ms']:.3f} ms, p90 "
            f"{st['p90_ms']:.3f} ms, p99 {st['p99_ms']:.3f} ms, max {st['max_ms']:.3f} ms "
            f"(lockstep loop {r['loop_wall_s']:.1f} s wall)")


def format_jitter(r: dict[str, Any]) -> str:
    return (f"jitter: {r['duration_s']:g} s of 1 ms sleeps on CPU(s) {r['cpus']}: p50 "
            f"{r['p50_s'] * 1e3:.3f} ms, p99 {r['p99_s'] * 1e3:.3f}, p99.9 "
            f"{r['p999_s'] * 1e3:.3f}, max {r['max_s'] * 1e3:.3f}; {r['over_5ms']} sleeps "
            f"over 5 ms, {r['over_8ms']} over 8 ms")


def bench_inference(calls: int = 300, backend: str = "onnxruntime",
                    card: str | None = None) -> dict[str, Any]:
    """A model on one map (``card``; default the bundled one): called back to back (hot),
    and once per 10 ms cycle with the core idle in between (as the daemon calls it)."""
    from hil.model.bundled import default_model_card
    from hil.model.runner import ModelRunner

    runner = ModelRunner(card or default_model_card(), backend=backend)
    f = runner.features
    rng = np.random.default_rng(0)
    x = rng.normal(size=(1, 3, f.n_scales, f.n_columns)).astype(np.float32)
    speed = np.array([15.0], np.float32)
    energy = np.ones((1, runner.energy_width), np.float32)

    def timed(idle_s: float) -> list[float]:
        out = []
        for _ in range(calls):
            if idle_s:
                time.sleep(idle_s)
            t0 = time.perf_counter()
            runner.predict_with_gate(x, speed, energy)
            out.append(time.perf_counter() - t0)
        return out

    timed(0.0)  # warm up
    hot, idle = np.array(timed(0.0)), np.array(timed(0.0095))
    return {"bench": "inference", "backend": backend, "calls": calls,
            "card": str(runner.card_path),
            "hot_p50_s": float(np.median(hot)), "hot_p99_s": float(np.percentile(hot, 99)),
            "idle_p50_s": float(np.median(idle)),
            "idle_p99_s": float(np.percentile(idle, 99))}


def format_inference(r: dict[str, Any]) -> str:
    return (f"inference ({r['backend']}, 1 map): back to back p50 {r['hot_p50_s'] * 1e3:.3f} ms"
            f" p99 {r['hot_p99_s'] * 1e3:.3f} | once per 10 ms, idle between: p50 "
            f"{r['idle_p50_s'] * 1e3:.3f} ms p99 {r['idle_p99_s'] * 1e3:.3f}")


def bench_cwt(cycles: int = 500, methods: tuple[str, ...] = ("fft",)) -> dict[str, Any]:
    """The incremental CWT per cycle against PyWavelets' CWT of the same window with each of
    ``methods`` ("fft", "conv"), and its largest difference from the offline map."""
    import pywt

    from hil.model.bundled import default_model_card
    from hil.model.card import read_card
    from hil.model.features import FeatureConfig, input_modes, power_map
    from hil.model.incremental import IncrementalFeatures

    cfg = FeatureConfig.from_dict(read_card(default_model_card())["features"])
    # PyWavelets transforms the map's own window; the level path's band sums reach further
    # back and are part of the incremental cost per cycle.
    window_n = dataclasses.replace(cfg, level_inputs=False).history_samples
    rng = np.random.default_rng(0)
    n = cfg.history_samples + 5 * cycles
    accel = rng.normal(0.0, 1.0, (n, 3)) + [0.0, 0.0, 9.81]
    rate = rng.normal(0.0, 0.05, (n, 3))
    inc = IncrementalFeatures(cfg)
    inc.push(accel[:cfg.history_samples], rate[:cfg.history_samples])
    t0 = time.perf_counter()
    for k in range(cycles):
        i = cfg.history_samples + 5 * k
        inc.push(accel[i:i + 5], rate[i:i + 5])
        inc.maps(15.0)
    incremental_s = (time.perf_counter() - t0) / cycles
    # The reference: PyWavelets' CWT of the whole window (3 channels, 60 scales).
    window = input_modes(accel[-window_n:], rate[-window_n:], cfg)
    scales = cfg.cwt.scales()
    pywt_s: dict[str, float] = {}
    for method in methods:
        reps = max(20, cycles // 10) if method == "fft" else 10  # conv is ~5x slower
        t0 = time.perf_counter()
        for _ in range(reps):
            pywt.cwt(window, scales, cfg.cwt.wavelet, sampling_period=1 / cfg.sample_rate_hz,
                     method=method, axis=-1)
        pywt_s[method] = (time.perf_counter() - t0) / reps
    offline = power_map(input_modes(accel, rate, cfg), cfg)
    cols = np.arange(n - 1 - (cfg.n_columns - 1) * cfg.column_step, n, cfg.column_step)
    online = inc.power_window()
    ref = offline[:, :, cols].astype(np.float64)
    rel = float(np.max(np.abs(online - ref)) / np.max(np.abs(ref)))
    return {"incremental_per_cycle_s": incremental_s,
            **{f"pywt_cwt_{m}_per_window_s": s for m, s in pywt_s.items()},
            "speed_up": pywt_s[methods[0]] / incremental_s, "max_rel_diff_vs_offline": rel,
            "window_samples": window_n, "history_samples": cfg.history_samples,
            "scales": cfg.n_scales, "channels": 3}


def _traffic(codec: Codec, ingest_fps: float | None) -> list[can.Message]:
    """One chunk of nominal traffic (plus filler DamperCmd frames), time-sorted."""
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    drive = simulate(load_scenario("track_a").with_overrides(
        speed_kmh=60.0, total_mass_kg=5500.0, duration_s=CHUNK_S))
    frames = list(sensor_frames(drive, codec))
    packer = Packer(codec)
    contract = codec.contract
    cmd = dict.fromkeys(CURRENT_SIGNALS, 1.0)
    status = {DAMPER_MODE_SIGNAL: float(DamperMode.PREVIEW), MODE_TRANSITIONS_SIGNAL: 1.0,
              **{bit.value: 0.0 for bit in FaultBit}}
    cmd_period = contract.message(DAMPER_CMD_MESSAGE).cycle_time_s
    if ingest_fps:
        nominal = len(frames) / CHUNK_S + 1 / contract.message(DAMPER_STATUS_MESSAGE).cycle_time_s
        cmd_period = 1.0 / max(ingest_fps - nominal, 1.0 / cmd_period)
    n_cmd = round(CHUNK_S / cmd_period / 16) * 16  # whole counter cycles
    for k in range(n_cmd):
        frames.append(packer.pack(DAMPER_CMD_MESSAGE, cmd,
                                  timestamp=k * CHUNK_S / n_cmd).message)
    period = contract.message(DAMPER_STATUS_MESSAGE).cycle_time_s
    for k in range(int(CHUNK_S / period)):
        frames.append(packer.pack(DAMPER_STATUS_MESSAGE, status, timestamp=k * period).message)
    frames.sort(key=lambda m: m.timestamp)
    return frames


def _looped(chunk: list[can.Message], duration_s: float) -> Iterator[can.Message]:
    loop = 0
    while True:
        for msg in chunk:
            t_s = msg.timestamp + loop * CHUNK_S
            if t_s >= duration_s:
                return
            yield can.Message(timestamp=t_s, arbitration_id=msg.arbitration_id,
                              is_extended_id=False, data=msg.data)
        loop += 1


class _Counted:
    """Frames on their way to the bus, counting those the daemon's filters pass."""

    def __init__(self, frames: Iterator[can.Message], ids: set[int] | None) -> None:
        self.frames, self.ids, self.passing = frames, ids, 0

    def __iter__(self) -> Iterator[can.Message]:
        for msg in self.frames:
            self.passing += self.ids is None or msg.arbitration_id in self.ids
            yield msg


def daemon_ids(config: DaemonConfig, contract) -> set[int] | None:
    from service.daemon import read_messages

    reads = read_messages(config)
    return None if reads is None else {contract.message(n).frame_id for n in reads}


def bench_daemon(duration_s: float, *, ingest_fps: float | None = None, cpu: int | None = 0,
                 backend: str = "onnxruntime", swap_every_s: float | None = None,
                 api_nice: int = 10) -> dict[str, Any]:
    cpus = pin_to_cpu(cpu)
    contract = load_contract()
    codec = Codec(contract)
    chunk = _traffic(codec, ingest_fps)
    channel = f"bench-{os.getpid()}"
    config = DaemonConfig(interface="virtual", channel=channel, duration_s=duration_s,
                          status_every_s=0, kernel_filters=ingest_fps is None,
                          backend=backend, api_nice=api_nice)
    daemon = Daemon(config, open_runner(config), history=1)
    # The API is up before the daemon starts, so the traffic is not delayed behind it.
    swapper = _Swapper(daemon, swap_every_s) if swap_every_s else None
    worker = threading.Thread(target=daemon.run, name="daemon")
    worker.start()
    daemon.started.wait(60)
    sensors = make_bus("virtual", channel, send_only=True)
    stop = threading.Event()
    t0 = time.monotonic()
    # The traffic ends a little before the daemon does, so that a frame not received is
    # one lost, not one still in flight when the daemon stopped.
    counted = _Counted(_looped(chunk, duration_s - TAIL_S), daemon_ids(config, contract))
    sent = play(sensors, counted, MonotonicClock(), stop)
    send_s = time.monotonic() - t0
    if swapper is not None:
        swapper.stop()
    worker.join()
    sensors.shutdown()
    received = daemon.listener.received
    summary = summary_dict(daemon)
    summary.update({
        "bench": "ingest" if ingest_fps else "daemon", "cpus": cpus,
        "duration_s": duration_s, "generator_frames": sent,
        "generator_fps": sent / send_s, "passing_filters": counted.passing,
        "daemon_received": received,
        # Frames that passed the filters but the daemon never handled (lost or still queued).
        "not_received": counted.passing - received,
        "daemon_own_frames_per_s": sum(daemon.frames_sent.values()) / duration_s,
        # The process's peak (the daemon with its traffic generator); KiB on Linux.
        "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
    })
    if swapper is not None:
        summary["bench"] = "swap"
        summary["swaps"] = swapper.report()
    return summary


class _Swapper:
    """``hil bench swap``: the API on a loopback port, a client that swaps the model every
    ``every_s`` (the bundled one uploaded again, then a rollback, ...) and polls like the
    dashboard (/latest at 20 Hz, /stats every 2 s)."""

    def __init__(self, daemon: Daemon, every_s: float) -> None:
        from hil.model.bundled import default_model_card
        from service.api.server import ApiServer

        self.daemon = daemon  # built without model_dir: uploads go to a temporary folder
        self.api = ApiServer(daemon, "127.0.0.1", 0, token="bench",
                             nice=daemon.config.api_nice)
        self.api.start()
        card = default_model_card()
        self.files = {"card": ("model.json", card.read_bytes()),
                      "onnx": ("model.onnx", (card.parent / "model.onnx").read_bytes())}
        self.every_s = every_s
        self.requests = 0
        self.failed: list[str] = []
        #: Per swap: seconds from the request to two cycles after the answer (upload,
        #: validation, swap cycle), and the deadlines missed meanwhile.
        self.windows: list[tuple[str, float, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-swapper", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import httpx

        base = f"http://127.0.0.1:{self.api.bound_port}"
        auth = {"Authorization": "Bearer bench"}
        next_swap = time.monotonic() + 2.0  # after the first window
        next_stats = time.monotonic()
        k = 0
        with httpx.Client(base_url=base, timeout=30) as client:
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= next_swap:
                    keeper = self.daemon.keeper
                    missed_before = keeper.missed_total if keeper else 0
                    resp = (client.post("/model", headers=auth, files=self.files) if k % 2 == 0
                            else client.post("/model/rollback", headers=auth))
                    if resp.status_code != 202:
                        self.failed.append(f"{resp.status_code}: {resp.text[:80]}")
                    self._stop.wait(2 * self.daemon.config.cycle_s)  # the swap cycle ends
                    self.windows.append(("upload" if k % 2 == 0 else "rollback",
                                         time.monotonic() - now, (keeper.missed_total if keeper
                                                                  else 0) - missed_before))
                    k += 1
                    next_swap += self.every_s
                if now >= next_stats:
                    client.get("/stats")
                    next_stats += 2.0
                client.get("/latest")
                self.requests += 1
                self._stop.wait(0.05)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(30)
        self.api.stop()

    def report(self) -> dict[str, Any]:
        log = self.daemon.swap_log
        cycle_s = np.array([r.cycle_s for r in log]) if log else np.zeros(0)
        period_s = self.daemon.config.cycle_s
        in_s = sum(w for _, w, _ in self.windows)
        in_missed = sum(m for _, _, m in self.windows)
        keeper = self.daemon.keeper
        all_missed = keeper.missed_total if keeper else 0
        all_cycles = keeper.cycles if keeper else 0
        in_cycles = in_s / period_s
        return {"swaps": len(log), "requests": self.requests, "failed": self.failed,
                # Deadlines missed while a swap was in flight, against the rest of the run:
                # the swap's own cost is the difference of the two rates.
                "in_swap_s": in_s, "in_swap_cycles": in_cycles, "in_swap_missed": in_missed,
                "in_swap_windows": [{"request": kind, "s": w, "missed": m}
                                    for kind, w, m in self.windows],
                "in_swap_miss_rate": in_missed / in_cycles if in_cycles else None,
                "outside_miss_rate": (all_missed - in_missed) / (all_cycles - in_cycles)
                if all_cycles > in_cycles else None,
                "swap_cycle_p50_s": float(np.median(cycle_s)) if log else None,
                "swap_cycle_max_s": float(cycle_s.max()) if log else None,
                "cycles": [{"lag_ms": r.start_lag_s * 1e3, "cycle_ms": r.cycle_s * 1e3,
                            "inference_ms": r.inference_s * 1e3,
                            "missed": r.missed} for r in log],
                "swap_cycles_with_a_miss": sum(r.missed > 0 for r in log)}


def format_swaps(sw: dict[str, Any]) -> str:
    rate = sw["in_swap_miss_rate"]
    return (f"swaps {sw['swaps']} ({len(sw['failed'])} refused), swap cycle p50 "
            f"{sw['swap_cycle_p50_s'] * 1e3:.3f} ms, max {sw['swap_cycle_max_s'] * 1e3:.3f} ms,"
            f" swap cycles with a missed deadline {sw['swap_cycles_with_a_miss']}, API "
            f"requests {sw['requests']}\nwhile a swap was in flight ({sw['in_swap_s']:.1f} s, "
            f"from the request to two cycles after the answer): {sw['in_swap_missed']} "
            "deadlines missed (" + ("n/a" if rate is None else f"{100 * rate:.2f} %")
            + f" of its cycles); the rest of the run {100 * (sw['outside_miss_rate'] or 0):.2f} %")


def format_daemon(result: dict[str, Any]) -> str:
    lat = result["latency_s"]
    lines = [f"{result['bench']}: {result['duration_s']:g} s on CPU(s) {result['cpus']}, "
             f"generator {result['generator_fps']:.0f} frames/s, daemon sends "
             f"{result['daemon_own_frames_per_s']:.0f} frames/s",
             f"cycles {result['cycles']}, missed deadlines {result['missed_deadlines']}, "
             f"valid {result['valid_cycles']}",
             f"frames sent {result['generator_frames']} ({result['passing_filters']} pass the "
             f"filters), received {result['daemon_received']}, not received "
             f"{result['not_received']}",
             stage_table(lat)]
    gc_ = result.get("garbage_collection")
    if gc_:
        lines.append("garbage collection in the cycles' slack: collections (gen 0/1/2) "
                     + "/".join(str(n) for n in gc_["collections"]) + ", longest pause (ms) "
                     + "/".join(f"{p * 1e3:.2f}" for p in gc_["max_pause_s"])
                     + f", postponed {gc_['postponed']}, forced {gc_['forced']}")
    return "\n".join(lines)


def format_cwt(result: dict[str, Any]) -> str:
    return (f"incremental CWT: {result['incremental_per_cycle_s'] * 1e3:.3f} ms per 10 ms cycle"
            f" | pywt.cwt(fft) of the {result['window_samples']}-sample window: "
            f"{result['pywt_cwt_fft_per_window_s'] * 1e3:.3f} ms | speed-up "
            f"{result['speed_up']:.0f}x | max relative difference vs the offline map "
            f"{result['max_rel_diff_vs_offline']:.1e}")
