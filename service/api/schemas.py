"""The JSON the API answers, as Pydantic models: each route's ``response_model``, so
``/openapi.json`` (and ``/docs``) shows every success response's schema.

The views (:mod:`service.api.views`) still build plain dictionaries; these models check and
document them. Two kinds:

- :class:`Fixed`: a payload this package writes, every key named here (a key the views add
  without a field here would be dropped; ``tests/test_service_api_routes.py`` checks that
  none is);
- :class:`Open`: a payload another module writes (a model card's description, a latency
  summary, the online score, the garbage collector's figures): its stable keys are named,
  and any others pass through unchanged.

Keys a payload leaves out at times are optional fields without a value, and their routes
answer with ``response_model_exclude_unset``, so an absent key stays absent.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class Fixed(BaseModel):
    model_config = ConfigDict(extra="ignore")


class Open(BaseModel):
    model_config = ConfigDict(extra="allow")


class Problem(Fixed):
    """An error: what was refused and why."""

    detail: str


# ---------------------------------------------------------------------------- /health
class Check(Fixed):
    ok: bool
    detail: str = Field(description="why, in words (never the token or a server path)")


class HealthChecks(Fixed):
    bus_open: Check
    inputs_fresh: Check = Field(description="no StaleInput or WarmingUp in the last cycle")
    model_loaded: Check
    cycle_on_time: Check = Field(description="the last cycle ended within 3 periods")


class Health(Fixed):
    live: bool
    ready: bool = Field(description="every check passes (the status is 200, else 503)")
    checks: HealthChecks
    uptime_s: float
    prediction_valid: bool


# ----------------------------------------------------------------------------- /stats
class LatencySummary(Open):
    """A latency histogram's summary; the figures are null until it has a count."""

    count: int
    min_s: float | None
    p50_s: float | None
    p90_s: float | None
    p99_s: float | None
    p999_s: float | None
    max_s: float | None
    mean_s: float | None


class HistogramBin(Fixed):
    le_s: float = Field(description="the bin's upper edge")
    ge_s: float = Field(description="the bin's lower edge")
    count: int


class StageLatency(LatencySummary):
    histogram: list[HistogramBin] | None = Field(
        None, description="the non-empty bins; absent with ?histograms=false")


class BusState(Fixed):
    up: bool
    outages: int
    reopens: int
    errors: dict[str, int] = Field(description="bus errors by kind")


class OnlineScore(Open):
    """Predictions against the stream's band energy 0.5 s later, over the score window; the
    per-channel figures are null with fewer than two scored predictions."""

    window_s: float
    pairs: int
    scored_total: int
    dropped_total: int
    drift_min_r: float
    mae: dict[str, float | None] | None = Field(description="per channel, log(1+E)")
    pearson_r: dict[str, float | None] | None = Field(description="per channel")
    mean_r: float | None
    drift: bool | None = Field(description="null until enough predictions are scored")


class GarbageCollection(Open):
    """The process's garbage collection, run by the cycle in its slack (hil.slackgc)."""

    automatic: bool
    collecting: bool
    collections: list[int] = Field(description="per generation")
    max_pause_s: list[float] = Field(description="per generation")
    total_pause_s: float
    postponed: int
    forced: int
    pending_objects: int


class Stats(Fixed):
    uptime_s: float
    cycle_ms: float
    cycles: int
    valid_cycles: int
    missed_cycles: int
    latency_since_start: dict[str, StageLatency] = Field(description="by stage")
    latency_last_minute: dict[str, StageLatency] = Field(description="by stage")
    frames_in: dict[str, int] = Field(description="input frames stored, by message")
    frames_out: dict[str, int] = Field(description="frames sent, by message")
    decode_errors: dict[str, int] = Field(description="rejected frames, by kind")
    input_faults: dict[str, int] = Field(description="by kind")
    cycles_with_reason: dict[str, int] = Field(description="by reason bit")
    bus_load_pct: float = Field(description="received input frames' worst-case bits over "
                                "the bitrate, since start")
    bus: BusState
    input_age_s: float | None = Field(description="the newest input sample's age")
    online_score: OnlineScore
    online_score_shadow: OnlineScore | None
    shadow_latency: LatencySummary | None
    model_swaps: int
    models_rejected: int
    garbage_collection: GarbageCollection
    wall_time_unix_s: float


# ----------------------------------------------------------------------------- /model
class ModelCard(Open):
    """A loaded model: its card's fields (as the card has them) and how it was loaded."""

    name: Any = Field(description="from the card")
    version: int = Field(description="ModelVersion on the bus: the graph's first SHA byte")
    sha256: str = Field(description="of the ONNX graph")
    card: str = Field(description="the card's path on the server")
    parameters: Any = Field(description="from the card")
    features: dict[str, Any] = Field(description="the card's feature config")
    metrics: Any = Field(description="from the card: its training metrics")
    backend: str
    loaded_at_unix_s: float
    source: str = Field(description="start, upload, rollback, promoted or shadow")
    smoke_p99_latency_ms: float | None = Field(description="null for the start model")


class ShadowLatency(Fixed):
    """The shadow's run times in milliseconds (null before its first run)."""

    p50_s: float | None
    p99_s: float | None
    max_s: float | None


class ShadowModel(ModelCard):
    offered: int
    skipped: int = Field(description="offers replaced before the shadow took them")
    errors: int
    last_error: str | None
    latency_ms: ShadowLatency
    runs: int
    online_score: OnlineScore


class ModelState(Fixed):
    active: ModelCard
    previous: ModelCard | None
    pending: ModelCard | None = Field(description="validated, waiting for the next cycle")
    shadow: ShadowModel | None
    swaps: int
    rejected: int = Field(description="uploads refused since start")


class UploadAccepted(Fixed):
    accepted: ModelCard
    active: bool = Field(description="the cycle has taken it (within 1 s)")
    note: str


class RollbackAccepted(Fixed):
    accepted: ModelCard
    active: bool = Field(description="the cycle has taken it (within 1 s)")


class ShadowStarted(Fixed):
    shadow: ModelCard
    note: str


class ShadowStopped(Fixed):
    shadow: None


class Promoted(Fixed):
    promoted: ModelCard


# ---------------------------------------------------------------------------- /latest
class Latest(Fixed):
    """The newest cycle (each /stream event's data); the cycle's fields are null before
    the first one."""

    cycles: int
    missed_cycles: int
    model: str = Field(description="the active model's SHA-256, first 12 digits")
    model_version: int
    t_s: float | None = Field(description="since the daemon started")
    valid: bool
    reasons: list[str]
    energy_db: list[float] | None = Field(description="the 12 band energies, dB")
    gate: float | None
    speed_mps: float | None
    accel_mps2: list[float] | None = Field(description="the newest IMU sample")
    end_to_end_p99_ms: float | None = Field(None, description="absent before the first cycle")
