"""``GET /metrics``: the same figures for Prometheus."""

from __future__ import annotations

from fastapi import Response

from service.api.deps import DaemonDep
from service.api.metrics import CONTENT_TYPE, metrics_text
from service.api.routes.base import resource_router

router = resource_router("metrics")


class PrometheusText(Response):
    media_type = CONTENT_TYPE


@router.get("/metrics", response_class=PrometheusText,
            summary="the same in Prometheus text format",
            response_description="Prometheus' text exposition format 0.0.4")
def get_metrics(daemon: DaemonDep) -> PrometheusText:
    return PrometheusText(metrics_text(daemon))
