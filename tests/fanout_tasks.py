"""Task functions for tests/test_fanout.py: module-level, as hil.fanout requires (the tests
ship this module to Ray's workers by value)."""

from __future__ import annotations

import os
from pathlib import Path


def square(x: int, log: str | None = None) -> int:
    if log:  # one line per call, from whichever process ran it
        with open(log, "a", encoding="utf-8") as fh:
            fh.write(f"{x}\n")
    return x * x


def plus(x: int, needed: int) -> int:
    return x + needed


def flaky(marker: str, value: int) -> int:
    """Fails on its first call (a marker file remembers it across processes)."""
    path = Path(marker)
    if not path.exists():
        path.write_text(str(os.getpid()))
        raise RuntimeError("first call fails")
    return value


def broken(value: int) -> int:
    raise ValueError(f"case {value} is broken")
