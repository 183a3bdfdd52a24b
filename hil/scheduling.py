"""Where and how urgently a node's loop runs: CPU affinity for the whole process, a real-time
policy (SCHED_FIFO) for the thread that runs the cycle.

Neither is a substitute for a cycle that fits its period: SCHED_FIFO makes the kernel hand
the core to the cycle the moment it wakes, but a cycle that needs more than its share still
misses. Where the kernel refuses (no privilege, no RLIMIT_RTPRIO), the node runs on with
what it has and says so in one line.
"""

from __future__ import annotations

import os

#: SCHED_FIFO priorities Linux offers (1 lowest .. 99 highest).
RT_PRIORITY_RANGE = (1, 99)


def parse_cpus(text: str) -> tuple[int, ...]:
    """``"1"``, ``"0,1"`` or ``"0-3"`` (and mixes) -> the CPU numbers, sorted."""
    cpus: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        lo, sep, hi = part.partition("-")
        if not (lo.isdigit() and (not sep or hi.isdigit())):
            raise ValueError(f"{text!r} is not a CPU list (e.g. 1, 0,1 or 0-3)")
        first, last = int(lo), int(hi) if sep else int(lo)
        if last < first:
            raise ValueError(f"{part!r}: a range runs upwards (e.g. 0-3)")
        cpus.update(range(first, last + 1))
    return tuple(sorted(cpus))


def pin_process(cpus: tuple[int, ...]) -> str | None:
    """Every thread of this process, and those it starts later, on ``cpus``; a warning where
    that is not possible (None when done)."""
    if not hasattr(os, "sched_setaffinity"):
        return "CPU affinity is not available on this platform: --cpu ignored"
    available = os.sched_getaffinity(0)
    missing = sorted(set(cpus) - available)
    if missing:
        return (f"CPU {', '.join(map(str, missing))} not available to this process (it may "
                f"use {', '.join(map(str, sorted(available)))}): --cpu ignored")
    try:
        for tid in _threads():
            os.sched_setaffinity(tid, cpus)
    except OSError as exc:
        return f"could not pin to CPU {','.join(map(str, cpus))}: {exc.strerror}"
    return None


def make_this_thread_realtime(priority: int) -> str | None:
    """SCHED_FIFO at ``priority`` for the calling thread only (threads it starts later
    inherit it, threads already running keep theirs); a warning where refused."""
    if not hasattr(os, "sched_setscheduler"):
        return "real-time scheduling is not available on this platform: --rt-priority ignored"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return (f"SCHED_FIFO priority {priority} refused (needs root, CAP_SYS_NICE or an "
                "RLIMIT_RTPRIO of at least that): running at normal priority")
    except OSError as exc:
        return (f"SCHED_FIFO priority {priority} refused ({exc.strerror}): running at normal "
                "priority")
    return None


def policy_of_this_thread() -> str:
    """``"fifo:PRIORITY"`` or ``"normal"``: what the calling thread runs under now."""
    if not hasattr(os, "sched_getscheduler"):
        return "normal"
    if os.sched_getscheduler(0) == os.SCHED_FIFO:
        return f"fifo:{os.sched_getparam(0).sched_priority}"
    return "normal"


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # no /proc: the calling thread, at least
        return [0]
