"""``GET /stats``: the daemon's counters and latencies as JSON."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Query

from hil.jsonsafe import json_safe
from service.api import views
from service.api.deps import DaemonDep
from service.api.routes.base import resource_router
from service.api.schemas import Stats

router = resource_router("stats")


@router.get("/stats", response_model=Stats, response_model_exclude_unset=True,
            summary="cycles, missed cycles, per-stage latency (since start and the last "
            "minute), frames in/out, decode errors, bus load, input age")
def get_stats(daemon: DaemonDep, histograms: Annotated[bool, Query(
        description="each stage's non-empty histogram bins too")] = True) -> dict[str, Any]:
    return json_safe(views.stats(daemon, histograms=histograms))
