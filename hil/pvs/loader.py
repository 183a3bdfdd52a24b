"""Load one side of a PVS folder into a 500 Hz :class:`~hil.drive.DriveRecord`.

Reads ``dataset_gps_mpu_<side>.csv`` and ``dataset_labels.csv``; see ``docs/pvs.md`` for the
choices (axis map, gravity window, resampling filter, timestamp and truncated-line rules).
Every malformed input raises :class:`~hil.errors.InputFileError` naming the file and the line
(1-based, header = line 1).
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.signal import resample_poly

from hil.drive import DriveEvent, DriveRecord
from hil.errors import InputFileError
from hil.pvs.layout import (
    BUMP_LABELS,
    IDENTITY,
    LABEL_COLUMNS,
    LABELS_FILE,
    SOURCE_RATE_HZ,
    AxisMap,
    acc_columns,
    gps_mpu_file,
    gyro_columns,
)

#: Default moving-mean window for the gravity estimate (see docs/pvs.md).
GRAVITY_WINDOW_S = 4.0
#: Default largest accepted step between consecutive timestamps: 3.5 sample periods.
MAX_STEP_S = 0.035
RESAMPLE_METHOD = (
    "scipy.signal.resample_poly, Kaiser-window FIR (beta 5, 101 taps at the output rate), "
    "cut-off 50 Hz (-6 dB; flat within 0.05 dB to 40 Hz, >= 55 dB down from 60 Hz), which "
    "removes the images of the 100 Hz sampling above 50 Hz; linear trend padding at the ends"
)


@dataclass
class _Table:
    """A CSV file split into fields; ``rows[i]`` is line ``i + 2``."""

    path: Path
    header: list[str]
    rows: list[list[str]]
    dropped_line: int | None = None  # a truncated final line that was dropped

    def line(self, row: int) -> int:
        return row + 2

    def require(self, names: tuple[str, ...]) -> None:
        missing = [n for n in names if n not in self.header]
        if missing:
            raise InputFileError(f"{self.path}: line 1 (header) lacks column(s) "
                                 f"{', '.join(missing)}")

    def column(self, name: str) -> np.ndarray:
        """The column as float64; non-numeric, empty, NaN or infinite cells are errors."""
        idx = self.header.index(name)
        cells = [r[idx] for r in self.rows]
        try:
            values = np.array(cells, dtype=np.float64)
        except ValueError:
            values = self._parse_slowly(name, cells)
        bad = np.flatnonzero(~np.isfinite(values))
        if len(bad):
            raise InputFileError(
                f"{self.path}: line {self.line(bad[0])}: column {name} is empty or not finite "
                f"({cells[bad[0]].strip() or 'empty'!r}; {len(bad)} such cell(s) in the column)")
        return values

    def _parse_slowly(self, name: str, cells: list[str]) -> np.ndarray:
        values = np.empty(len(cells))
        for i, cell in enumerate(cells):
            if not cell.strip():
                values[i] = np.nan
                continue
            try:
                values[i] = float(cell)
            except ValueError:
                raise InputFileError(f"{self.path}: line {self.line(i)}: column {name}: "
                                     f"{cell.strip()!r} is not a number") from None
        return values

    def drop_last(self) -> None:
        self.rows.pop()


def _read_table(path: Path, required: tuple[str, ...]) -> _Table:
    """Split a CSV into fields; a short final line is dropped (recorded), any other is an error.

    The header is checked for ``required`` first, so a missing column is named as such rather
    than reported as a field-count mismatch on line 2.
    """
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputFileError(f"{path}: no such file (a PVS folder holds {path.name})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"{path}: cannot read ({exc})") from None
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise InputFileError(f"{path}: empty file (line 1 should be the header)")
    header = [h.strip().strip('"') for h in lines[0].split(",")]
    rows = [line.split(",") for line in lines[1:]]
    if not rows:
        raise InputFileError(f"{path}: no data rows after the header (line 1)")
    table = _Table(path, header, rows)
    table.require(required)
    width = len(header)
    bad = [i for i, r in enumerate(rows) if len(r) != width]
    if bad == [len(rows) - 1] and len(rows[-1]) < width and len(rows) > 1:
        table.dropped_line = table.line(bad[0])
        table.drop_last()
    elif bad:
        i = bad[0]
        if len(rows[i]) > width:
            where = "more fields than the header"
        elif i == len(rows) - 1:
            where = "the only data line is truncated"
        else:
            where = "a short line before the end of the file: truncated or malformed"
        raise InputFileError(f"{path}: line {table.line(i)} has {len(rows[i])} field(s), the "
                             f"header (line 1) has {width} ({where})")
    return table


def _reconcile_rows(gps: _Table, labels: _Table, warnings: list[str]) -> None:
    """Label rows pair with sample rows; a dropped truncated line may leave one extra row."""
    for short, other in ((gps, labels), (labels, gps)):
        if short.dropped_line is not None:
            warnings.append(f"{short.path.name}: dropped truncated final line "
                            f"{short.dropped_line}")
            if len(other.rows) == len(short.rows) + 1:
                warnings.append(f"{other.path.name}: ignored line {other.line(len(other.rows) - 1)}"
                                f" (its partner in {short.path.name} was truncated)")
                other.drop_last()
    n_gps, n_lab = len(gps.rows), len(labels.rows)
    if n_gps != n_lab:
        longer, shorter = (gps, labels) if n_gps > n_lab else (labels, gps)
        raise InputFileError(
            f"{labels.path}: {n_lab} data row(s) but {gps.path.name} has {n_gps}; line "
            f"{longer.line(len(shorter.rows))} of {longer.path.name} has no partner in "
            f"{shorter.path.name} (the files must have one label row per sample)")


def _check_timestamps(table: _Table, ts: np.ndarray, max_step_s: float) -> dict[str, float]:
    """Timestamps must increase strictly with no gap over ``max_step_s``; returns jitter stats."""
    step = np.diff(ts)
    back = np.flatnonzero(step <= 0)
    if len(back):
        i = back[0]
        raise InputFileError(
            f"{table.path}: line {table.line(i + 1)}: timestamp {ts[i + 1]:.2f} is not after "
            f"line {table.line(i)}'s {ts[i]:.2f} (timestamps must increase strictly)")
    gaps = np.flatnonzero(step > max_step_s)
    if len(gaps):
        i = gaps[0]
        raise InputFileError(
            f"{table.path}: line {table.line(i + 1)}: timestamp jumps {step[i]:.2f} s after line "
            f"{table.line(i)} (more than {max_step_s:g} s: samples are missing; "
            f"{len(gaps)} such gap(s))")
    nominal_s = 1.0 / SOURCE_RATE_HZ
    offset = ts - ts[0] - np.arange(len(ts)) * nominal_s
    span_s = float(ts[-1] - ts[0])
    return {
        "step_min_s": round(float(step.min()), 6) if len(step) else nominal_s,
        "step_max_s": round(float(step.max()), 6) if len(step) else nominal_s,
        "step_rms_error_s": round(float(np.sqrt(np.mean((step - nominal_s) ** 2))), 6)
        if len(step) else 0.0,
        "max_offset_from_grid_s": round(float(np.abs(offset).max()), 6),
        "effective_rate_hz": round((len(ts) - 1) / span_s, 4) if span_s > 0 else SOURCE_RATE_HZ,
    }


def _rate_ratio(rate_hz: float) -> tuple[int, int]:
    ratio = Fraction(rate_hz / SOURCE_RATE_HZ).limit_denominator(100)
    if ratio <= 0 or abs(float(ratio) * SOURCE_RATE_HZ - rate_hz) > 1e-9 * rate_hz:
        raise ValueError(f"rate_hz={rate_hz} is not a simple ratio of {SOURCE_RATE_HZ:g} Hz")
    return ratio.numerator, ratio.denominator


def _resample(x: np.ndarray, up: int, down: int) -> np.ndarray:
    """Polyphase FIR resampling of (N, 3) columns, each about its own mean.

    The filter's finite stopband would let the 9.81 m/s² of gravity leak as a ripple of about
    0.006 m/s² at 100 Hz and its harmonics; filtering the deviation from the mean and adding
    the mean back keeps DC exact. ``padtype="line"`` extends the ends linearly, not with zeros.
    """
    mean = x.mean(axis=0)
    return resample_poly(x - mean, up, down, axis=0, padtype="line") + mean


def _fix_speed(gps_time: np.ndarray, speed: np.ndarray, t_out_s: np.ndarray) -> np.ndarray:
    """Linear interpolation of GPS speed between the rows where each 1 Hz fix first appears.

    Holding the fix (as the file does) is a staircase that lags by up to a second; a new fix is
    recognised by a change of ``timestamp_gps`` or ``speed``. Before the first and after the
    last fix the speed is held.
    """
    new = np.ones(len(speed), dtype=bool)
    new[1:] = (np.diff(gps_time) != 0) | (np.diff(speed) != 0)
    rows = np.flatnonzero(new)
    return np.interp(t_out_s, rows / SOURCE_RATE_HZ, speed[rows])


def _label_matrix(table: _Table) -> np.ndarray:
    labels = np.column_stack([table.column(name) for name in LABEL_COLUMNS])
    bad = np.flatnonzero(~np.isin(labels, (0.0, 1.0)).all(axis=1))
    if len(bad):
        raise InputFileError(f"{table.path}: line {table.line(bad[0])}: labels must be 0 or 1 "
                             f"({len(bad)} such row(s))")
    return labels.astype(np.uint8)


def _bump_events(labels: np.ndarray) -> list[DriveEvent]:
    """One event per contiguous run of each speed-bump label, at the run's start."""
    events = []
    for name in BUMP_LABELS:
        col = labels[:, LABEL_COLUMNS.index(name)].astype(np.int8)
        edges = np.diff(np.concatenate([[0], col, [0]]))
        for start, stop in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1),
                               strict=True):
            events.append(DriveEvent(time_s=float(start / SOURCE_RATE_HZ), kind=name, side="both",
                                     axle="unknown",
                                     duration_s=float((stop - start) / SOURCE_RATE_HZ)))
    return sorted(events, key=lambda e: (e.time_s, e.kind))


def load_pvs(
    folder: str | Path,
    *,
    side: str = "left",
    sensor: str = "dashboard",
    axes: AxisMap | str = IDENTITY,
    rate_hz: float = 500.0,
    gravity_window_s: float = GRAVITY_WINDOW_S,
    max_step_s: float = MAX_STEP_S,
) -> DriveRecord:
    """One side and sensor position of a PVS folder as a ``rate_hz`` drive in vehicle axes.

    ``axes`` maps sensor axes to vehicle axes (ISO 8855) for the accelerometer and gyro; the
    identity default is an assumption to check against the mounting. ``imu_accel_mps2`` keeps
    gravity (specific force, as the accelerometer reads it); ``heave_accel_mps2`` has the
    gravity estimate (a ``gravity_window_s`` moving mean of vehicle z) removed. Wheel speeds are
    the GPS speed on all four wheels (PVS has no wheel-speed sensors).
    """
    folder = Path(folder)
    axes = AxisMap.parse(axes) if isinstance(axes, str) else axes
    acc_names, gyro_names = acc_columns(sensor), gyro_columns(sensor)
    up, down = _rate_ratio(rate_hz)
    if gravity_window_s <= 0:
        raise ValueError(f"gravity_window_s must be positive, got {gravity_window_s}")
    if not folder.is_dir():
        raise InputFileError(f"{folder}: no such folder (point at a 'PVS n' folder)")

    gps = _read_table(folder / gps_mpu_file(side),
                      ("timestamp", *acc_names, *gyro_names, "timestamp_gps", "speed"))
    labels_table = _read_table(folder / LABELS_FILE, LABEL_COLUMNS)
    warnings: list[str] = []
    _reconcile_rows(gps, labels_table, warnings)
    n_rows = len(gps.rows)

    ts = gps.column("timestamp")
    jitter = _check_timestamps(gps, ts, max_step_s)
    acc_sensor = np.column_stack([gps.column(c) for c in acc_names])
    gyro_sensor_degps = np.column_stack([gps.column(c) for c in gyro_names])
    gps_time, speed_fix = gps.column("timestamp_gps"), gps.column("speed")
    labels = _label_matrix(labels_table)

    acc_mps2 = _resample(axes.to_vehicle(acc_sensor), up, down)
    rate_radps = _resample(np.deg2rad(axes.to_vehicle(gyro_sensor_degps)), up, down)
    n_out = len(acc_mps2)
    t_s = np.arange(n_out) / rate_hz
    window = 2 * round(gravity_window_s * rate_hz / 2) + 1
    gravity_mps2 = uniform_filter1d(acc_mps2, size=window, axis=0, mode="nearest")
    heave_mps2 = acc_mps2[:, 2] - gravity_mps2[:, 2]
    speed_mps = _fix_speed(gps_time, speed_fix, t_s)
    hold = np.minimum((np.arange(n_out) * down) // up, n_rows - 1)

    meta = {
        "source": "pvs",
        "folder": folder.name,
        "side": side,
        "sensor": sensor,
        "axis_map": str(axes),
        "imu_axes": "vehicle (ISO 8855: x forward, y left, z up) through axis_map",
        "source_rate_hz": SOURCE_RATE_HZ,
        "original_rows": n_rows,
        "start_unix_s": round(float(ts[0]), 2),
        "resampling": f"{RESAMPLE_METHOD}; up {up}, down {down}",
        "gravity": f"moving mean of vehicle-axis acceleration over {window / rate_hz:g} s "
        "(edges held); heave = z minus its z component",
        "gravity_window_s": window / rate_hz,
        "gravity_mean_mps2": [round(float(v), 4) for v in gravity_mps2.mean(axis=0)],
        "timestamps": "rows placed on the nominal 100 Hz grid (row / 100 s); the timestamp "
        f"column is checked: strictly increasing, no step over {max_step_s:g} s",
        "jitter": jitter,
        "label_names": list(LABEL_COLUMNS),
        "derived": {
            "vehicle_speed_mps": "GPS speed (1 Hz), linearly interpolated between the rows "
            "where each fix first appears, held before the first and after the last",
            "wheel_speed_mps": "no wheel-speed sensors in PVS: all four wheels equal the "
            "derived vehicle speed",
            "heave_accel_mps2": "vehicle z acceleration minus the gravity estimate",
            "labels": "label rows held (zero-order) to the output rate",
        },
        "warnings": warnings,
    }
    return DriveRecord(
        sample_rate_hz=float(rate_hz),
        time_s=t_s,
        imu_accel_mps2=acc_mps2,
        imu_rate_radps=rate_radps,
        wheel_speed_mps=np.repeat(speed_mps[:, None], 4, axis=1),
        vehicle_speed_mps=speed_mps,
        heave_accel_mps2=heave_mps2,
        pitch_rate_radps=rate_radps[:, 1].copy(),
        roll_rate_radps=rate_radps[:, 0].copy(),
        events=_bump_events(labels),
        extras={"labels": labels[hold]},
        meta=meta,
    )
