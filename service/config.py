"""The daemon's configuration: defaults, then a TOML file, then command-line flags.

Every key is checked at start; a bad one is one :class:`~hil.errors.InputFileError` line
naming the file (or flag) and the key. ``configs/daemon.toml`` lists every key with its
default.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import can

from hil.errors import InputFileError
from hil.model.runner import BACKENDS
from hil.tomlfile import read_toml


@dataclass(frozen=True)
class DaemonConfig:
    #: python-can interface and channel (``virtual`` for an in-process bus).
    interface: str = "socketcan"
    channel: str = "vcan0"
    #: CAN database; None = the bundled dbc/pigcnn_bus.dbc.
    dbc: str | None = None
    #: Model card; None = the bundled model.
    model: str | None = None
    backend: str = "onnxruntime"
    threads: int = 1
    cycle_ms: float = 10.0
    #: IMU silence longer than this marks the prediction invalid (ReasonStaleInput).
    imu_gap_limit_ms: float = 20.0
    #: Wheel-speed silence longer than this marks it invalid too (5 frame periods).
    wheel_timeout_ms: float = 50.0
    #: The accelerometer's (or the gyro's) three axes repeating their values this long are
    #: a stuck sensor (ReasonInputStuck); one axis alone, ``stuck_axis_limit_ms``.
    stuck_limit_ms: float = 20.0
    stuck_axis_limit_ms: float = 250.0
    #: The IMU's full scale: a sample at it is clipped (ReasonInputSaturated); None = the
    #: range of the DBC's ImuAccel / ImuRate signals.
    accel_full_scale_mps2: float | None = None
    rate_full_scale_dps: float | None = None
    #: How far (fraction) a stream's time stamps may advance slower than its alive counter
    #: says (each of the last 8 intervals and the span of 16) before it is
    #: ReasonInputTiming.
    rate_tolerance: float = 0.5
    #: Pass only the input frames in the kernel (SocketCAN filters). Off: every frame
    #: reaches the daemon, and the unrelated ones are counted as rejects.
    kernel_filters: bool = True
    #: Re-anchor the cycle's deadlines to the IMU's sample clock, so that a cycle starts
    #: this long after the newest IMU sample arrives (less input age; off: free-running).
    phase_lock: bool = True
    phase_lock_margin_ms: float = 0.3
    #: Frame timestamps are wall-clock times (python-can's interfaces give epoch times; on
    #: SocketCAN the kernel's receive time): input age and staleness are judged on them, so
    #: a backlog of old frames is stale. False for an interface whose stamps are on another
    #: clock: a frame's time is then its arrival at the daemon.
    frame_timestamps: bool = True
    #: While sends or receives keep failing, reopen the bus this often.
    reconnect_interval_s: float = 1.0
    #: Stop after this long (None = until SIGINT/SIGTERM).
    duration_s: float | None = None
    #: One status line on stderr this often (0 = none).
    status_every_s: float = 5.0
    #: Online scoring: each prediction against the stream's own band energy 0.5 s later,
    #: over this long a window; a mean Pearson R below ``drift_min_r`` is a drift warning.
    score_window_s: float = 60.0
    drift_min_r: float = 0.3
    #: A shadow model is promoted only when its p99 latency fits this budget.
    shadow_max_p99_ms: float = 5.0
    #: The HTTP API and dashboard (service/api): address and port (0 = no API). Binding
    #: anything but loopback is allowed but logged as a warning.
    api_host: str = "127.0.0.1"
    api_port: int = 8080
    #: Bearer token of the mutating endpoints (model upload, rollback); None = the
    #: HIL_API_TOKEN environment variable, and without either they are refused.
    api_token: str | None = None
    #: Where uploaded models are kept, the largest upload accepted, and how many uploads
    #: not in use are kept (the oldest beyond are deleted; active, previous and shadow stay).
    api_model_dir: str = "runs/models"
    api_max_upload_mb: float = 64.0
    api_keep_models: int = 8
    #: Rate of the live stream (/stream) to each client.
    api_stream_hz: float = 20.0
    #: How much lower the API's threads run than the cycle (OS nice increment; 0 = equal).
    api_nice: int = 10

    @property
    def cycle_s(self) -> float:
        return self.cycle_ms * 1e-3

    def with_overrides(self, overrides: dict[str, Any], source: str = "command line"
                       ) -> DaemonConfig:
        """A copy with ``overrides`` (None values ignored), checked."""
        given = {k: v for k, v in overrides.items() if v is not None}
        _check_keys(given, source)
        return validated(dataclasses.replace(self, **given), source)


_POSITIVE = ("cycle_ms", "imu_gap_limit_ms", "wheel_timeout_ms", "reconnect_interval_s",
             "phase_lock_margin_ms", "api_max_upload_mb", "api_stream_hz", "score_window_s",
             "shadow_max_p99_ms", "stuck_limit_ms", "stuck_axis_limit_ms",
             "rate_tolerance")


def _check_keys(values: dict[str, Any], source: str) -> None:
    known = {f.name for f in fields(DaemonConfig)}
    for key in values:
        if key not in known:
            raise InputFileError(f"{source}: unknown key {key!r} (known: "
                                 f"{', '.join(sorted(known))})")


def _type_ok(value: Any, kind: Any) -> bool:
    kinds = {"str": (str,), "str | None": (str,), "int": (int,), "float": (int, float),
             "float | None": (int, float), "bool": (bool,)}[str(kind)]
    if isinstance(value, bool) and bool not in kinds:
        return False
    return isinstance(value, kinds)


def validated(config: DaemonConfig, source: str) -> DaemonConfig:
    """``config`` if every value is usable, else one error naming ``source`` and the key."""
    for f in fields(DaemonConfig):
        value = getattr(config, f.name)
        if value is None and "None" in str(f.type):
            continue
        if not _type_ok(value, f.type):
            raise InputFileError(f"{source}: {f.name} = {value!r} is not a {f.type}")
    for key in _POSITIVE:
        value = float(getattr(config, key))
        if not (value > 0 and math.isfinite(value)):
            raise InputFileError(f"{source}: {key} must be a positive number, got {value!r}")
    for key in ("accel_full_scale_mps2", "rate_full_scale_dps"):
        value = getattr(config, key)
        if value is not None and not (value > 0 and math.isfinite(value)):
            raise InputFileError(f"{source}: {key} must be a positive number, got {value!r}")
    if config.duration_s is not None and not config.duration_s > 0:
        raise InputFileError(f"{source}: duration_s must be positive, got {config.duration_s!r}")
    if not (config.status_every_s >= 0 and math.isfinite(config.status_every_s)):
        raise InputFileError(f"{source}: status_every_s must be a number >= 0, got "
                             f"{config.status_every_s!r}")
    if not 0 <= config.api_port <= 65535:
        raise InputFileError(f"{source}: api_port must be 0 (no API) to 65535, got "
                             f"{config.api_port}")
    if not 0 <= config.api_nice <= 19:
        raise InputFileError(f"{source}: api_nice must be 0 to 19, got {config.api_nice}")
    if config.api_keep_models < 0:
        raise InputFileError(f"{source}: api_keep_models must be 0 or more, got "
                             f"{config.api_keep_models}")
    if config.threads < 1:
        raise InputFileError(f"{source}: threads must be at least 1, got {config.threads}")
    if config.backend not in BACKENDS:
        raise InputFileError(f"{source}: backend {config.backend!r} is not one of "
                             f"{', '.join(BACKENDS)}")
    if config.interface not in can.VALID_INTERFACES:
        raise InputFileError(f"{source}: interface {config.interface!r} is not a python-can "
                             "interface (e.g. socketcan, virtual)")
    if config.imu_gap_limit_ms < 2 * 2.0:
        raise InputFileError(f"{source}: imu_gap_limit_ms = {config.imu_gap_limit_ms:g} is "
                             "shorter than two IMU periods (4 ms); every frame would be a gap")
    if config.phase_lock_margin_ms >= 2.0:
        raise InputFileError(f"{source}: phase_lock_margin_ms = {config.phase_lock_margin_ms:g}"
                             " must be shorter than the IMU period (2 ms)")
    return config


def load_config(path: str | Path | None) -> DaemonConfig:
    """Defaults, overlaid with the ``[daemon]`` table of a TOML file if one is given."""
    if path is None:
        return DaemonConfig()
    path = Path(path)
    data = read_toml(path, "daemon configuration")
    table = data.get("daemon", data)
    if not isinstance(table, dict):
        raise InputFileError(f"{path}: [daemon] must be a table")
    extra = [k for k in data if k != "daemon"] if "daemon" in data else []
    if extra:
        raise InputFileError(f"{path}: unknown table or key {extra[0]!r} (only [daemon])")
    _check_keys(table, str(path))
    return validated(dataclasses.replace(DaemonConfig(), **table), str(path))
