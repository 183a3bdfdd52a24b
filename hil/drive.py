"""One recorded or simulated drive at a fixed sample rate, in vehicle axes.

Everything downstream (targets, datasets, CAN replay, evaluation) consumes a
:class:`DriveRecord`, whether it came from the simulator or from a PVS folder.

Axes follow ISO 8855: x forward, y left, z up. Roll is positive about +x (left
side up), pitch positive about +y (nose down). Wheel order is FL, FR, RL, RR.

Files are ``.npz`` archives written byte-for-byte deterministically (fixed zip
timestamps, sorted entries), so the same simulation seed gives the same bytes.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from hil.errors import InputFileError

FORMAT_VERSION = 1
WHEELS = ("FL", "FR", "RL", "RR")
#: The three vibration modes the model predicts, in channel order.
MODES = ("heave", "pitch", "roll")

_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


@dataclass(frozen=True)
class DriveEvent:
    """A road feature crossed during the drive (for phase-lead evaluation).

    ``time_s`` is when the front axle reaches the feature's start; PVS labels give
    the start of a labelled interval instead.
    """

    time_s: float
    kind: str  # "bump", "pothole", "step", "speed_bump_asphalt", ...
    side: str  # "both", "left", "right"
    height_m: float = float("nan")
    duration_s: float = 0.0
    axle: str = "front"  # "front", "rear", or "unknown" (PVS labels)


@dataclass
class DriveRecord:
    """A drive sampled at ``sample_rate_hz``; every array has ``len(time_s)`` rows."""

    sample_rate_hz: float
    time_s: np.ndarray  # (N,) float64, starts at 0
    #: Accelerometer specific force, gravity included (+9.81 on z at rest), in vehicle axes:
    #: the simulator's IMU is mounted aligned, a PVS IMU is mapped through its axis map.
    imu_accel_mps2: np.ndarray  # (N, 3)
    #: Gyro angular rate, vehicle axes.
    imu_rate_radps: np.ndarray  # (N, 3)
    wheel_speed_mps: np.ndarray  # (N, 4) FL, FR, RL, RR
    vehicle_speed_mps: np.ndarray  # (N,)
    #: The body's heave acceleration (gravity removed), pitch rate and roll rate as well as the
    #: record knows them: simulator truth at the sprung CoM; for PVS, the mapped dashboard IMU.
    #: The targets are computed from these.
    heave_accel_mps2: np.ndarray  # (N,)
    pitch_rate_radps: np.ndarray  # (N,)
    roll_rate_radps: np.ndarray  # (N,)
    events: list[DriveEvent] = field(default_factory=list)
    #: Source-specific channels (simulator: road heights, suspension travel, tyre loads;
    #: PVS: labels), each an array with N rows.
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    #: Provenance: source, scenario, vehicle parameters, seed, how derived signals were made.
    meta: dict[str, Any] = field(default_factory=dict)

    _CORE: ClassVar[tuple[str, ...]] = (
        "time_s",
        "imu_accel_mps2",
        "imu_rate_radps",
        "wheel_speed_mps",
        "vehicle_speed_mps",
        "heave_accel_mps2",
        "pitch_rate_radps",
        "roll_rate_radps",
    )
    _SHAPES: ClassVar[dict[str, tuple[int, ...]]] = {
        "imu_accel_mps2": (3,),
        "imu_rate_radps": (3,),
        "wheel_speed_mps": (4,),
    }

    def __post_init__(self) -> None:
        n = len(self.time_s)
        for name in self._CORE:
            arr = getattr(self, name)
            want = (n, *self._SHAPES.get(name, ()))
            if arr.shape != want:
                raise ValueError(f"DriveRecord.{name} has shape {arr.shape}, expected {want}")
        for name, arr in self.extras.items():
            if len(arr) != n:
                raise ValueError(f"DriveRecord.extras[{name!r}] has {len(arr)} rows, expected {n}")

    @property
    def n_samples(self) -> int:
        return len(self.time_s)

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.sample_rate_hz

    def modes(self) -> np.ndarray:
        """The model channels stacked as (3, N): heave [m/s²], pitch rate, roll rate [rad/s]."""
        return np.stack([self.heave_accel_mps2, self.pitch_rate_radps, self.roll_rate_radps])

    def save(self, path: str | Path) -> Path:
        """Write the record; identical records give identical bytes."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {name: getattr(self, name) for name in self._CORE}
        for name, arr in self.extras.items():
            arrays[f"extras/{name}"] = arr
        header = {
            "format_version": FORMAT_VERSION,
            "sample_rate_hz": self.sample_rate_hz,
            "events": [e.__dict__ for e in self.events],
            "meta": self.meta,
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            _write_entry(zf, "header.json", json.dumps(header, sort_keys=True, indent=1).encode())
            for name in sorted(arrays):
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.ascontiguousarray(arrays[name]))
                _write_entry(zf, f"{name}.npy", buf.getvalue())
        tmp.replace(path)
        return path


def _write_entry(zf: zipfile.ZipFile, name: str, data: bytes) -> None:
    info = zipfile.ZipInfo(name, date_time=_ZIP_EPOCH)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    zf.writestr(info, data)


def load_drive(path: str | Path) -> DriveRecord:
    """Read a record written by :meth:`DriveRecord.save`; errors name the file."""
    path = Path(path)
    try:
        zf = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise InputFileError(f"{path}: no such drive record") from None
    except (zipfile.BadZipFile, OSError) as exc:
        raise InputFileError(f"{path}: not a drive record ({exc})") from None
    with zf:
        names = set(zf.namelist())
        if "header.json" not in names:
            raise InputFileError(f"{path}: not a drive record (no header.json)")
        header = json.loads(zf.read("header.json"))
        version = header.get("format_version")
        if version != FORMAT_VERSION:
            raise InputFileError(
                f"{path}: drive record format {version}, this tool reads {FORMAT_VERSION}"
            )
        arrays: dict[str, np.ndarray] = {}
        for name in names - {"header.json"}:
            with zf.open(name) as fh:
                arrays[name.removesuffix(".npy")] = np.lib.format.read_array(
                    fh, allow_pickle=False
                )
    missing = [n for n in DriveRecord._CORE if n not in arrays]
    if missing:
        raise InputFileError(f"{path}: drive record lacks {', '.join(missing)}")
    extras = {k.removeprefix("extras/"): v for k, v in arrays.items() if k.startswith("extras/")}
    try:
        return DriveRecord(
            sample_rate_hz=float(header["sample_rate_hz"]),
            **{n: arrays[n] for n in DriveRecord._CORE},
            events=[DriveEvent(**e) for e in header.get("events", [])],
            extras=extras,
            meta=header.get("meta", {}),
        )
    except (ValueError, TypeError, KeyError) as exc:
        raise InputFileError(f"{path}: inconsistent drive record ({exc})") from None
