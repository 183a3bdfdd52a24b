"""Garbage collection in a real-time loop's slack time.

CPython's cyclic collector runs in whichever thread happens to allocate past a threshold and
holds the GIL while it runs. In a process that also serves HTTP, a request can trigger a
full collection that stalls the control cycle by tens of milliseconds (measured in
``hil bench swap``: an 18 ms generation-2 pass on an upload's worker thread, a 19 ms swap
cycle with a 0.6 ms inference). :class:`SlackCollector` turns the automatic collector off
and runs the same generations from the loop's own thread, after a cycle's frames are sent,
when the time left before the next deadline covers them. Reference counting still frees
everything that is not in a cycle at once; only cyclic garbage waits for the slack.

A generation runs when the slack covers both its floor (``min_slack_s``) and ``margin``
times the median of its last pauses (from the third on), so a heap that has grown is not
started in a slack it does not fit, and one pause stretched by a stall of the machine does
not hold collections back. A collection due ``force_after`` times in a row without one
fitting is run anyway (counted as forced), so memory stays bounded.

When several loops run in one process (``hil loop --realtime``: daemon and ECU), the first one
started collects for all of them; the others do nothing until it stops, when the next one
to reach its slack takes over.
"""

from __future__ import annotations

import gc
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

PAUSES_KEPT = 9  # per generation, for the median
_owner_lock = threading.Lock()
_owner: SlackCollector | None = None  # the loop that collects for the process


@dataclass
class SlackCollector:
    #: Net new tracked objects before a collection is due (CPython's own gen-0 threshold).
    threshold: int = 700
    #: Every ``older_every``-th collection of a generation also collects the next one.
    older_every: int = 10
    #: The slack each generation needs (generations 0, 1, 2).
    min_slack_s: tuple[float, float, float] = (0.001, 0.002, 0.004)
    margin: float = 1.5
    force_after: int = 100
    timer: Callable[[], float] = time.perf_counter
    collections: list[int] = field(default_factory=lambda: [0, 0, 0])
    max_pause_s: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    total_pause_s: float = 0.0
    postponed: int = 0  # due, but not even generation 0 fitted the slack
    forced: int = 0  # run although the slack did not cover it (force_after)
    _since: list[int] = field(default_factory=lambda: [0, 0])  # gen-0 and gen-1 runs since
    _pauses_s: list[deque[float]] = field(
        default_factory=lambda: [deque(maxlen=PAUSES_KEPT) for _ in range(3)])
    _owed: int = 0  # times in a row a collection was due and the due one did not run
    _was_enabled: bool = True
    _started: bool = False

    def start(self) -> None:
        """Turn the automatic collector off (until :meth:`stop`), unless another loop of
        this process already collects."""
        global _owner
        with _owner_lock:
            if _owner is None:
                _owner = self
                self._was_enabled = gc.isenabled()
                gc.disable()
            self._started = True

    def stop(self) -> None:
        """Give the automatic collector back as it was before :meth:`start`."""
        global _owner
        with _owner_lock:
            self._started = False
            if _owner is self:
                _owner = None
                if self._was_enabled:
                    gc.enable()

    @property
    def collecting(self) -> bool:
        """This collector is the one collecting for the process."""
        return _owner is self

    def due_generation(self) -> int | None:
        if gc.get_count()[0] < self.threshold:
            return None
        if self._since[0] + 1 < self.older_every:
            return 0
        return 1 if self._since[1] + 1 < self.older_every else 2

    def collect_in(self, slack_s: float) -> float:
        """Collect what is due if ``slack_s`` (time to the next deadline) covers it; the
        pause in seconds (0 when nothing ran)."""
        if _owner is not self:
            if _owner is not None or not self._started:
                return 0.0
            self.start()  # the loop that collected has stopped: this one takes over
        due = self.due_generation()
        if due is None:
            return 0.0
        gen = due
        while gen > 0 and slack_s < self.needs_s(gen):
            gen -= 1  # a younger generation may still fit; the older one stays due
        if gen < due or slack_s < self.needs_s(gen):
            self._owed += 1
            if self._owed >= self.force_after:
                self.forced += 1
                return self._run(due)
            if slack_s < self.needs_s(gen):
                self.postponed += 1
                return 0.0
        return self._run(gen, count_towards_older=gen == due)

    def needs_s(self, gen: int) -> float:
        """The slack a collection of ``gen`` needs now."""
        pauses = self._pauses_s[gen]
        # The first pass of a generation can be long once (what start-up left behind):
        # judge by the median only once there are a few.
        typical_s = statistics.median(pauses) if len(pauses) >= 3 else 0.0
        return max(self.min_slack_s[gen], self.margin * typical_s)

    def _run(self, gen: int, count_towards_older: bool = True) -> float:
        t0 = self.timer()
        gc.collect(gen)
        pause_s = self.timer() - t0
        self.collections[gen] += 1
        self._pauses_s[gen].append(pause_s)
        self.max_pause_s[gen] = max(self.max_pause_s[gen], pause_s)
        self.total_pause_s += pause_s
        if count_towards_older:
            self._owed = 0
            if gen == 0:
                self._since[0] += 1
            else:
                self._since[0] = 0
                self._since[1] = self._since[1] + 1 if gen == 1 else 0
        return pause_s

    def summary(self) -> dict[str, Any]:
        return {"automatic": gc.isenabled(), "collecting": self.collecting,
                "collections": list(self.collections),
                "max_pause_s": list(self.max_pause_s), "total_pause_s": self.total_pause_s,
                "postponed": self.postponed, "forced": self.forced,
                "pending_objects": gc.get_count()[0]}
