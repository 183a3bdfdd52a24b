"""The shadow model, run beside the active one: ``POST /model/shadow`` (upload),
``DELETE /model/shadow`` and ``POST /model/promote``."""

from __future__ import annotations

from typing import Any

from fastapi import HTTPException

from service.api.deps import TOKEN_ERRORS, Authorized, DaemonDep
from service.api.routes.base import resource_router
from service.api.schemas import Problem, Promoted, ShadowStarted, ShadowStopped
from service.api.uploads import UPLOAD_ERRORS, CardUpload, OnnxUpload, validated
from service.model_swap import ModelRejected

router = resource_router("shadow")


@router.post("/model/shadow", status_code=202, response_model=ShadowStarted,
             summary="upload a candidate to run beside the active model (off the cycle's "
             "critical path), scored and timed side by side",
             responses={**TOKEN_ERRORS, **UPLOAD_ERRORS})
async def upload_shadow(daemon: DaemonDep, _: Authorized, card: CardUpload,
                        onnx: OnnxUpload) -> dict[str, Any]:
    slot = daemon.models
    model = await validated(slot, card, onnx, slot.prepare_upload,
                            threads=daemon.config.threads, source="shadow")
    daemon.set_shadow(model)
    return {"shadow": model.describe(), "note": "runs beside the active model from the "
            "next cycle; POST /model/promote makes it active"}


@router.delete("/model/shadow", status_code=202, response_model=ShadowStopped,
               summary="stop the shadow model", responses=TOKEN_ERRORS)
def stop_shadow(daemon: DaemonDep, _: Authorized) -> dict[str, Any]:
    daemon.set_shadow(None)
    return {"shadow": None}


@router.post("/model/promote", status_code=202, response_model=Promoted,
             summary="make the shadow model active at the next cycle boundary; refused "
             "when its p99 latency does not fit the budget",
             responses={**TOKEN_ERRORS, 409: {"model": Problem, "description":
                                              "no shadow, too few runs, or too slow"}})
def promote_shadow(daemon: DaemonDep, _: Authorized) -> dict[str, Any]:
    try:
        model = daemon.promote_shadow(daemon.config.shadow_max_p99_ms * 1e-3)
    except ModelRejected as exc:
        raise HTTPException(409, f"not promoted: {exc}") from None
    return {"promoted": model.describe()}
