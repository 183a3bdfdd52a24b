"""Faults on a live bus, for a sender that is not a lockstep node (``hil replay``): the
sender's bus wrapped in a :class:`~hil.faults.bus.FaultBus`, a second bus on the same channel
that hears the daemon's PredStatus and the ECU's DamperStatus (kernel-filtered to those two)
for the :class:`~hil.faults.monitor.FaultMonitor`, and optionally the fault endpoint."""

from __future__ import annotations

import os

import can

from hil.canbus.bus_facts import DAMPER_STATUS_MESSAGE, PRED_STATUS_MESSAGE
from hil.canbus.codec import Codec
from hil.canbus.contract import BusContract
from hil.canbus.factory import kernel_filters, make_bus
from hil.clock import Clock
from hil.faults.bus import FaultBus
from hil.faults.injector import FaultInjector
from hil.faults.monitor import FaultMonitor, FaultOutcome
from hil.faults.spec import FaultSpec


class FaultSession:
    def __init__(self, send_bus: can.BusABC, contract: BusContract, clock: Clock,
                 specs: list[FaultSpec], interface: str, channel: str, *,
                 api_port: int | None = None, token: str | None = None) -> None:
        codec = Codec(contract)
        self.injector = FaultInjector.of(codec, specs)
        self.bus = FaultBus(send_bus, self.injector, clock)
        self.monitor = FaultMonitor(codec, self.bus.run_time_s)
        self._watch = make_bus(interface, channel, can_filters=kernel_filters(
            contract, (PRED_STATUS_MESSAGE, DAMPER_STATUS_MESSAGE)))
        self._notifier: can.Notifier | None = None
        self.server = None
        if api_port is not None:
            from hil.faults.api import create_fault_app
            from hil.server_thread import ServerThread

            token = token if token is not None else os.environ.get("HIL_API_TOKEN") or None
            self.server = ServerThread(create_fault_app(self.bus, self.monitor, contract,
                                                        token),
                                       "127.0.0.1", api_port, name="hil-faults",
                                       what="the fault endpoint")
            self._token = token

    def start(self) -> None:
        self._notifier = can.Notifier(self._watch, [self.monitor], timeout=0.1)
        if self.server is not None:
            self.server.start()

    def endpoint_line(self) -> str | None:
        """Where the fault endpoint listens (once started), for the user; None: none."""
        if self.server is None:
            return None
        return (f"fault endpoint on http://127.0.0.1:{self.server.bound_port}/faults"
                + ("" if self._token else " (POST refused: no HIL_API_TOKEN)"))

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop()
        if self._notifier is not None:
            self._notifier.stop()
        self._watch.shutdown()

    def outcomes(self) -> list[FaultOutcome]:
        return self.monitor.outcomes(self.injector.states)
