"""The PVS (Passive Vehicular Sensors) folder layout, sensor-to-vehicle axis maps, and a writer
of small synthetic folders in that layout.

The real dataset is never on our machines; tests and the CAN replay of PVS use folders written
by :func:`write_pvs_folder`, which follow the column names and order of the public dataset.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.units import GRAVITY_MPS2

SOURCE_RATE_HZ = 100.0
SIDES = ("left", "right")
#: Where each MPU-9250 sits on each side of the front axle.
SENSORS = ("dashboard", "above_suspension", "below_suspension")
_AXES = ("x", "y", "z")


def gps_mpu_file(side: str) -> str:
    """``dataset_gps_mpu_left.csv`` or ``dataset_gps_mpu_right.csv``."""
    if side not in SIDES:
        raise ValueError(f"side must be one of {', '.join(SIDES)}, got {side!r}")
    return f"dataset_gps_mpu_{side}.csv"


LABELS_FILE = "dataset_labels.csv"

ACC_COLUMNS = tuple(f"acc_{a}_{s}" for s in SENSORS for a in _AXES)  # m/s², gravity included
GYRO_COLUMNS = tuple(f"gyro_{a}_{s}" for s in SENSORS for a in _AXES)  # deg/s
MAG_COLUMNS = tuple(f"mag_{a}_{s}" for s in SENSORS[:2] for a in _AXES)  # µT
TEMP_COLUMNS = tuple(f"temp_{s}" for s in SENSORS)  # °C
GPS_COLUMNS = ("timestamp_gps", "latitude", "longitude", "speed")  # speed in m/s, 1 Hz, held

#: The 32 columns of ``dataset_gps_mpu_<side>.csv``, in file order.
GPS_MPU_COLUMNS: tuple[str, ...] = (
    "timestamp", *ACC_COLUMNS, *GYRO_COLUMNS, *MAG_COLUMNS, *TEMP_COLUMNS, *GPS_COLUMNS,
)

#: The 14 one-hot columns of ``dataset_labels.csv``, in file order.
LABEL_COLUMNS: tuple[str, ...] = (
    "paved_road", "unpaved_road", "dirt_road", "cobblestone_road", "asphalt_road",
    "no_speed_bump", "speed_bump_asphalt", "speed_bump_cobblestone",
    "good_road_left", "regular_road_left", "bad_road_left",
    "good_road_right", "regular_road_right", "bad_road_right",
)
BUMP_LABELS = ("speed_bump_asphalt", "speed_bump_cobblestone")


def acc_columns(sensor: str) -> tuple[str, str, str]:
    _check_sensor(sensor)
    return (f"acc_x_{sensor}", f"acc_y_{sensor}", f"acc_z_{sensor}")


def gyro_columns(sensor: str) -> tuple[str, str, str]:
    _check_sensor(sensor)
    return (f"gyro_x_{sensor}", f"gyro_y_{sensor}", f"gyro_z_{sensor}")


def _check_sensor(sensor: str) -> None:
    if sensor not in SENSORS:
        raise ValueError(f"sensor must be one of {', '.join(SENSORS)}, got {sensor!r}")


_TERM = re.compile(r"^\s*([xyz])\s*=\s*([+-]?)\s*([xyz])\s*$")


@dataclass(frozen=True)
class AxisMap:
    """Which sensor axis each vehicle axis (ISO 8855: x forward, y left, z up) is.

    ``AxisMap(x="-y", y="x", z="z")`` (text form ``"x=-y,y=x,z=z"``) means vehicle x = −sensor y,
    vehicle y = sensor x, vehicle z = sensor z. It must be a proper rotation: every sensor axis
    used once and determinant +1 (a mirror would flip the sign of every rate). The default, the
    identity, is an assumption about the mounting that the user must check.
    """

    x: str = "x"
    y: str = "y"
    z: str = "z"

    def __post_init__(self) -> None:
        for axis in _AXES:
            term = str(getattr(self, axis)).replace(" ", "")
            sign, name = (term[0], term[1:]) if term[:1] in "+-" else ("+", term)
            if name not in _AXES:
                raise ValueError(f"axis map: vehicle {axis} = {term!r} is not ±x, ±y or ±z")
            object.__setattr__(self, axis, ("-" if sign == "-" else "") + name)
        used = [getattr(self, a).lstrip("-") for a in _AXES]
        if sorted(used) != list(_AXES):
            raise ValueError(f"axis map {self}: each sensor axis must be used exactly once")
        if round(float(np.linalg.det(self.matrix))) != 1:
            raise ValueError(f"axis map {self}: determinant is -1 (a mirror, not a rotation); "
                             "negate one axis")

    @classmethod
    def parse(cls, text: str) -> AxisMap:
        """Parse ``"x=-y,y=x,z=z"``; raises ValueError naming the bad part."""
        terms: dict[str, str] = {}
        for part in text.split(","):
            m = _TERM.match(part)
            if not m:
                raise ValueError(f"axis map {text!r}: {part.strip()!r} is not like 'x=-y'")
            if m[1] in terms:
                raise ValueError(f"axis map {text!r}: vehicle {m[1]} given twice")
            terms[m[1]] = m[2] + m[3]
        missing = [a for a in _AXES if a not in terms]
        if missing:
            raise ValueError(f"axis map {text!r}: vehicle {', '.join(missing)} not given")
        return cls(**terms)

    @property
    def matrix(self) -> np.ndarray:
        """R with ``v_vehicle = R @ v_sensor``."""
        r = np.zeros((3, 3))
        for i, axis in enumerate(_AXES):
            term = getattr(self, axis)
            r[i, _AXES.index(term.lstrip("-"))] = -1.0 if term.startswith("-") else 1.0
        return r

    def to_vehicle(self, sensor_xyz: np.ndarray) -> np.ndarray:
        """(N, 3) sensor-axis vectors → vehicle axes."""
        return sensor_xyz @ self.matrix.T

    def to_sensor(self, vehicle_xyz: np.ndarray) -> np.ndarray:
        """(N, 3) vehicle-axis vectors → sensor axes (the inverse, R is orthogonal)."""
        return vehicle_xyz @ self.matrix

    def __str__(self) -> str:
        return f"x={self.x},y={self.y},z={self.z}"


#: The default axis map: sensor axes taken as vehicle axes (check it against the mounting).
IDENTITY = AxisMap()


@dataclass(frozen=True)
class SyntheticBump:
    """A speed bump for :func:`write_pvs_folder`: a labelled interval and its shock."""

    time_s: float
    kind: str = "speed_bump_asphalt"
    duration_s: float = 1.0
    peak_mps2: float = 4.0  # peak vertical acceleration at the dashboard


#: Unix time of the synthetic drives' first sample (2019-12-27 12:00:00 UTC, when PVS was
#: recorded).
DEFAULT_START_EPOCH_S = 1577448000.0
# Per-position shock response: (body-mode frequency Hz, damping ratio, gain vs. dashboard).
_RESPONSE = {"dashboard": (1.6, 0.3, 1.0), "above_suspension": (1.6, 0.3, 1.2),
             "below_suspension": (12.0, 0.2, 3.0)}
_NOISE_MPS2 = {"dashboard": 0.03, "above_suspension": 0.05, "below_suspension": 0.2}
_FIELD_UT = np.array([18.0, -4.0, -31.0])  # Earth field in vehicle axes, roughly Florianópolis


def write_pvs_folder(
    path: str | Path,
    *,
    duration_s: float,
    seed: int,
    bumps: Sequence[SyntheticBump] | None = None,
    speed_mps: float | Sequence[float] = 10.0,
    mounting: AxisMap | str = IDENTITY,
    noise: bool = True,
    add_accel_mps2: np.ndarray | None = None,
    add_rate_degps: np.ndarray | None = None,
    gps_first_fix_row: int = 37,
    start_epoch_s: float = DEFAULT_START_EPOCH_S,
) -> Path:
    """Write ``dataset_gps_mpu_left.csv``, ``_right.csv`` and ``dataset_labels.csv`` under
    ``path`` (created) and return it; the same arguments give the same bytes.

    Rows are 100 Hz with 2-decimal Unix timestamps. Signals are made in vehicle axes and written
    in sensor axes through ``mounting`` (the map :func:`hil.pvs.load_pvs` needs to undo it), so
    an identity mounting reads +9.81 on acc_z at rest. ``bumps`` default to an asphalt bump at
    30 % and a cobblestone one at 70 % of the drive. ``speed_mps`` is one value for the whole
    drive or one per 1 Hz GPS fix (the last is held); the speed column holds each fix until the
    next one, which arrives every 100 rows from ``gps_first_fix_row``. ``add_accel_mps2`` and
    ``add_rate_degps`` ((rows, 3), vehicle axes) are added to every sensor, e.g. a test tone.
    """
    mounting = AxisMap.parse(mounting) if isinstance(mounting, str) else mounting
    n = round(duration_s * SOURCE_RATE_HZ)
    if n < 2:
        raise ValueError(f"duration_s={duration_s} gives fewer than 2 rows")
    if bumps is None:
        bumps = (SyntheticBump(0.3 * duration_s), SyntheticBump(0.7 * duration_s,
                                                                "speed_bump_cobblestone"))
    t_s = np.arange(n) / SOURCE_RATE_HZ
    timestamps = np.round(start_epoch_s + t_s, 2)
    gps = _gps_columns(n, timestamps, speed_mps, gps_first_fix_row)
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    for side in SIDES:
        side_rng = np.random.default_rng([seed, SIDES.index(side)])
        columns = _sensor_columns(t_s, bumps, mounting, noise, side_rng,
                                  add_accel_mps2, add_rate_degps)
        table = np.column_stack([timestamps, *columns, gps])
        _write_csv(path / gps_mpu_file(side), GPS_MPU_COLUMNS, table, _GPS_MPU_FORMATS)
    _write_csv(path / LABELS_FILE, LABEL_COLUMNS, _labels(n, bumps), ["%d"] * len(LABEL_COLUMNS))
    return path


_GPS_MPU_FORMATS = (["%.2f"] + ["%.6f"] * 18 + ["%.4f"] * 6 + ["%.2f"] * 3
                    + ["%.0f", "%.7f", "%.7f", "%.3f"])


def _sensor_columns(t_s: np.ndarray, bumps: Sequence[SyntheticBump], mounting: AxisMap,
                    noise: bool, rng: np.random.Generator, add_accel: np.ndarray | None,
                    add_rate: np.ndarray | None) -> list[np.ndarray]:
    """acc (3 sensors × 3), gyro (3 × 3), mag (2 × 3), temp (3) columns, in file order."""
    n = len(t_s)
    acc, gyro, mag, temp = [], [], [], []
    for sensor in SENSORS:
        freq_hz, zeta, gain = _RESPONSE[sensor]
        shock = np.zeros(n)
        for bump in bumps:
            shock += bump.peak_mps2 * gain * _damped_pulse(t_s - bump.time_s, freq_hz, zeta)
        a = np.zeros((n, 3))
        a[:, 2] = GRAVITY_MPS2 + shock
        w = np.zeros((n, 3))
        # Pitch rate follows the heave shock (nose rises over the bump: negative about +y).
        w[:, 1] = -2.0 * shock
        if noise:
            a += rng.normal(0.0, _NOISE_MPS2[sensor], (n, 3))
            w += rng.normal(0.0, 0.3, (n, 3)) + np.array([0.4, -0.2, 0.1])  # gyro bias, deg/s
        if add_accel is not None:
            a += add_accel
        if add_rate is not None:
            w += add_rate
        acc.append(mounting.to_sensor(a))
        gyro.append(mounting.to_sensor(w))
        if sensor != "below_suspension":
            m = np.tile(_FIELD_UT, (n, 1)) + (rng.normal(0.0, 0.5, (n, 3)) if noise else 0.0)
            mag.append(mounting.to_sensor(m))
        temp.append(np.full(n, 31.0 + SENSORS.index(sensor)) + 0.002 * t_s)
    return [*np.hstack(acc).T, *np.hstack(gyro).T, *np.hstack(mag).T, *temp]


def _damped_pulse(t_s: np.ndarray, freq_hz: float, zeta: float) -> np.ndarray:
    """Unit-peak acceleration pulse from t = 0 (zero before) whose integral is zero.

    It is the derivative of a damped sine velocity, so the body ends at rest: a bump leaves
    no net velocity, and the record's mean acceleration stays gravity.
    """
    a = zeta * 2 * np.pi * freq_hz
    b = 2 * np.pi * freq_hz * np.sqrt(1 - zeta**2)
    after_s = np.maximum(t_s, 0.0)
    out = np.exp(-a * after_s) * (np.cos(b * after_s) - a / b * np.sin(b * after_s))
    return np.where(t_s >= 0, out, 0.0)


def _gps_columns(n: int, timestamps: np.ndarray, speed_mps: float | Sequence[float],
                 first_fix_row: int) -> np.ndarray:
    """timestamp_gps, latitude, longitude, speed: each fix held until the next (every 100 rows)."""
    fix_rows = np.arange(first_fix_row % 100, n, 100)
    fix_of_row = np.clip(np.searchsorted(fix_rows, np.arange(n), side="right") - 1, 0, None)
    fix_speeds = np.atleast_1d(np.asarray(speed_mps, dtype=float))
    per_fix = fix_speeds[np.minimum(np.arange(len(fix_rows)), len(fix_speeds) - 1)]
    speed = per_fix[fix_of_row]
    fix_time = np.floor(timestamps[fix_rows])[fix_of_row]
    north_m = np.cumsum(per_fix)[fix_of_row]  # heading north, 1 s between fixes
    lat = -27.6 + north_m / 111_320.0
    lon = np.full(n, -48.52)
    return np.column_stack([fix_time, lat, lon, speed])


def _labels(n: int, bumps: Sequence[SyntheticBump]) -> np.ndarray:
    cols = {name: np.zeros(n, dtype=np.int64) for name in LABEL_COLUMNS}
    for name in ("paved_road", "asphalt_road", "no_speed_bump", "good_road_left",
                 "good_road_right"):
        cols[name][:] = 1
    for bump in bumps:
        if bump.kind not in BUMP_LABELS:
            raise ValueError(f"bump kind must be one of {', '.join(BUMP_LABELS)}, "
                             f"got {bump.kind!r}")
        start = max(0, round(bump.time_s * SOURCE_RATE_HZ))
        stop = min(n, start + max(1, round(bump.duration_s * SOURCE_RATE_HZ)))
        cols[bump.kind][start:stop] = 1
        cols["no_speed_bump"][start:stop] = 0
    return np.column_stack([cols[name] for name in LABEL_COLUMNS])


def _write_csv(path: Path, header: Sequence[str], table: np.ndarray,
               formats: Sequence[str]) -> None:
    line = ",".join(formats) + "\n"
    with open(path, "w", newline="") as fh:
        fh.write(",".join(header) + "\n")
        fh.writelines(line % tuple(row) for row in table.tolist())
