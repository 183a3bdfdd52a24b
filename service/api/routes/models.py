"""The running model: ``GET /model``, ``POST /model`` (upload, swapped in at the next cycle
boundary) and ``POST /model/rollback``."""

from __future__ import annotations

import asyncio
import logging
from typing import Any

from fastapi import HTTPException

from hil.jsonsafe import json_safe
from service.api.deps import TOKEN_ERRORS, Authorized, DaemonDep, Models
from service.api.routes.base import resource_router
from service.api.schemas import ModelState, Problem, RollbackAccepted, UploadAccepted
from service.api.uploads import UPLOAD_ERRORS, CardUpload, OnnxUpload, validated
from service.model_swap import LoadedModel, ModelRejected, ModelSlot

log = logging.getLogger("hil.run")
router = resource_router("models")


@router.get("/model", response_model=ModelState,
            summary="the active model's card, the previous one, and one waiting for the "
            "next cycle")
def get_model(daemon: DaemonDep) -> dict[str, Any]:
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


@router.post("/model", status_code=202, response_model=UploadAccepted,
             summary="upload a model (its card model.json and the ONNX graph it names); "
             "validated here, swapped in at the next cycle boundary",
             responses={**TOKEN_ERRORS, **UPLOAD_ERRORS})
async def upload_model(daemon: DaemonDep, _: Authorized, card: CardUpload,
                       onnx: OnnxUpload) -> dict[str, Any]:
    slot = daemon.models
    model = await validated(slot, card, onnx, slot.install_upload,
                            threads=daemon.config.threads)
    active = await until_taken(slot, model)
    return {"accepted": model.describe(), "active": active,
            "note": "validated and swapped in at a cycle start" if active else
            "validated; it becomes active at the start of the next cycle"}


@router.post("/model/rollback", status_code=202, response_model=RollbackAccepted,
             summary="back to the previous model, at the next cycle boundary",
             responses={**TOKEN_ERRORS,
                        409: {"model": Problem, "description": "there is no previous model"}})
async def rollback_model(slot: Models, _: Authorized) -> dict[str, Any]:
    try:
        model = slot.request_rollback()
    except ModelRejected as exc:
        raise HTTPException(409, str(exc)) from None
    return {"accepted": model.describe(), "active": await until_taken(slot, model)}


async def until_taken(slot: ModelSlot, model: LoadedModel) -> bool:
    """Wait (idle, up to 1 s) until the cycle has taken ``model``: the API thread then does
    nothing while the swap cycle runs, and the answer can say it is active."""
    for _ in range(200):
        if slot.pending is not model:
            active = slot.active is model
            if active:  # logged here, not on the cycle's thread
                log.info("model %s (%s, ModelVersion 0x%02X) active", model.sha256[:12],
                         model.source, model.version)
            return active
        await asyncio.sleep(0.005)
    return False
