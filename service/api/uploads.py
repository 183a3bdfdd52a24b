"""A model upload's two parts, and their reading and validation (POST /model and POST
/model/shadow)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import File, HTTPException, UploadFile

from service.api.schemas import Problem
from service.model_swap import LoadedModel, ModelRejected, ModelSlot

CardUpload = Annotated[UploadFile, File(description="model.json")]
OnnxUpload = Annotated[UploadFile, File(description="model.onnx")]
#: What a bad upload gets (besides the token's 401 and 403).
UPLOAD_ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": Problem, "description": "the model failed validation"},
    413: {"model": Problem, "description": "over the upload limit"}}


async def validated(slot: ModelSlot, card: UploadFile, onnx: UploadFile,
                    check: Callable[..., LoadedModel], *, threads: int, **kw: Any
                    ) -> LoadedModel:
    """Read an upload (413 over the limit) and run ``check`` (one of the slot's
    validations) on a worker thread; a rejection is a 400 with its reason."""
    limit = slot.max_upload_bytes
    card_bytes = await card.read(limit + 1)
    onnx_bytes = await onnx.read(limit + 1)
    if len(card_bytes) + len(onnx_bytes) > limit:
        raise HTTPException(413, f"upload over the limit of {limit} bytes")
    try:
        return await asyncio.to_thread(check, card_bytes, onnx_bytes, threads=threads, **kw)
    except ModelRejected as exc:
        raise HTTPException(400, f"model rejected: {exc}") from None
