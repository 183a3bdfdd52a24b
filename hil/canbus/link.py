"""One node's bus: opened from a factory, received from until each deadline, sent to; a
failing bus is counted, reported and reopened while the node keeps cycling.

Shared by the nodes that run a cyclic loop on one thread (the daemon, the damper ECU): each
receives until its deadline, handing every frame to its listener, runs its cycle, and sends.
Why one thread and not a ``can.Notifier``: on one core a receive thread and a cycle thread
hand the GIL back and forth at every frame and the cycle inherits that jitter; with a
:class:`~hil.clock.ManualClock` and a recorded or lockstep bus one thread also replays
deterministically.

A bus that fails (interface down, send or receive errors) is closed and reopened every
``reconnect_interval_s`` until it works; until then the node cycles on inputs that go stale,
which its own status frames say as soon as sends work again.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import can

from hil.canbus.contract import BusContract
from hil.clock import Clock
from hil.errors import BusOpenError
from hil.ratekeeper import RateKeeper
from hil.slackgc import SlackCollector

log = logging.getLogger("hil.bus")

#: Frames already queued that a late cycle still takes before it runs (a bound, so a flood
#: cannot keep the loop from cycling).
MAX_LATE_FRAMES = 256


@dataclass
class BusHealth:
    up: bool = True
    down_since_s: float | None = None
    errors: Counter[str] = field(default_factory=Counter)  # "send", "receive", "open"
    reopens: int = 0
    outages: int = 0
    last_error: str = ""


class BusLink:
    def __init__(self, open_bus: Callable[[], can.BusABC], clock: Clock,
                 on_frame: Callable[[can.Message], None], contract: BusContract, *,
                 channel: str = "", reconnect_interval_s: float = 1.0,
                 logger: logging.Logger | None = None) -> None:
        self.open_bus = open_bus
        #: The node's own logger, so its bus warnings and reopens show where its lines do.
        self.log = logger or log
        self.clock = clock
        self.on_frame = on_frame
        self.contract = contract
        self.channel = channel
        self.reconnect_interval_s = reconnect_interval_s
        self.health = BusHealth()
        self.sent: Counter[str] = Counter()
        self.bus: can.BusABC | None = None
        self._last_reopen_s = float("-inf")

    def open(self) -> None:
        """Open at start; a bus that cannot open now is the user's error (it raises)."""
        self.bus = self.open_bus()

    def close(self) -> None:
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def receive_until(self, deadline_s: float) -> None:
        """Hand frames to ``on_frame`` until the deadline; past it (a late cycle), still take
        what is already queued, up to :data:`MAX_LATE_FRAMES`, so a cycle never runs on older
        inputs than the bus holds."""
        late = 0
        while late < MAX_LATE_FRAMES:
            remaining_s = deadline_s - self.clock.now()
            if remaining_s <= 0:
                late += 1
            if self.bus is None:
                self._try_reopen()
                if self.bus is None:
                    self.clock.sleep_until(deadline_s)
                    return
            try:
                msg = self.bus.recv(timeout=max(remaining_s, 0.0))
            except (can.CanError, OSError) as exc:
                self._error("receive", exc)
                self.clock.sleep_until(deadline_s)
                return
            if msg is None:
                if self.clock.now() >= deadline_s:
                    return
                continue
            self.on_frame(msg)

    def drain(self) -> int:
        """Hand every frame already queued to ``on_frame`` without waiting (lockstep time,
        where the other nodes have finished their cycles); return how many. Not for a bus
        with software filters: python-can applies those in ``recv``, and a zero-timeout
        ``recv`` that meets a filtered frame returns None with frames still queued."""
        n = 0
        while self.bus is not None:
            try:
                msg = self.bus.recv(timeout=0.0)
            except (can.CanError, OSError) as exc:
                self._error("receive", exc)
                break
            if msg is None:
                break
            self.on_frame(msg)
            n += 1
        return n

    def send(self, frames: list[can.Message]) -> bool:
        """Send in order; False (and counted) at the first failure."""
        if self.bus is None:
            self._try_reopen()
            if self.bus is None:
                return False
        for msg in frames:
            try:
                self.bus.send(msg)
            except (can.CanError, OSError) as exc:
                self._error("send", exc)
                return False
            self.sent[self.contract.by_id(msg.arbitration_id).name] += 1
        if not self.health.up:
            down_s = self.clock.now() - (self.health.down_since_s or 0.0)
            self.log.warning("bus %s: sending again after %.1f s", self.channel, down_s)
            self.health.up, self.health.down_since_s = True, None
        return True

    def _error(self, where: str, exc: BaseException) -> None:
        health = self.health
        health.errors[where] += 1
        health.last_error = f"{where}: {exc}"
        if health.up:
            health.up, health.down_since_s = False, self.clock.now()
            health.outages += 1
            self._last_reopen_s = self.clock.now()
            self.log.warning("bus %s: %s failed (%s); still cycling, reopening every %g s",
                        self.channel, where, exc, self.reconnect_interval_s)
        elif self.clock.now() - self._last_reopen_s >= self.reconnect_interval_s:
            self._reopen()

    def _try_reopen(self) -> None:
        if self.clock.now() - self._last_reopen_s >= self.reconnect_interval_s:
            self._reopen()

    def _reopen(self) -> None:
        self._last_reopen_s = self.clock.now()
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception as exc:  # a broken bus may fail to close; it is dropped anyway
                self.log.debug("closing the failed bus: %s", exc)
            self.bus = None
        try:
            self.bus = self.open_bus()
        except BusOpenError as exc:
            self.health.errors["open"] += 1
            self.health.last_error = f"open: {exc}"
            return
        self.health.reopens += 1
        self.log.info("bus %s reopened", self.channel)


class CyclicNode(Protocol):
    """A node :func:`run_cycles` drives: it owns a :class:`BusLink` and, once started, a
    rate keeper."""

    link: BusLink
    keeper: RateKeeper | None
    clock: Clock

    def start(self) -> None: ...
    def cycle(self) -> object: ...
    def status_line(self) -> str: ...
    def finish(self) -> None: ...


#: What :func:`run_cycles` logs once the node's bus is open and its deadlines run: from then
#: on it receives what is sent (a harness starting traffic waits for this, not for a node's
#: first line, which comes before its bus opens).
CYCLING_MESSAGE = "bus open, cycling"


def run_cycles(node: CyclicNode, stop: threading.Event, *, duration_s: float | None,
               status_every_s: float, logger: logging.Logger,
               collector: SlackCollector | None = None) -> int:
    """The nodes' real-time loop: start, then receive until each deadline, cycle, and a
    status line every ``status_every_s`` (0 = none), until ``stop`` or ``duration_s``; then
    the node's final frames (``finish``, which closes the bus). Return 0.

    The process's garbage collection runs here, in each cycle's slack, and nowhere else
    while the loop runs (:mod:`hil.slackgc`)."""
    node.start()
    keeper = node.keeper
    assert keeper is not None
    logger.info("%s every %g ms", CYCLING_MESSAGE, keeper.period_s * 1e3)
    collector = collector or SlackCollector()
    collector.start()
    start_s = node.clock.now()
    end_s = math.inf if duration_s is None else start_s + duration_s
    next_status_s = start_s + (status_every_s or math.inf)
    try:
        while not stop.is_set() and keeper.deadline_s < end_s:
            node.link.receive_until(keeper.deadline_s)
            node.cycle()
            if node.clock.now() >= next_status_s:
                logger.info(node.status_line())
                next_status_s += status_every_s
            collector.collect_in(keeper.deadline_s + keeper.period_s - node.clock.now())
            keeper.advance()
    finally:
        collector.stop()
        node.finish()
    return 0
