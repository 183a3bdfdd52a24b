"""The daemon's HTTP API and dashboard (FastAPI). It runs in the daemon's process on its own
thread (:mod:`service.api.server`) and never touches the cycle: reads copy, and a model
upload is validated here and handed to the cycle as one reference (:mod:`service.model_swap`).

Mutating endpoints need ``Authorization: Bearer <token>``; with no token configured they are
refused (403), with a missing or wrong one 401 (compared in constant time). The token never
appears in a log line or a response. An upload over the limit is refused (413) before its
body is read (:class:`UploadLimit`).
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import Depends, FastAPI, File, Header, HTTPException, UploadFile
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse

from hil.bearer import bearer_ok
from hil.jsonsafe import json_safe
from service.api import views
from service.api.metrics import CONTENT_TYPE, metrics_text
from service.model_swap import ModelRejected

if TYPE_CHECKING:
    from service.daemon import Daemon

log = logging.getLogger("hil.run")
STATIC = Path(str(resources.files("service.api") / "static"))
#: A model upload's two parts, and what a bad one gets (POST /model, POST /model/shadow).
CardUpload = Annotated[UploadFile, File(description="model.json")]
OnnxUpload = Annotated[UploadFile, File(description="model.onnx")]
UPLOAD_ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"description": "the model failed validation"},
    413: {"description": "over the upload limit"}}
#: The routes that take an upload, and the room a request body gets beside the upload limit
#: (the multipart boundaries and part headers).
UPLOAD_PATHS = frozenset({"/model", "/model/shadow"})
MULTIPART_SLACK_BYTES = 64 * 1024


class UploadLimit:
    """ASGI middleware: an upload whose body is over the limit (plus the multipart framing)
    is a 413 before the body is read — at once by its Content-Length, and without one
    (chunked) as soon as the bytes received pass it — so none of it is buffered or spooled
    to disk. The endpoint still checks the files' own sizes against the limit."""

    def __init__(self, app: Any, limit_bytes: Callable[[], int], token: str | None) -> None:
        self.app, self.limit_bytes, self.token = app, limit_bytes, token

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["method"] != "POST" or \
                scope["path"] not in UPLOAD_PATHS:
            await self.app(scope, receive, send)
            return
        # The token first, so a client without it cannot make the server read (and spool
        # to disk) an upload before its 401.
        refused = token_refusal(self.token, dict(scope["headers"]).get(b"authorization"))
        if refused is not None:
            await JSONResponse({"detail": refused.detail}, status_code=refused.status_code,
                               headers=refused.headers)(scope, receive, send)
            return
        limit = self.limit_bytes()
        allowed = limit + MULTIPART_SLACK_BYTES
        detail = f"upload over the limit of {limit} bytes"
        length = dict(scope["headers"]).get(b"content-length", b"")
        if length.isdigit() and int(length) > allowed:
            await JSONResponse({"detail": detail}, status_code=413)(scope, receive, send)
            return
        received = 0

        async def bounded() -> Any:
            nonlocal received
            message = await receive()
            received += len(message.get("body", b""))
            if received > allowed:  # the form parser passes this on as the response
                raise HTTPException(413, detail)
            return message

        await self.app(scope, bounded, send)


def token_refusal(token: str | None, authorization: str | bytes | None
                  ) -> HTTPException | None:
    """Why a mutating request is refused (403: no token configured; 401: a missing or wrong
    one), or None when its bearer token is right."""
    if not token:
        return HTTPException(403, "model changes are disabled: no API token is configured "
                             "(api_token in the daemon config, or HIL_API_TOKEN)")
    if isinstance(authorization, bytes):
        authorization = authorization.decode("latin-1")
    if not bearer_ok(authorization, token):
        return HTTPException(401, "missing or wrong bearer token",
                             headers={"WWW-Authenticate": "Bearer"})
    return None


def create_app(daemon: Daemon, *, token: str | None, stream_hz: float = 20.0) -> FastAPI:
    app = FastAPI(
        title="PI-GCNN HIL daemon",
        summary="Health, latency statistics, Prometheus metrics, safe model swapping and a "
        "live stream of the predictor running on the CAN bus.",
        version="1",
    )
    app.add_middleware(UploadLimit, limit_bytes=lambda: daemon.models.max_upload_bytes,
                       token=token)

    def require_token(authorization: Annotated[str | None, Header()] = None) -> None:
        refused = token_refusal(token, authorization)
        if refused is not None:
            raise refused

    @app.get("/health", summary="liveness and readiness, with the reason for each check",
             responses={503: {"description": "alive but not ready: the checks say why"}})
    def get_health() -> JSONResponse:
        ready, body = views.health(daemon)
        return JSONResponse(body, status_code=200 if ready else 503)

    @app.get("/stats", summary="cycles, missed cycles, per-stage latency (since start and "
             "the last minute), frames in/out, decode errors, bus load, input age")
    def get_stats(histograms: bool = True) -> dict[str, Any]:
        return json_safe(views.stats(daemon, histograms=histograms))

    @app.get("/metrics", summary="the same in Prometheus text format",
             response_class=Response)
    def get_metrics() -> Response:
        return Response(metrics_text(daemon), media_type=CONTENT_TYPE)

    @app.get("/model", summary="the active model's card, the previous one, and one "
             "waiting for the next cycle")
    def get_model() -> dict[str, Any]:
        slot = daemon.models
        shadow = daemon.shadow
        return json_safe({
            "active": slot.active.describe(),
            "previous": slot.previous.describe() if slot.previous else None,
            "pending": slot.pending.describe() if slot.pending else None,
            "shadow": None if shadow is None else {
                **shadow.describe(),
                "online_score": daemon.scorer.score(daemon.clock.now(), "shadow")},
            "swaps": slot.swaps, "rejected": slot.rejected})

    @app.post("/model", status_code=202, dependencies=[Depends(require_token)],
              summary="upload a model (its card model.json and the ONNX graph it names); "
              "validated here, swapped in at the next cycle boundary",
              responses=UPLOAD_ERRORS)
    async def post_model(card: CardUpload, onnx: OnnxUpload) -> dict[str, Any]:
        model = await _validated(card, onnx, daemon.models.install_upload)
        active = await _until_taken(model)
        return {"accepted": model.describe(), "active": active,
                "note": "validated and swapped in at a cycle start" if active else
                "validated; it becomes active at the start of the next cycle"}

    async def _until_taken(model) -> bool:  # type: ignore[no-untyped-def]
        """Wait (idle, up to 1 s) until the cycle has taken ``model``: the API thread then
        does nothing while the swap cycle runs, and the answer can say it is active."""
        for _ in range(200):
            if daemon.models.pending is not model:
                active = daemon.models.active is model
                if active:  # logged here, not on the cycle's thread
                    log.info("model %s (%s, ModelVersion 0x%02X) active", model.sha256[:12],
                             model.source, model.version)
                return active
            await asyncio.sleep(0.005)
        return False

    async def _validated(card: UploadFile, onnx: UploadFile, check, **kw):  # type: ignore[no-untyped-def]
        """Read an upload (413 over the limit) and run ``check`` (the slot's validation) on
        a worker thread; a rejection is a 400 with its reason."""
        limit = daemon.models.max_upload_bytes
        card_bytes = await card.read(limit + 1)
        onnx_bytes = await onnx.read(limit + 1)
        if len(card_bytes) + len(onnx_bytes) > limit:
            raise HTTPException(413, f"upload over the limit of {limit} bytes")
        try:
            return await asyncio.to_thread(check, card_bytes, onnx_bytes,
                                           threads=daemon.config.threads, **kw)
        except ModelRejected as exc:
            raise HTTPException(400, f"model rejected: {exc}") from None

    @app.post("/model/shadow", status_code=202, dependencies=[Depends(require_token)],
              summary="upload a candidate to run beside the active model (off the cycle's "
              "critical path), scored and timed side by side",
              responses=UPLOAD_ERRORS)
    async def post_shadow(card: CardUpload, onnx: OnnxUpload) -> dict[str, Any]:
        model = await _validated(card, onnx, daemon.models.prepare_upload, source="shadow")
        daemon.set_shadow(model)
        return {"shadow": model.describe(), "note": "runs beside the active model from the "
                "next cycle; POST /model/promote makes it active"}

    @app.delete("/model/shadow", status_code=202, dependencies=[Depends(require_token)],
                summary="stop the shadow model")
    def delete_shadow() -> dict[str, Any]:
        daemon.set_shadow(None)
        return {"shadow": None}

    @app.post("/model/promote", status_code=202, dependencies=[Depends(require_token)],
              summary="make the shadow model active at the next cycle boundary; refused "
              "when its p99 latency does not fit the budget",
              responses={409: {"description": "no shadow, too few runs, or too slow"}})
    def post_promote() -> dict[str, Any]:
        try:
            model = daemon.promote_shadow(daemon.config.shadow_max_p99_ms * 1e-3)
        except ModelRejected as exc:
            raise HTTPException(409, f"not promoted: {exc}") from None
        return {"promoted": model.describe()}

    @app.post("/model/rollback", status_code=202, dependencies=[Depends(require_token)],
              summary="back to the previous model, at the next cycle boundary",
              responses={409: {"description": "there is no previous model"}})
    async def post_rollback() -> dict[str, Any]:
        try:
            model = daemon.models.request_rollback()
        except ModelRejected as exc:
            raise HTTPException(409, str(exc)) from None
        return {"accepted": model.describe(), "active": await _until_taken(model)}

    @app.get("/stream", summary="server-sent events: the latest cycle at the display rate",
             response_class=StreamingResponse)
    async def get_stream() -> StreamingResponse:
        period_s = 1.0 / stream_hz

        async def events():  # type: ignore[no-untyped-def]
            while True:  # a slow client only slows its own generator
                yield f"data: {json.dumps(json_safe(views.latest(daemon)))}\n\n"
                await asyncio.sleep(period_s)

        return StreamingResponse(events(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store"})

    @app.get("/latest", summary="the latest cycle once (what /stream sends)")
    def get_latest() -> dict[str, Any]:
        return json_safe(views.latest(daemon))

    @app.get("/", include_in_schema=False)
    def dashboard() -> FileResponse:
        return FileResponse(STATIC / "index.html")

    @app.get("/static/{name}", include_in_schema=False)
    def static(name: str) -> FileResponse:
        try:
            path = (STATIC / name).resolve()
            found = path.parent == STATIC.resolve() and path.is_file()
        except (OSError, ValueError):  # a NUL byte, a name too long: no such file either
            found = False
        if not found:
            raise HTTPException(404, "no such file")
        return FileResponse(path)

    return app
