"""Lower the OS scheduling priority of one thread (Linux: the nice value is per thread and
threads inherit it from the thread that creates them).

The daemon's API and shadow threads do CPU-bound work that releases the GIL (ONNX Runtime
validating or running a model, hashing an upload): on a shared core they compete with the
control cycle through the kernel's scheduler, not the interpreter. A positive nice value
makes the scheduler hand the core to the cycle as soon as it wakes up.
"""

from __future__ import annotations

import logging
import os
import threading

log = logging.getLogger("hil")


def lower_this_thread(increment: int) -> int | None:
    """Raise the calling thread's nice value by ``increment`` (0: leave it); the new value,
    or None where the platform has no per-thread nice."""
    if increment <= 0 or not hasattr(os, "setpriority"):
        return None
    tid = threading.get_native_id()
    try:
        nice = os.getpriority(os.PRIO_PROCESS, tid) + increment
        os.setpriority(os.PRIO_PROCESS, tid, min(nice, 19))
        return os.getpriority(os.PRIO_PROCESS, tid)
    except OSError as exc:  # lowering one's own priority is always allowed on Linux
        log.debug("could not lower the priority of thread %d: %s", tid, exc)
        return None
