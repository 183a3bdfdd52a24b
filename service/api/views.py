"""What the API reports, read from a running daemon by another thread.

The cycle thread never waits for a reader: these functions copy what they need (counters,
histogram counts, the latest cycle) and tolerate a value changing under them; a counter
dictionary that grows a key mid-copy is copied again.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from hil.canbus.bus_facts import Reason
from hil.canbus.busload import worst_case_frame_bits
from service.latency import STAGES, StageLatencies

if TYPE_CHECKING:
    from service.daemon import Daemon

#: The cycle counts as on time when the last one ended within this many periods.
ON_TIME_PERIODS = 3.0


def copy_counts(counter: Mapping[str, int]) -> dict[str, int]:
    for _ in range(5):
        try:
            return {str(k): int(v) for k, v in list(counter.items())}
        except RuntimeError:  # changed size during the copy
            continue
    return {}


def health(daemon: Daemon) -> tuple[bool, dict[str, Any]]:
    """Liveness and readiness with a reason per check; ready only when every check is."""
    now_s = daemon.clock.now()
    period_s = daemon.config.cycle_s
    last = daemon.recent[-1] if daemon.recent else None
    last_cycle_s = daemon.last_cycle_s
    checks = {
        "bus_open": {"ok": daemon.bus_health.up,
                     "detail": "up" if daemon.bus_health.up
                     else f"down: {daemon.bus_health.last_error}"},
        "inputs_fresh": {"ok": bool(last is not None and not any(
            r in (Reason.STALE_INPUT, Reason.WARMING_UP) for r in last.reasons)),
            "detail": "no cycle yet" if last is None else (
                ", ".join(sorted(r.value for r in last.reasons)) or "fresh")},
        "model_loaded": {"ok": True, "detail": daemon.models.active.sha256[:12]},
        "cycle_on_time": {"ok": last_cycle_s is not None
                          and now_s - last_cycle_s <= ON_TIME_PERIODS * period_s,
                          "detail": "no cycle yet" if last_cycle_s is None
                          else f"last cycle {1e3 * (now_s - last_cycle_s):.1f} ms ago"},
    }
    ready = all(c["ok"] for c in checks.values())
    return ready, {"live": True, "ready": ready, "checks": checks,
                   "uptime_s": now_s - daemon.start_s if daemon.started.is_set() else 0.0,
                   "prediction_valid": bool(last.valid) if last else False}


def stage_summary(latencies: StageLatencies, histograms: bool) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in STAGES:
        hist = latencies.stages[name].snapshot()  # count and bins of one moment
        entry: dict[str, Any] = dict(hist.summary())  # NaN: made null at the JSON boundary
        if histograms:
            entry["histogram"] = [{"le_s": hi, "ge_s": lo, "count": c}
                                  for lo, hi, c in hist.nonzero_bins()]
        out[name] = entry
    return out


def bus_load_pct(daemon: Daemon, frames: Mapping[str, int], elapsed_s: float) -> float:
    """The received input frames' share of the bitrate (worst-case stuffing), averaged
    since start: the load the daemon sees (its kernel filters pass only its inputs)."""
    if elapsed_s <= 0:
        return 0.0
    bits = 0
    for name, n in frames.items():
        if name in daemon.contract.messages:
            bits += n * worst_case_frame_bits(daemon.contract.message(name).length_bytes)
    return 100.0 * bits / elapsed_s / daemon.contract.bitrate_bps


def stats(daemon: Daemon, histograms: bool = True) -> dict[str, Any]:
    c = daemon.predictor.counters
    keeper = daemon.keeper
    now_s = daemon.clock.now()
    elapsed_s = now_s - daemon.start_s if daemon.started.is_set() else 0.0
    stored = copy_counts(daemon.store.stored)
    newest = daemon.newest_frame_s
    return {
        "uptime_s": elapsed_s,
        "cycle_ms": daemon.config.cycle_ms,
        "cycles": c.cycles,
        "valid_cycles": c.valid_cycles,
        "missed_cycles": keeper.missed_total if keeper else 0,
        "latency_since_start": stage_summary(daemon.latency, histograms),
        "latency_last_minute": stage_summary(daemon.latency_recent.merged(now_s), histograms),
        "frames_in": stored,
        "frames_out": copy_counts(daemon.frames_sent),
        "decode_errors": copy_counts(daemon.receiver.rejects),
        "input_faults": copy_counts(c.faults),
        "cycles_with_reason": copy_counts(c.reasons),
        "bus_load_pct": bus_load_pct(daemon, stored, elapsed_s),
        "bus": {"up": daemon.bus_health.up, "outages": daemon.bus_health.outages,
                "reopens": daemon.bus_health.reopens,
                "errors": copy_counts(daemon.bus_health.errors)},
        "input_age_s": None if newest is None else now_s - newest,
        "online_score": daemon.scorer.score(now_s),
        "online_score_shadow": None if daemon.shadow is None
        else daemon.scorer.score(now_s, "shadow"),
        "shadow_latency": None if daemon.shadow is None
        else daemon.shadow.latency.summary(),
        "model_swaps": daemon.models.swaps,
        "models_rejected": daemon.models.rejected,
        # The process's garbage collection, run by the cycle in its slack (hil.slackgc).
        "garbage_collection": daemon.collector.summary(),
        "wall_time_unix_s": time.time(),
    }


def latest(daemon: Daemon) -> dict[str, Any]:
    """The newest cycle, for the live stream and the dashboard."""
    out = daemon.recent[-1] if daemon.recent else None
    keeper = daemon.keeper
    base = {"cycles": daemon.predictor.counters.cycles,
            "missed_cycles": keeper.missed_total if keeper else 0,
            "model": daemon.models.active.sha256[:12],
            "model_version": daemon.encoder.model_version}
    if out is None:
        return {**base, "t_s": None, "valid": False, "reasons": [], "energy_db": None,
                "gate": None, "speed_mps": None, "accel_mps2": None}
    e2e = daemon.latency.stages["end_to_end"]
    return {**base, "t_s": out.now_s - daemon.start_s, "valid": out.valid,
            "reasons": sorted(r.value for r in out.reasons),
            "energy_db": None if out.energy_db is None
            else [round(float(v), 2) for v in out.energy_db.reshape(-1)],
            "gate": out.gate, "speed_mps": out.speed_mps,
            "accel_mps2": None if (a := daemon.predictor.last_accel_mps2) is None
            else [round(float(v), 3) for v in a],
            "end_to_end_p99_ms": e2e.percentile(99) * 1e3 if e2e.count else None}
