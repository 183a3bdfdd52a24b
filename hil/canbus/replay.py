"""Recorded traffic as a bus, on an injected clock.

:class:`ReplayBus` is a ``can.BusABC`` whose receive side serves recorded frames at their
timestamps on a :class:`~hil.clock.ManualClock`: a receive with a timeout moves the clock to
the next frame's time (or by the timeout), so a component that receives until its deadlines
runs through minutes of traffic in a fraction of the time, the same way every run. What it
sends is kept in :attr:`sent`, stamped with the clock. :mod:`hil.trace.player` is the other
direction: frames onto a live bus at their timestamps, in real time.
"""

from __future__ import annotations

from collections.abc import Iterable

import can

from hil.clock import ManualClock


class ReplayBus(can.BusABC):
    def __init__(self, messages: Iterable[can.Message], clock: ManualClock,
                 channel: str = "replay", **kwargs: object) -> None:
        self._frames = sorted(messages, key=lambda m: m.timestamp)  # stable: send order kept
        self._next = 0
        self.clock = clock
        self.sent: list[can.Message] = []
        self.channel = channel  # stamped on what is sent: a name a trace file can hold
        self.channel_info = f"replay of {len(self._frames)} frames"
        super().__init__(channel=channel, **kwargs)

    @property
    def remaining(self) -> int:
        return len(self._frames) - self._next

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame that passes the filters, if it is due within ``timeout`` on the
        clock (``BusABC.recv`` would count the timeout in real time)."""
        deadline_s = None if timeout is None else self.clock.now() + timeout
        while self._next < len(self._frames):
            msg = self._frames[self._next]
            if deadline_s is not None and msg.timestamp > deadline_s:
                break
            self._next += 1
            self.clock.sleep_until(msg.timestamp)
            if self._matches_filters(msg):
                return msg
        if deadline_s is not None:
            self.clock.sleep_until(deadline_s)
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        out = can.Message(timestamp=self.clock.now(), arbitration_id=msg.arbitration_id,
                          is_extended_id=msg.is_extended_id, data=bytes(msg.data),
                          dlc=msg.dlc, channel=self.channel)
        self.sent.append(out)
