"""The damper ECU's configuration: defaults, then a TOML file, then command-line flags.

The file's ``[ecu]`` table holds the node's keys; ``[ecu.control]`` the control laws'
(:class:`~sim_ecu.control.ControlConfig`), ``[ecu.modes]`` the mode logic's timeouts
(:class:`~sim_ecu.modes.ModeConfig`, in seconds) and ``[ecu.damper]`` the ECU's calibration
of its dampers (:class:`~hil.sim.mr_damper.MRDamperParams`). ``configs/ecu.toml`` lists every
key with its default. A bad key is one :class:`~hil.errors.InputFileError` line naming the
file (or flag) and the key.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import can

from hil.errors import InputFileError
from hil.sim.mr_damper import MRDamperParams
from hil.sim.sensors import SensorConfig
from hil.tomlfile import read_toml
from sim_ecu.control import ControlConfig
from sim_ecu.modes import CONFIGURABLE, DamperMode, ModeConfig

MODES = {m.name.lower(): m for m in CONFIGURABLE}


@dataclass(frozen=True)
class EcuConfig:
    interface: str = "socketcan"
    channel: str = "vcan0"
    #: CAN database; None = the bundled dbc/pigcnn_bus.dbc.
    dbc: str | None = None
    #: The mode to run when the inputs allow it: passive, skyhook or preview.
    mode: str = "preview"
    cycle_ms: float = 5.0
    #: The vehicle (built-in name or file) whose geometry places the corners and the IMU.
    vehicle: str = "lcf_van"
    total_mass_kg: float | None = None
    #: The IMU's mount: metres forward of the front axle, left, above ground.
    imu_position_m: tuple[float, float, float] = SensorConfig.imu_position_m
    #: Pass only the frames the ECU reads in the kernel (SocketCAN filters).
    kernel_filters: bool = True
    #: Judge frame delays on the frames' timestamps (see the daemon's key of that name).
    frame_timestamps: bool = True
    reconnect_interval_s: float = 1.0
    duration_s: float | None = None
    status_every_s: float = 5.0
    control: ControlConfig = field(default_factory=ControlConfig)
    modes: ModeConfig = field(default_factory=ModeConfig)
    damper: MRDamperParams = field(default_factory=MRDamperParams)

    @property
    def cycle_s(self) -> float:
        return self.cycle_ms * 1e-3

    @property
    def requested(self) -> DamperMode:
        return MODES[self.mode]

    def with_overrides(self, overrides: dict[str, Any], source: str = "command line"
                       ) -> EcuConfig:
        """A copy with ``overrides`` (None values ignored), checked. Keys of the sub-tables
        are given as ``control.NAME``, ``modes.NAME`` or ``damper.NAME``."""
        given = {k: v for k, v in overrides.items() if v is not None}
        top = {k: v for k, v in given.items() if "." not in k}
        nested: dict[str, dict[str, Any]] = {}
        for key, value in given.items():
            if "." in key:
                table, name = key.split(".", 1)
                nested.setdefault(table, {})[name] = value
        return _build(self, top, nested, source)


_SUBTABLES = {"control": ControlConfig, "modes": ModeConfig, "damper": MRDamperParams}
_TOP = {f.name for f in fields(EcuConfig)} - set(_SUBTABLES)


def _build(base: EcuConfig, top: dict[str, Any], nested: dict[str, dict[str, Any]],
           source: str) -> EcuConfig:
    for key in top:
        if key not in _TOP:
            raise InputFileError(f"{source}: unknown key {key!r} (known: "
                                 f"{', '.join(sorted(_TOP | set(_SUBTABLES)))})")
    if "imu_position_m" in top:
        pos = top["imu_position_m"]
        if not (isinstance(pos, list | tuple) and len(pos) == 3
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in pos)):
            raise InputFileError(f"{source}: imu_position_m must be three numbers (m)")
        top["imu_position_m"] = tuple(float(v) for v in pos)
    subs = {}
    for name, cls in _SUBTABLES.items():
        table = nested.get(name, {})
        if not isinstance(table, dict):
            raise InputFileError(f"{source}: [ecu.{name}] must be a table")
        known = {f.name for f in fields(cls)} - {"requested"}
        for key in table:
            if key not in known:
                raise InputFileError(f"{source}: [ecu.{name}] unknown key {key!r} (known: "
                                     f"{', '.join(sorted(known))})")
        current = getattr(base, name)
        try:
            subs[name] = dataclasses.replace(current, **table) if table else current
        except (ValueError, TypeError, InputFileError) as exc:
            raise InputFileError(f"{source}: [ecu.{name}] {exc}") from None
    for unknown in set(nested) - set(_SUBTABLES):
        raise InputFileError(f"{source}: unknown table [ecu.{unknown}] (known: control, "
                             "modes, damper)")
    config = dataclasses.replace(base, **top, **subs)
    mode = top.get("mode", config.mode)
    if mode not in MODES:
        raise InputFileError(f"{source}: mode {mode!r} is not one of {', '.join(MODES)}")
    config = dataclasses.replace(config, modes=dataclasses.replace(
        config.modes, requested=MODES[mode]))
    return _validated(config, source)


def _validated(config: EcuConfig, source: str) -> EcuConfig:
    for key in ("cycle_ms", "reconnect_interval_s"):
        value = getattr(config, key)
        if isinstance(value, bool) or not isinstance(value, int | float) or not (
                value > 0 and math.isfinite(value)):
            raise InputFileError(f"{source}: {key} must be a positive number, got {value!r}")
    for key in ("interface", "channel", "vehicle"):
        if not isinstance(getattr(config, key), str):
            raise InputFileError(f"{source}: {key} must be a string")
    for key in ("kernel_filters", "frame_timestamps"):
        if not isinstance(getattr(config, key), bool):
            raise InputFileError(f"{source}: {key} must be true or false")
    if config.duration_s is not None and not config.duration_s > 0:
        raise InputFileError(f"{source}: duration_s must be positive, got {config.duration_s!r}")
    if not (config.status_every_s >= 0 and math.isfinite(config.status_every_s)):
        raise InputFileError(f"{source}: status_every_s must be a number >= 0")
    if config.interface not in can.VALID_INTERFACES:
        raise InputFileError(f"{source}: interface {config.interface!r} is not a python-can "
                             "interface (e.g. socketcan, virtual)")
    c, d = config.control, config.damper
    if not (d.current_min_a <= c.current_min_a and c.current_max_a <= d.current_max_a):
        raise InputFileError(f"{source}: the control's current limits ({c.current_min_a:g}–"
                             f"{c.current_max_a:g} A) must lie within the damper's "
                             f"({d.current_min_a:g}–{d.current_max_a:g} A)")
    return config


def load_config(path: str | Path | None) -> EcuConfig:
    """Defaults, overlaid with the ``[ecu]`` table (and its sub-tables) of a TOML file."""
    base = EcuConfig()
    if path is None:
        return _validated(base, "defaults")
    path = Path(path)
    data = read_toml(path, "ECU configuration")
    extra = [k for k in data if k != "ecu"]
    if extra:
        raise InputFileError(f"{path}: unknown table or key {extra[0]!r} (only [ecu])")
    table = data.get("ecu", {})
    if not isinstance(table, dict):
        raise InputFileError(f"{path}: [ecu] must be a table")
    top = {k: v for k, v in table.items() if not isinstance(v, dict)}
    nested = {k: v for k, v in table.items() if isinstance(v, dict)}
    return _build(base, top, nested, str(path))
