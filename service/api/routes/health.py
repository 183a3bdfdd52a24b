"""``GET /health``: liveness and readiness."""

from __future__ import annotations

from typing import Any

from fastapi import Response

from service.api import views
from service.api.deps import DaemonDep
from service.api.routes.base import resource_router
from service.api.schemas import Health

router = resource_router("health")


@router.get("/health", response_model=Health,
            summary="liveness and readiness, with the reason for each check",
            response_description="ready: every check passes",
            responses={503: {"model": Health,
                             "description": "alive but not ready: the checks say why"}})
def get_health(daemon: DaemonDep, response: Response) -> dict[str, Any]:
    ready, body = views.health(daemon)
    response.status_code = 200 if ready else 503
    return body
