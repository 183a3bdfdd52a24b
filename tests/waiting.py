"""Waiting in real-time tests: poll a condition until it holds or a timeout passes."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_until(condition: Callable[[], object], timeout_s: float = 5.0,
               every_s: float = 0.02, meanwhile: Callable[[], object] | None = None) -> bool:
    """True once ``condition()`` holds, False at the timeout (the caller asserts what it
    needed); ``meanwhile()`` runs between polls."""
    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() >= end:
            return False
        if meanwhile is not None:
            meanwhile()
        time.sleep(every_s)
    return True
