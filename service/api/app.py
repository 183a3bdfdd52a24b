"""The daemon's HTTP API and dashboard (FastAPI). It runs in the daemon's process on its own
thread (:mod:`service.api.server`) and never touches the cycle: reads copy, and a model
upload is validated here and handed to the cycle as one reference (:mod:`service.model_swap`).

The routes are in :mod:`service.api.routes` (one module per resource), their dependencies in
:mod:`service.api.deps`, their answers' schemas in :mod:`service.api.schemas`. Mutating
endpoints need ``Authorization: Bearer <token>``; with no token configured they are refused
(403), with a missing or wrong one 401 (compared in constant time). The token never appears
in a log line or a response. An upload over the limit is refused (413) before its body is
read (:class:`~service.api.middleware.UploadLimit`).
"""

from __future__ import annotations

from fastapi import FastAPI

from service.api.deps import ApiContext
from service.api.middleware import UploadLimit
from service.api.routes import ROUTES, TAGS
from service.api.routes.dashboard import STATIC
from service.daemon import Daemon


def create_app(daemon: Daemon, *, token: str | None, stream_hz: float = 20.0) -> FastAPI:
    app = FastAPI(
        title="PI-GCNN HIL daemon",
        summary="Health, latency statistics, Prometheus metrics, safe model swapping and a "
        "live stream of the predictor running on the CAN bus.",
        version="1",
        openapi_tags=TAGS,
        routes=ROUTES,  # every resource's router, flat (service.api.routes says why)
    )
    app.state.context = ApiContext(daemon, token, stream_hz, STATIC)
    app.add_middleware(UploadLimit, limit_bytes=lambda: daemon.models.max_upload_bytes,
                       token=token)
    return app
