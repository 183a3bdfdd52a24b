"""Drives (PVS folders, simulator runs) and other traces into CAN logs.

A drive becomes what its sensor nodes would put on the bus (:mod:`hil.canbus.drive_frames`):
ImuAccel and ImuRate every 2 ms, WheelSpeeds every 10 ms and, for a simulated drive, the
dampers' SuspensionTravel every 5 ms, DBC-encoded with alive counters and CRCs, stamped
with the drive's time from ``start_s``. Values beyond a signal's range saturate, as the
sensor would, and are counted.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can

from hil.canbus.bus_facts import IMU_MESSAGES, WHEEL_MESSAGE
from hil.canbus.codec import Codec, Decoded
from hil.canbus.drive_frames import (
    TRAVEL_EXTRA,
    samples_per_frame,
    sensor_frames,
    travel_samples,
)
from hil.drive import DriveRecord
from hil.trace.formats import open_writer, trace_format


@dataclass
class ConversionReport:
    out: Path
    format: str
    frames: Counter[str] = field(default_factory=Counter)  # message name (or 0x..) -> count
    first_s: float = 0.0
    last_s: float = 0.0
    elapsed_s: float = 0.0

    @property
    def total(self) -> int:
        return sum(self.frames.values())

    @property
    def duration_s(self) -> float:
        return self.last_s - self.first_s

    def as_dict(self) -> dict[str, object]:
        return {"out": str(self.out), "format": self.format, "frames": self.total,
                "by_message": dict(sorted(self.frames.items())),
                "first_timestamp_s": self.first_s, "duration_s": round(self.duration_s, 6),
                "bytes": self.out.stat().st_size if self.out.exists() else None,
                "elapsed_s": round(self.elapsed_s, 2)}


def drive_frame_count(record: DriveRecord, codec: Codec, travel: bool) -> int:
    """How many frames :func:`drive_frames` yields (for a progress bar)."""
    n, fs = record.n_samples, record.sample_rate_hz
    count = sum(-(-n // samples_per_frame(codec, m, fs)) for m in IMU_MESSAGES)
    count += -(-n // samples_per_frame(codec, WHEEL_MESSAGE, fs))
    if travel:
        count += len(travel_samples(record, codec)[0])
    return count


def has_travel(record: DriveRecord) -> bool:
    return TRAVEL_EXTRA in record.extras


def write_frames(frames: Iterable[can.Message], out: str | Path, codec: Codec,
                 progress: Callable[[int], None] | None = None) -> ConversionReport:
    """Write ``frames`` with python-can's writer for ``out``'s suffix, counting them by
    message name; ``progress(n)`` is called every few thousand frames."""
    out = Path(out)
    report = ConversionReport(out, trace_format(out).name)
    start = time.perf_counter()
    n = 0
    with open_writer(out) as writer:
        for msg in frames:
            if n == 0:
                report.first_s = msg.timestamp
            report.last_s = msg.timestamp
            writer.on_message_received(msg)
            report.frames[codec.contract.label(msg.arbitration_id, extended=msg.is_extended_id,
                                               error=msg.is_error_frame)] += 1
            n += 1
            if progress is not None and n % 4096 == 0:
                progress(4096)
    if progress is not None:
        progress(n % 4096)
    report.elapsed_s = time.perf_counter() - start
    return report


def drive_frames(record: DriveRecord, codec: Codec, *, start_s: float = 0.0,
                 travel: bool | None = None) -> Iterator[can.Message]:
    """The drive's sensor frames; ``travel`` None means: when the drive has it."""
    return sensor_frames(record, codec, start_s=start_s,
                         travel=has_travel(record) if travel is None else travel)


def decode_counts(frames: Iterable[can.Message], codec: Codec) -> Counter[str]:
    """Frames per message name that decode, and rejects per kind (``reject:<kind>``)."""
    out: Counter[str] = Counter()
    for msg in frames:
        result = codec.decode(msg)
        out[result.name if isinstance(result, Decoded) else f"reject:{result.kind}"] += 1
    return out
