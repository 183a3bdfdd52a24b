"""The routes' dependencies, as ``Annotated`` aliases: the daemon the app serves (and its
model slot), the API's settings, and the bearer-token check of the mutating endpoints.

Everything comes from one :class:`ApiContext` that :func:`service.api.app.create_app` puts
in ``app.state``; a route never closes over a daemon, so the routers are plain modules.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from hil.bearer import bearer_ok
from service.api.schemas import Problem
from service.daemon import Daemon
from service.model_swap import ModelSlot


@dataclass(frozen=True)
class ApiContext:
    """What the routes of one app work on."""

    daemon: Daemon
    token: str | None  # None or "": every mutating request is refused (403)
    stream_hz: float  # the rate of /stream to each client
    static_dir: Path  # the dashboard's files


def get_context(request: Request) -> ApiContext:
    return request.app.state.context


def get_daemon(context: Annotated[ApiContext, Depends(get_context)]) -> Daemon:
    return context.daemon


def get_models(daemon: Annotated[Daemon, Depends(get_daemon)]) -> ModelSlot:
    return daemon.models


Context = Annotated[ApiContext, Depends(get_context)]
DaemonDep = Annotated[Daemon, Depends(get_daemon)]
#: The active, previous and waiting models, the upload validation and the rollback.
Models = Annotated[ModelSlot, Depends(get_models)]


def token_refusal(token: str | None, authorization: str | bytes | None
                  ) -> HTTPException | None:
    """Why a mutating request is refused (403: no token configured; 401: a missing or wrong
    one), or None when its bearer token is right. The token is in neither answer."""
    if not token:
        return HTTPException(403, "model changes are disabled: no API token is configured "
                             "(api_token in the daemon config, or HIL_API_TOKEN)")
    if isinstance(authorization, bytes):
        authorization = authorization.decode("latin-1")
    if not bearer_ok(authorization, token):
        return HTTPException(401, "missing or wrong bearer token",
                             headers={"WWW-Authenticate": "Bearer"})
    return None


#: Declares the scheme in OpenAPI (/docs gets its "Authorize" button) and never refuses by
#: itself: :func:`require_token` decides, on the raw header, with :func:`hil.bearer.bearer_ok`.
bearer_scheme = HTTPBearer(auto_error=False, scheme_name="bearer",
                           description="the daemon's api_token (or HIL_API_TOKEN)")


def require_token(request: Request, context: Context,
                  _: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)]
                  ) -> None:
    refused = token_refusal(context.token, request.headers.get("authorization"))
    if refused is not None:
        raise refused


#: A route parameter of this type makes the route need the bearer token.
Authorized = Annotated[None, Depends(require_token)]
#: The answers a route that needs the token documents besides its own.
TOKEN_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": Problem, "description": "a missing or wrong bearer token"},
    403: {"model": Problem, "description": "no API token is configured: model changes are "
          "disabled"}}
