"""The CAN log formats we read and write, all through python-can's own readers and writers.

A trace's format is its file suffix, as python-can decides it. Timing survives a round trip
to about a microsecond in every format; the absolute start does not everywhere: ASC always
counts from its first frame, and BLF keeps a wall-clock start date, so only Unix-time stamps
come back as they were (a trace stamped from 0 reads back from 0, one from 99.995 s as well).
Compare traces on their timestamps relative to the first frame (:mod:`hil.trace.compare`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can

from hil.errors import HilError, InputFileError


@dataclass(frozen=True)
class TraceFormat:
    suffix: str
    name: str
    #: The first frame's Unix timestamp comes back on reading (False: it reads as 0).
    keeps_absolute_time: bool
    needs: str | None = None  # the Python package a format needs beyond python-can
    extra: str | None = None  # the install extra that brings it


FORMATS: dict[str, TraceFormat] = {f.suffix: f for f in (
    TraceFormat(".blf", "Vector BLF (binary logging format)", True),
    TraceFormat(".asc", "Vector ASC (ASCII log)", False),
    TraceFormat(".log", "candump -L (can-utils)", True),
    TraceFormat(".mf4", "ASAM MDF 4", True, needs="asammdf", extra="mf4"),
    TraceFormat(".trc", "PEAK PCAN-View TRC", True),
    TraceFormat(".csv", "python-can CSV", True),
)}


class TraceError(InputFileError):
    """A trace file cannot be read or written; the message names the file."""


def trace_format(path: str | Path) -> TraceFormat:
    """The format of ``path`` by its suffix, or a one-line error listing the supported ones."""
    suffix = Path(path).suffix.lower()
    fmt = FORMATS.get(suffix)
    if fmt is None:
        known = ", ".join(FORMATS)
        raise TraceError(f"{path}: unknown trace format {suffix or '(no suffix)'!r} "
                         f"(supported: {known})")
    if fmt.needs is not None:
        try:
            __import__(fmt.needs)
        except ImportError:
            hint = f"'pigcnn-hil[{fmt.extra}]'" if fmt.extra else fmt.needs
            raise TraceError(f"{path}: {fmt.name} needs the Python package {fmt.needs} "
                             f"(pip install {hint})") from None
    return fmt


def supported_formats_help() -> str:
    return ", ".join(f"{s} ({f.name})" for s, f in FORMATS.items())


@contextlib.contextmanager
def open_writer(path: str | Path) -> Iterator[can.Listener]:
    """python-can's writer for ``path``'s format, its folder created; closed (and flushed)
    on leaving, also on an exception."""
    path = Path(path)
    trace_format(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        writer = can.Logger(str(path))
    except (OSError, ValueError, ImportError) as exc:
        raise TraceError(f"cannot write {path}: {exc}") from None
    try:
        yield writer
    finally:
        writer.stop()


def write_trace(path: str | Path, frames: Iterable[can.Message]) -> int:
    """Write ``frames`` to ``path``; return how many."""
    n = 0
    with open_writer(path) as writer:
        for msg in frames:
            writer.on_message_received(msg)
            n += 1
    return n


def read_trace(path: str | Path) -> Iterator[can.Message]:
    """The frames of a trace, in file order, through python-can's reader for its format.
    A missing, unreadable or malformed file is one :class:`TraceError` naming it (and, for
    the text formats, python-can's word on the line)."""
    path = Path(path)
    trace_format(path)
    if not path.is_file():
        raise TraceError(f"{path}: no such file")
    try:
        reader = can.LogReader(str(path))
    except Exception as exc:  # python-can's readers raise ValueError, OSError, struct.error, ...
        raise TraceError(f"{path}: cannot read as {trace_format(path).name}: {exc}") from None
    index = 0
    try:
        for msg in reader:
            yield msg
            index += 1
    except TraceError:
        raise
    except Exception as exc:
        raise TraceError(f"{path}: frame {index + 1} does not read: {exc}") from None
    finally:
        with contextlib.suppress(Exception):
            reader.stop()


def load_trace(path: str | Path) -> list[can.Message]:
    frames = list(read_trace(path))
    if not frames:
        raise TraceError(f"{path}: no frames")
    return frames


__all__ = ["FORMATS", "HilError", "TraceError", "TraceFormat", "load_trace", "open_writer",
           "read_trace", "supported_formats_help", "trace_format",
           "write_trace"]
