"""A bus that sends through a :class:`~hil.faults.injector.FaultInjector`: wrap the sender's
bus in it and the faults happen on the wire, for every receiver alike.

Run time is the injector's time line: ``clock.now() - origin_s``; without an origin, the time
of the first frame sent (a replay's start). Frames that fall due without a frame of their own
(delayed ones, a burst) go out with the next send, so their timing resolution is the sender's
frame interval (1 ms for the plant, about that for a sensor trace).
"""

from __future__ import annotations

import threading
from typing import Any

import can

from hil.clock import Clock
from hil.faults.injector import FaultInjector, FaultState
from hil.faults.spec import FaultSpec


class FaultBus(can.BusABC):
    def __init__(self, inner: can.BusABC, injector: FaultInjector, clock: Clock,
                 origin_s: float | None = None, **kwargs: Any) -> None:
        self.inner = inner
        self.injector = injector
        self.clock = clock
        self.origin_s = origin_s
        self._lock = threading.Lock()  # add() from the endpoint's thread
        self.channel_info = f"faults on {getattr(inner, 'channel_info', inner)}"
        self._can_protocol = getattr(inner, "protocol", can.CanProtocol.CAN_20)
        super().__init__(channel=getattr(inner, "channel", None), **kwargs)

    def run_time_s(self) -> float:
        if self.origin_s is None:
            return 0.0
        return self.clock.now() - self.origin_s

    def add(self, spec: FaultSpec) -> FaultState:
        """Add a fault while running; a relative one starts its time from now."""
        with self._lock:
            return self.injector.add(spec.at(self.run_time_s()))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with self._lock:
            if self.origin_s is None:
                self.origin_s = self.clock.now()
            t_s = self.run_time_s()
            frames = self.injector.due(t_s) + self.injector.process(msg, t_s)
        for frame in frames:
            self.inner.send(frame, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()
