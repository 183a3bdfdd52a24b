"""The upload guard in front of the app: a model upload is refused before its body is read
when its token is wrong or its body is too big."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import HTTPException
from fastapi.responses import JSONResponse

from service.api.deps import token_refusal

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
