"""The daemon's state as one JSON-ready dict: for ``hil run --json``, ``hil bench`` and the
monitoring API."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

from hil.jsonsafe import json_safe

if TYPE_CHECKING:
    from service.daemon import Daemon


def summary_dict(daemon: Daemon) -> dict[str, Any]:
    c = daemon.predictor.counters
    keeper = daemon.keeper
    health = daemon.bus_health
    return json_safe({
        # The token never leaves the process (it may come from the config file).
        "config": dataclasses.asdict(daemon.config) | {
            "api_token": "(set)" if daemon.config.api_token else None},
        "model": {"card": str(daemon.runner.card_path), "backend": daemon.runner.backend,
                  "threads": daemon.runner.threads,
                  "version": daemon.encoder.model_version},
        "cycles": c.cycles,
        "missed_deadlines": keeper.missed_total if keeper else 0,
        "valid_cycles": c.valid_cycles,
        "cycles_from_first_valid": c.cycles_from_first_valid,
        "predictions": c.predictions,
        "imu_samples": c.samples,
        "imu_samples_interpolated": c.samples_filled,
        "window_restarts": c.window_restarts,
        "phase_shifts": daemon.phase_shifts,
        "frames_stored": dict(daemon.store.stored),
        "frames_sent": dict(daemon.frames_sent),
        "input_faults": dict(c.faults),
        "other_rejects": dict(c.ignored),
        "receiver_rejects": {k.value: v for k, v in daemon.receiver.rejects.items()},
        "cycles_with_reason": dict(c.reasons),
        "bus": {"up": health.up, "outages": health.outages, "reopens": health.reopens,
                "errors": dict(health.errors), "last_error": health.last_error},
        "latency_s": daemon.latency.as_dict(),
        "active_model": daemon.models.active.describe(),
        "model_swaps": daemon.models.swaps,
        "models_rejected": daemon.models.rejected,
        "online_score": daemon.scorer.score(daemon.clock.now()),
        "garbage_collection": daemon.collector.summary(),
    })
