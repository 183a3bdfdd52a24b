"""Vehicle parameter sets: TOML files in ``hil/sim/vehicles/`` (or any path).

A file describes the empty vehicle plus a payload block; :func:`load_vehicle` turns
it into the :class:`VehicleParams` of one loading case (total mass), computing the
sprung centre of mass and inertias by the parallel-axis theorem. Springs and tyres do
not change with load, so a heavier vehicle rides lower in frequency, as a real one does.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from hil.errors import InputFileError
from hil.sim.packaged import builtin_names, resolve
from hil.tomlfile import read_toml
from hil.units import GRAVITY_MPS2

_SCHEMA: dict[str, tuple[str, ...]] = {
    "geometry": ("wheelbase_m", "track_front_m", "track_rear_m"),
    "curb": (
        "sprung_mass_kg",
        "cg_behind_front_axle_m",
        "cg_height_m",
        "pitch_inertia_kgm2",
        "roll_inertia_kgm2",
    ),
    "payload": (
        "nominal_kg",
        "centre_behind_front_axle_m",
        "centre_height_m",
        "length_m",
        "width_m",
        "height_m",
    ),
    "suspension": (
        "spring_front_n_per_m",
        "spring_rear_n_per_m",
        "damper_front_ns_per_m",
        "damper_rear_ns_per_m",
        "anti_roll_front_nm_per_rad",
        "anti_roll_rear_nm_per_rad",
        "bump_stop_clearance_m",
        "rebound_clearance_m",
        "bump_stop_n_per_m",
    ),
    "tyres": (
        "unsprung_front_kg",
        "unsprung_rear_kg",
        "stiffness_front_n_per_m",
        "stiffness_rear_n_per_m",
        "damping_front_ns_per_m",
        "damping_rear_ns_per_m",
        "rolling_radius_m",
    ),
}
# Values that may be zero; every other number must be strictly positive.
_MAY_BE_ZERO = {
    "anti_roll_front_nm_per_rad",
    "anti_roll_rear_nm_per_rad",
    "damping_front_ns_per_m",
    "damping_rear_ns_per_m",
    "damper_front_ns_per_m",
    "damper_rear_ns_per_m",
    "nominal_kg",
}


@dataclass(frozen=True)
class VehicleParams:
    """One vehicle in one loading case. Per-corner tuples are ordered FL, FR, RL, RR.

    Corner positions are relative to the sprung centre of mass: ``corner_x_m`` positive
    forward, ``corner_y_m`` positive left.
    """

    name: str
    total_mass_kg: float
    payload_kg: float
    wheelbase_m: float
    track_front_m: float
    track_rear_m: float
    sprung_mass_kg: float
    #: Sprung CoM behind the front axle and above the ground (ride height of the empty car).
    cg_behind_front_axle_m: float
    cg_height_m: float
    #: Whole-vehicle CoM height (sprung plus unsprung), the figure spec sheets quote.
    vehicle_cg_height_m: float
    pitch_inertia_kgm2: float
    roll_inertia_kgm2: float
    spring_n_per_m: tuple[float, float, float, float]
    damper_ns_per_m: tuple[float, float, float, float]
    anti_roll_front_nm_per_rad: float
    anti_roll_rear_nm_per_rad: float
    #: Travel to the bump stop / rebound stop from the static position of this loading case.
    bump_stop_clearance_m: tuple[float, float, float, float]
    rebound_clearance_m: tuple[float, float, float, float]
    bump_stop_n_per_m: float
    unsprung_mass_kg: tuple[float, float, float, float]
    tyre_stiffness_n_per_m: tuple[float, float, float, float]
    tyre_damping_ns_per_m: tuple[float, float, float, float]
    rolling_radius_m: float

    @property
    def corner_x_m(self) -> tuple[float, float, float, float]:
        a = self.cg_behind_front_axle_m
        b = self.wheelbase_m - a
        return (a, a, -b, -b)

    @property
    def corner_y_m(self) -> tuple[float, float, float, float]:
        tf, tr = self.track_front_m / 2, self.track_rear_m / 2
        return (tf, -tf, tr, -tr)

    def static_spring_load_n(self) -> tuple[float, float, float, float]:
        """Sprung weight carried by each corner's spring at rest."""
        a = self.cg_behind_front_axle_m
        front = self.sprung_mass_kg * GRAVITY_MPS2 * (self.wheelbase_m - a) / self.wheelbase_m
        rear = self.sprung_mass_kg * GRAVITY_MPS2 - front
        return (front / 2, front / 2, rear / 2, rear / 2)

    def static_tyre_load_n(self) -> tuple[float, float, float, float]:
        springs = self.static_spring_load_n()
        return tuple(  # type: ignore[return-value]
            s + m * GRAVITY_MPS2 for s, m in zip(springs, self.unsprung_mass_kg, strict=True)
        )

    def ride_frequencies_hz(self) -> tuple[float, float, float, float]:
        """Uncoupled per-corner estimates: body (front, rear) and wheel hop (front, rear)."""
        springs = self.static_spring_load_n()
        out = []
        for i in (0, 2):
            ks, kt = self.spring_n_per_m[i], self.tyre_stiffness_n_per_m[i]
            m_corner = springs[i] / GRAVITY_MPS2
            out.append(math.sqrt(ks * kt / (ks + kt) / m_corner) / (2 * math.pi))
        for i in (0, 2):
            ks, kt = self.spring_n_per_m[i], self.tyre_stiffness_n_per_m[i]
            out.append(math.sqrt((ks + kt) / self.unsprung_mass_kg[i]) / (2 * math.pi))
        return tuple(out)  # type: ignore[return-value]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def builtin_vehicles() -> list[str]:
    """Names of the parameter sets shipped in ``hil/sim/vehicles``."""
    return builtin_names("vehicles")


def vehicle_path(name_or_path: str | Path) -> Path:
    """A built-in name (``lcf_van``) or a path to a TOML file."""
    return resolve(name_or_path, "vehicles", "vehicle")


def read_vehicle_file(name_or_path: str | Path) -> dict[str, Any]:
    path = vehicle_path(name_or_path)
    data = read_toml(path, "vehicle file")
    for section, keys in _SCHEMA.items():
        table = data.get(section)
        if not isinstance(table, dict):
            raise InputFileError(f"{path}: missing table [{section}]")
        for key in keys:
            if key not in table:
                raise InputFileError(f"{path}: [{section}] lacks {key}")
            value = table[key]
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InputFileError(f"{path}: [{section}] {key} = {value!r} is not a number")
            if value < 0 or (value == 0 and key not in _MAY_BE_ZERO) or not math.isfinite(value):
                raise InputFileError(f"{path}: [{section}] {key} = {value!r} must be positive")
        unknown = set(table) - set(keys)
        if unknown:
            raise InputFileError(
                f"{path}: [{section}] has unknown keys {', '.join(sorted(unknown))}"
            )
    data.setdefault("name", path.stem)
    data["_path"] = str(path)
    return data


def load_vehicle(
    name_or_path: str | Path = "lcf_van",
    *,
    total_mass_kg: float | None = None,
    payload_kg: float | None = None,
) -> VehicleParams:
    """The vehicle with a payload giving ``total_mass_kg`` (or an explicit ``payload_kg``;
    neither: the file's nominal payload)."""
    raw = read_vehicle_file(name_or_path)
    geo, curb, load = raw["geometry"], raw["curb"], raw["payload"]
    sus, tyre = raw["suspension"], raw["tyres"]
    m_unsprung = (tyre["unsprung_front_kg"],) * 2 + (tyre["unsprung_rear_kg"],) * 2
    curb_total = curb["sprung_mass_kg"] + sum(m_unsprung)
    if total_mass_kg is not None and payload_kg is not None:
        raise ValueError("give total_mass_kg or payload_kg, not both")
    if total_mass_kg is not None:
        payload = total_mass_kg - curb_total
        if payload < 0:
            raise InputFileError(
                f"{raw['_path']}: total mass {total_mass_kg:g} kg is below the empty vehicle "
                f"({curb_total:g} kg)"
            )
    else:
        payload = load["nominal_kg"] if payload_kg is None else payload_kg
        if payload < 0:
            raise InputFileError(f"{raw['_path']}: payload {payload:g} kg must not be negative")

    m0, mp = curb["sprung_mass_kg"], payload
    ms = m0 + mp
    x0, z0 = curb["cg_behind_front_axle_m"], curb["cg_height_m"]
    xp, zp = load["centre_behind_front_axle_m"], load["centre_height_m"]
    x_cg = (m0 * x0 + mp * xp) / ms
    z_cg = (m0 * z0 + mp * zp) / ms
    lx, ly, lz = load["length_m"], load["width_m"], load["height_m"]
    iyy = (
        curb["pitch_inertia_kgm2"] + m0 * ((x0 - x_cg) ** 2 + (z0 - z_cg) ** 2)
        + mp * (lx**2 + lz**2) / 12 + mp * ((xp - x_cg) ** 2 + (zp - z_cg) ** 2)
    )
    ixx = (
        curb["roll_inertia_kgm2"] + m0 * (z0 - z_cg) ** 2
        + mp * (ly**2 + lz**2) / 12 + mp * (zp - z_cg) ** 2
    )
    wheelbase = geo["wheelbase_m"]
    if not 0 < xp < geo["wheelbase_m"]:
        raise InputFileError(f"{raw['_path']}: [payload] centre_behind_front_axle_m = {xp:g} "
                             f"lies outside the {geo['wheelbase_m']:g} m wheelbase")
    if not 0 < x_cg < wheelbase:
        raise InputFileError(f"{raw['_path']}: sprung centre of mass lies outside the wheelbase")
    wheel_radius = tyre["rolling_radius_m"]
    vehicle_cg = (ms * z_cg + sum(m_unsprung) * wheel_radius) / (ms + sum(m_unsprung))

    springs = (sus["spring_front_n_per_m"],) * 2 + (sus["spring_rear_n_per_m"],) * 2

    def corner_spring_load(m: float, x: float) -> tuple[float, ...]:
        front = m * GRAVITY_MPS2 * (wheelbase - x) / wheelbase / 2
        rear = m * GRAVITY_MPS2 / 2 - front
        return (front, front, rear, rear)

    # The spring sags by the extra load over the empty vehicle: less travel to the bump
    # stop, more to the rebound stop.
    sag = [
        (loaded - empty) / k
        for loaded, empty, k in zip(
            corner_spring_load(ms, x_cg), corner_spring_load(m0, x0), springs, strict=True
        )
    ]
    worst = max(range(4), key=lambda i: sag[i])
    if sag[worst] >= sus["bump_stop_clearance_m"]:
        raise InputFileError(
            f"{raw['_path']}: a payload of {mp:g} kg (total {ms + sum(m_unsprung):g} kg) "
            f"sags the {('FL', 'FR', 'RL', 'RR')[worst]} spring {sag[worst] * 100:.1f} cm, onto "
            f"its bump stop ({sus['bump_stop_clearance_m'] * 100:.1f} cm of travel): the "
            f"vehicle cannot carry it"
        )
    bump = tuple(sus["bump_stop_clearance_m"] - s for s in sag)
    rebound = tuple(sus["rebound_clearance_m"] + s for s in sag)

    return VehicleParams(
        name=str(raw["name"]),
        total_mass_kg=ms + sum(m_unsprung),
        payload_kg=mp,
        wheelbase_m=wheelbase,
        track_front_m=geo["track_front_m"],
        track_rear_m=geo["track_rear_m"],
        sprung_mass_kg=ms,
        cg_behind_front_axle_m=x_cg,
        cg_height_m=z_cg,
        vehicle_cg_height_m=vehicle_cg,
        pitch_inertia_kgm2=iyy,
        roll_inertia_kgm2=ixx,
        spring_n_per_m=springs,  # type: ignore[arg-type]
        damper_ns_per_m=(sus["damper_front_ns_per_m"],) * 2 + (sus["damper_rear_ns_per_m"],) * 2,
        anti_roll_front_nm_per_rad=sus["anti_roll_front_nm_per_rad"],
        anti_roll_rear_nm_per_rad=sus["anti_roll_rear_nm_per_rad"],
        bump_stop_clearance_m=bump,  # type: ignore[arg-type]
        rebound_clearance_m=rebound,  # type: ignore[arg-type]
        bump_stop_n_per_m=sus["bump_stop_n_per_m"],
        unsprung_mass_kg=m_unsprung,  # type: ignore[arg-type]
        tyre_stiffness_n_per_m=(tyre["stiffness_front_n_per_m"],) * 2
        + (tyre["stiffness_rear_n_per_m"],) * 2,
        tyre_damping_ns_per_m=(tyre["damping_front_ns_per_m"],) * 2
        + (tyre["damping_rear_ns_per_m"],) * 2,
        rolling_radius_m=wheel_radius,
    )
