"""Scenario files: one hand-written TOML file describes one run.

See ``docs/simulator.md`` for the format; ``hil/sim/scenarios/`` holds the shipped ones
(``hil sim track_a`` finds them by name). Every error names the file and the key.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.errors import InputFileError
from hil.sim.packaged import builtin_names, resolve
from hil.sim.params import builtin_vehicles, load_vehicle, read_vehicle_file
from hil.sim.road import ISO8608_GD_N0_M3, Obstacle
from hil.sim.sensors import SensorConfig
from hil.sim.speed import SpeedProfile
from hil.tomlfile import read_toml

_TABLES = {"scenario", "speed", "road", "obstacles", "sensors", "sim", "evaluation"}
_SCENARIO_KEYS = {"name", "description", "vehicle", "total_mass_kg", "payload_kg", "seed",
                  "duration_s"}
_ROAD_KEYS = {"class", "length_m", "coherence_a", "contact_length_m", "dx_m"}
_OBSTACLE_KEYS = {f.name for f in dataclasses.fields(Obstacle)} | {"repeat", "spacing_m"}
_SIM_KEYS = {"sample_rate_hz", "substep_hz", "lead_in_s"}
_EVAL_KEYS = {"speeds_kmh", "total_mass_kg", "note"}


@dataclass(frozen=True)
class Scenario:
    name: str
    vehicle: str
    speed: SpeedProfile
    seed: int
    description: str = ""
    total_mass_kg: float | None = None
    payload_kg: float | None = None
    duration_s: float | None = None
    road_class: str | None = None  # None: a smooth road
    road_length_m: float | None = None
    coherence_a: float = 1.0
    contact_length_m: float = 0.2
    dx_m: float = 0.05
    obstacles: tuple[Obstacle, ...] = ()
    sensors: SensorConfig = field(default_factory=SensorConfig)
    sample_rate_hz: float = 500.0
    substep_hz: float = 2000.0
    lead_in_s: float = 3.0
    #: The out-of-distribution grid ``hil eval`` runs this track at.
    eval_speeds_kmh: tuple[float, ...] = ()
    eval_total_mass_kg: tuple[float, ...] = ()
    source: str = ""

    def with_overrides(
        self,
        *,
        speed_kmh: float | None = None,
        total_mass_kg: float | None = None,
        seed: int | None = None,
        duration_s: float | None = None,
    ) -> Scenario:
        """The same track at another speed (constant), load, seed or duration."""
        changes: dict[str, Any] = {}
        if speed_kmh is not None:
            changes["speed"] = SpeedProfile.constant(speed_kmh)
        if total_mass_kg is not None:
            changes.update(total_mass_kg=float(total_mass_kg), payload_kg=None)
        if seed is not None:
            changes["seed"] = int(seed)
        if duration_s is not None:
            if duration_s * self.sample_rate_hz < 1:
                raise InputFileError(f"duration {duration_s:g} s is shorter than one sample")
            changes["duration_s"] = float(duration_s)
        return dataclasses.replace(self, **changes)

    def run_distance_m(self) -> float:
        """Distance the front axle covers from t = 0 to the end of the run."""
        return float(self.speed.distance_m(self.run_duration_s()))

    def run_duration_s(self) -> float:
        if self.duration_s is not None:
            return self.duration_s
        assert self.road_length_m is not None
        t = self.speed.time_at_distance_s(self.road_length_m, horizon_s=24 * 3600.0)
        assert t is not None
        return t

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["speed"] = [list(p) for p in self.speed.points]
        return d


#: The test tracks: no parameter, threshold, fit or checkpoint is chosen on them, on their
#: seeds or on their roads (development roads are the ones to tune and fit on).
TEST_TRACKS = ("track_a", "track_b")


def which_test_track(scenario: Scenario) -> str | None:
    """The test track ``scenario`` is, or shares its seed or its road and obstacles with;
    None for a development road."""
    for name in TEST_TRACKS:
        t = load_scenario(name)
        if scenario.name == t.name or scenario.seed == t.seed or (
                scenario.road_class, scenario.road_length_m, scenario.obstacles) == (
                t.road_class, t.road_length_m, t.obstacles):
            return t.name
    return None


def builtin_scenarios() -> list[str]:
    return builtin_names("scenarios")


def scenario_path(name_or_path: str | Path) -> Path:
    return resolve(name_or_path, "scenarios", "scenario")


def load_scenario(name_or_path: str | Path) -> Scenario:
    path = scenario_path(name_or_path)
    data = read_toml(path, "scenario file")
    return parse_scenario(data, source=path)


def parse_scenario(data: dict[str, Any], source: str | Path = "<scenario>") -> Scenario:
    """Validate a parsed TOML document; errors read ``FILE: [table] key: problem``."""
    where = str(source)

    def fail(msg: str) -> InputFileError:
        return InputFileError(f"{where}: {msg}")

    _no_unknown(data, _TABLES, "top level", fail)
    sc = _table(data, "scenario", fail, required=True)
    _no_unknown(sc, _SCENARIO_KEYS, "[scenario]", fail)
    name = _get(sc, "name", str, "[scenario]", fail, default=Path(where).stem)
    vehicle = _get(sc, "vehicle", str, "[scenario]", fail, default="lcf_van")
    if vehicle not in builtin_vehicles():
        vehicle_file = Path(vehicle)
        if not vehicle_file.is_absolute():
            vehicle_file = Path(where).parent / vehicle_file
        if not vehicle_file.is_file():
            raise fail(f"[scenario] vehicle = {vehicle!r}: no such vehicle file or built-in "
                       f"vehicle (built-in: {', '.join(builtin_vehicles())})")
        vehicle = str(vehicle_file)
    try:
        read_vehicle_file(vehicle)
    except InputFileError as exc:
        raise fail(f"[scenario] vehicle: {exc}") from None
    total = _get(sc, "total_mass_kg", float, "[scenario]", fail, positive=True)
    payload = _get(sc, "payload_kg", float, "[scenario]", fail, nonneg=True)
    if total is not None and payload is not None:
        raise fail("[scenario] give total_mass_kg or payload_kg, not both")
    try:
        load_vehicle(vehicle, total_mass_kg=total, payload_kg=payload)
    except InputFileError as exc:
        key = "total_mass_kg" if total is not None else "payload_kg"
        raise fail(f"[scenario] {key}: {exc}") from None
    seed = _get(sc, "seed", int, "[scenario]", fail, default=0, nonneg=True)
    duration = _get(sc, "duration_s", float, "[scenario]", fail, positive=True)

    speed = _parse_speed(_table(data, "speed", fail, required=True), fail)

    road = _table(data, "road", fail)
    _no_unknown(road, _ROAD_KEYS, "[road]", fail)
    road_class = _get(road, "class", str, "[road]", fail, default="smooth")
    if road_class == "smooth":
        road_class = None
    elif road_class not in ISO8608_GD_N0_M3:
        raise fail(f"[road] class = {road_class!r}: use 'smooth' or an ISO 8608 class "
                   f"({', '.join(ISO8608_GD_N0_M3)})")
    length = _get(road, "length_m", float, "[road]", fail, positive=True)
    if length is None and duration is None:
        raise fail("give [scenario] duration_s or [road] length_m (or both)")

    obstacles = _parse_obstacles(data.get("obstacles", []), fail)
    sensors = _parse_sensors(_table(data, "sensors", fail), fail)
    sim = _table(data, "sim", fail)
    _no_unknown(sim, _SIM_KEYS, "[sim]", fail)
    rate = _get(sim, "sample_rate_hz", float, "[sim]", fail, default=500.0, positive=True)
    substep_hz = _get(sim, "substep_hz", float, "[sim]", fail, default=2000.0, positive=True)
    ratio = substep_hz / rate
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise fail(f"[sim] substep_hz = {substep_hz:g} must be a whole multiple of "
                   f"sample_rate_hz = {rate:g}")
    ev = _table(data, "evaluation", fail)
    _no_unknown(ev, _EVAL_KEYS, "[evaluation]", fail)
    scenario = Scenario(
        name=name,
        description=_get(sc, "description", str, "[scenario]", fail, default=""),
        vehicle=vehicle,
        total_mass_kg=total,
        payload_kg=payload,
        seed=seed,
        duration_s=duration,
        speed=speed,
        road_class=road_class,
        road_length_m=length,
        coherence_a=_get(road, "coherence_a", float, "[road]", fail, default=1.0, nonneg=True),
        contact_length_m=_get(road, "contact_length_m", float, "[road]", fail, default=0.2,
                              nonneg=True),
        dx_m=_get(road, "dx_m", float, "[road]", fail, default=0.05, positive=True),
        obstacles=obstacles,
        sensors=sensors,
        sample_rate_hz=rate,
        substep_hz=substep_hz,
        lead_in_s=_get(sim, "lead_in_s", float, "[sim]", fail, default=3.0, nonneg=True),
        eval_speeds_kmh=tuple(_number_list(ev, "speeds_kmh", "[evaluation]", fail)),
        eval_total_mass_kg=tuple(_number_list(ev, "total_mass_kg", "[evaluation]", fail)),
        source=Path(where).name,
    )
    if scenario.dx_m > 0.5:
        raise fail(f"[road] dx_m = {scenario.dx_m:g} must be at most 0.5 m (the default, "
                   "0.05 m, resolves 20 Hz at 3.6 km/h)")
    bandwidth = scenario.sensors.bandwidth_hz
    if bandwidth and bandwidth >= substep_hz / 2:
        raise fail(f"[sensors] bandwidth_hz = {bandwidth:g} must be 0 (off) or below half the "
                   f"{substep_hz:g} Hz substep rate")
    if duration is not None and duration * rate < 1:
        raise fail(f"[scenario] duration_s = {duration:g} is shorter than one sample")
    if length is not None:
        for ob in obstacles:
            if ob.end_m > length:
                raise fail(f"[[obstacles]] at position_m = {ob.position_m:g} ends beyond "
                           f"[road] length_m = {length:g}")
    return scenario


def _parse_speed(table: dict[str, Any], fail: Any) -> SpeedProfile:
    _no_unknown(table, {"kmh", "profile"}, "[speed]", fail)
    if ("kmh" in table) == ("profile" in table):
        raise fail("[speed] give exactly one of kmh = SPEED or profile = [[TIME_S, KMH], ...]")
    try:
        if "kmh" in table:
            value = table["kmh"]
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"kmh = {value!r} is not a number")
            return SpeedProfile.constant(float(value))
        points = []
        for i, point in enumerate(table["profile"]):
            if (not isinstance(point, list) or len(point) != 2
                    or not all(isinstance(v, int | float) and not isinstance(v, bool)
                               for v in point)):
                raise ValueError(f"profile[{i}] = {point!r} is not [time_s, km/h]")
            points.append((float(point[0]), float(point[1])))
        return SpeedProfile(tuple(points))
    except (ValueError, TypeError) as exc:
        raise fail(f"[speed] {exc}") from None


def _parse_obstacles(entries: Any, fail: Any) -> tuple[Obstacle, ...]:
    if not isinstance(entries, list):
        raise fail("obstacles must be an array of tables: [[obstacles]]")
    out: list[Obstacle] = []
    for i, entry in enumerate(entries, start=1):
        label = f"[[obstacles]] #{i}"
        if not isinstance(entry, dict):
            raise fail(f"{label} is not a table")
        _no_unknown(entry, _OBSTACLE_KEYS, label, fail)
        entry = dict(entry)
        repeat = entry.pop("repeat", 1)
        spacing = entry.pop("spacing_m", 0.0)
        if isinstance(repeat, bool) or not isinstance(repeat, int) or repeat < 1:
            raise fail(f"{label} repeat = {repeat!r} must be a whole number >= 1")
        if isinstance(spacing, bool) or not isinstance(spacing, int | float) or spacing < 0:
            raise fail(f"{label} spacing_m = {spacing!r} must be a number >= 0")
        if repeat > 1 and spacing <= 0:
            raise fail(f"{label} repeat = {repeat} needs spacing_m > 0")
        for key in ("kind", "position_m", "height_m"):
            if key not in entry:
                raise fail(f"{label} lacks {key}")
        position = entry["position_m"]
        if isinstance(position, bool) or not isinstance(position, int | float):
            raise fail(f"{label} position_m = {position!r} is not a number")
        entry.setdefault("length_m", 0.0 if entry.get("shape") in ("rect", "block")
                         and entry.get("kind") == "step" else 0.5)
        for k in range(repeat):
            try:
                ob = Obstacle(**{**entry, "position_m": entry["position_m"] + k * spacing})
            except (ValueError, TypeError) as exc:
                raise fail(f"{label}: {exc}") from None
            if ob.position_m + min(ob.stagger_m, 0.0) < 0:
                raise fail(f"{label}: position_m = {ob.position_m:g} (with stagger_m = "
                           f"{ob.stagger_m:g}) puts it before the start of the road")
            out.append(ob)
    return tuple(sorted(out, key=lambda ob: ob.position_m))


def _parse_sensors(table: dict[str, Any], fail: Any) -> SensorConfig:
    fields = {f.name: f for f in dataclasses.fields(SensorConfig)}
    _no_unknown(table, set(fields), "[sensors]", fail)
    values: dict[str, Any] = {}
    for key, value in table.items():
        default = getattr(SensorConfig(), key)
        if isinstance(default, tuple):
            if (not isinstance(value, list) or len(value) != len(default)
                    or not all(isinstance(v, int | float) and not isinstance(v, bool)
                               for v in value)):
                raise fail(f"[sensors] {key} = {value!r} must be a list of "
                           f"{len(default)} numbers")
            values[key] = tuple(float(v) for v in value)
        else:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise fail(f"[sensors] {key} = {value!r} is not a number")
            values[key] = float(value)
    config = SensorConfig(**values)
    try:
        config.validate()
    except ValueError as exc:
        raise fail(str(exc)) from None
    return config


def _table(data: dict[str, Any], name: str, fail: Any, required: bool = False) -> dict[str, Any]:
    if name not in data:
        if required:
            raise fail(f"missing table [{name}]")
        return {}
    table = data[name]
    if not isinstance(table, dict):
        raise fail(f"[{name}] must be a table")
    return table


def _no_unknown(table: dict[str, Any], allowed: set[str], label: str, fail: Any) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise fail(f"{label}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})")


def _get(
    table: dict[str, Any],
    key: str,
    kind: type,
    label: str,
    fail: Any,
    *,
    default: Any = None,
    positive: bool = False,
    nonneg: bool = False,
) -> Any:
    if key not in table:
        return default
    value = table[key]
    if kind is str:
        if not isinstance(value, str):
            raise fail(f"{label} {key} = {value!r} must be a string")
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise fail(f"{label} {key} = {value!r} is not a number")
    if kind is int and not isinstance(value, int):
        raise fail(f"{label} {key} = {value!r} must be a whole number")
    if positive and not value > 0:
        raise fail(f"{label} {key} = {value!r} must be positive")
    if nonneg and not value >= 0:
        raise fail(f"{label} {key} = {value!r} must not be negative")
    return kind(value)


def _number_list(table: dict[str, Any], key: str, label: str, fail: Any) -> list[float]:
    value = table.get(key, [])
    if not isinstance(value, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) and v > 0 for v in value
    ):
        raise fail(f"{label} {key} = {value!r} must be a list of positive numbers")
    return [float(v) for v in value]
