"""The fault endpoint of a running replay (``hil replay --fault-api PORT``).

``GET /faults``: every fault given so far, what it did and, with the monitor, when the daemon
flagged it and the ECU fell back; and the daemon's prediction now (valid, its reasons), so a
fault can be aimed at a valid prediction. ``POST /faults`` with
``{"fault": "drop:ImuAccel@+0.5+0.2"}`` adds one (``@+`` counts from now; a bare ``@T`` is
seconds from the replay's start); it needs
``Authorization: Bearer <token>`` (HIL_API_TOKEN), compared in constant time, and is refused
(403) when no token is configured, as the daemon's model endpoints are.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from fastapi import Depends, FastAPI, Header, HTTPException
from pydantic import BaseModel, Field

from hil.bearer import bearer_ok
from hil.canbus.contract import BusContract
from hil.faults.bus import FaultBus
from hil.faults.injector import FaultState
from hil.faults.monitor import FaultMonitor
from hil.faults.spec import FaultSpecError, parse_faults


class FaultRequest(BaseModel):
    fault: str = Field(max_length=200, examples=["drop:ImuAccel@+0.5+0.2"])


def _finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else value


def describe(state: FaultState, monitor: FaultMonitor | None, now_s: float) -> dict[str, Any]:
    spec = state.spec
    out: dict[str, Any] = {
        "fault": spec.text, "kind": spec.kind, "message": spec.message, "signal": spec.signal,
        "start_s": spec.start_s, "end_s": _finite(spec.end_s),
        "active": spec.active(now_s), "frames": state.frames, "first_s": state.first_s,
        "last_s": state.last_s}
    if monitor is not None:
        o = monitor.outcome(state)
        out |= {"detected_after_s": o.detected_after_s, "reasons": list(o.reasons),
                "ecu_fallback_after_s": o.ecu_fallback_after_s, "ecu_mode": o.ecu_mode,
                "recovered_after_s": o.recovered_after_s,
                "ecu_recovered_after_s": o.ecu_recovered_after_s}
    return out


def create_fault_app(bus: FaultBus, monitor: FaultMonitor | None, contract: BusContract,
                     token: str | None) -> FastAPI:
    app = FastAPI(title="hil replay: fault injection", version="1")

    def require_token(authorization: Annotated[str | None, Header()] = None) -> None:
        if not token:
            raise HTTPException(403, "fault injection is disabled: no token is configured "
                                "(HIL_API_TOKEN)")
        if not bearer_ok(authorization, token):
            raise HTTPException(401, "missing or wrong bearer token",
                                headers={"WWW-Authenticate": "Bearer"})

    @app.get("/faults")
    def faults() -> dict[str, Any]:
        now_s = bus.run_time_s()
        return {"run_time_s": now_s,
                "prediction": monitor.prediction_now() if monitor is not None else None,
                "faults": [describe(s, monitor, now_s) for s in list(bus.injector.states)]}

    @app.post("/faults", status_code=201, dependencies=[Depends(require_token)])
    def add(request: FaultRequest) -> dict[str, Any]:
        try:
            specs = parse_faults(request.fault, contract)
        except FaultSpecError as exc:
            raise HTTPException(422, str(exc)) from None
        states = [bus.add(spec) for spec in specs]
        now_s = bus.run_time_s()
        return {"run_time_s": now_s, "added": [describe(s, monitor, now_s) for s in states]}

    return app
