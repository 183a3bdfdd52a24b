"""The newest cycle: ``GET /latest`` once, ``GET /stream`` as server-sent events."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from typing import Any

from fastapi.responses import StreamingResponse

from hil.jsonsafe import json_safe
from service.api import views
from service.api.deps import Context, DaemonDep
from service.api.routes.base import resource_router
from service.api.schemas import Latest

router = resource_router("live")


class EventStream(StreamingResponse):
    media_type = "text/event-stream"


#: Each event's shape (OpenAPI's itemSchema, as FastAPI writes it for its own event
#: streams): one ``data:`` line holding what GET /latest answers.
EVENT_SCHEMA = {"type": "object", "required": ["data"], "properties": {"data": {
    "type": "string", "contentMediaType": "application/json",
    "contentSchema": {"$ref": "#/components/schemas/Latest"}}}}


@router.get("/latest", response_model=Latest, response_model_exclude_unset=True,
            summary="the latest cycle once (what /stream sends)")
def get_latest(daemon: DaemonDep) -> dict[str, Any]:
    return json_safe(views.latest(daemon))


@router.get("/stream", response_class=EventStream,
            summary="server-sent events: the latest cycle at the display rate",
            response_description="an endless event stream at api_stream_hz; each event's "
            "data is what GET /latest answers",
            responses={200: {"content": {"text/event-stream": {"itemSchema": EVENT_SCHEMA}}}})
async def stream_cycles(context: Context) -> EventStream:
    daemon, period_s = context.daemon, 1.0 / context.stream_hz

    async def events() -> AsyncIterator[str]:
        while True:  # a slow client only slows its own generator
            yield f"data: {json.dumps(json_safe(views.latest(daemon)))}\n\n"
            await asyncio.sleep(period_s)

    return EventStream(events(), headers={"Cache-Control": "no-store"})
