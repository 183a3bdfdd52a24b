"""BusLink: a failing bus is counted, reported on the node's own logger and reopened at the
configured interval; frames flow again once it works."""

from __future__ import annotations

import logging

import can

from hil.canbus.contract import load_contract
from hil.canbus.link import BusLink
from hil.clock import ManualClock
from hil.errors import BusOpenError

CONTRACT = load_contract()
FRAME = can.Message(arbitration_id=0x090, is_extended_id=False, data=bytes(8))


class FlakyBus(can.BusABC):
    """Sends fail while ``down`` is set; receives return nothing."""

    def __init__(self, flags: dict) -> None:
        self.flags = flags  # not "state": BusABC has a property of that name
        super().__init__(channel="flaky")

    def send(self, msg, timeout=None):
        if self.flags["down"]:
            raise can.CanOperationError("Network is down")
        self.flags["sent"] += 1

    def _recv_internal(self, timeout):
        return None, False


def test_a_failing_bus_is_reported_on_the_nodes_logger_and_reopened(caplog):
    clock = ManualClock(0.0)
    state = {"down": False, "sent": 0, "opens": 0, "refuse": False}

    def open_bus():
        state["opens"] += 1
        if state["refuse"]:
            raise BusOpenError("no such device")
        return FlakyBus(state)

    link = BusLink(open_bus, clock, lambda msg: None, CONTRACT, channel="vcanX",
                   reconnect_interval_s=1.0, logger=logging.getLogger("hil.test-node"))
    link.open()
    assert link.send([FRAME]) and link.sent["DamperCmd"] == 1
    state["down"] = True
    with caplog.at_level(logging.INFO, logger="hil.test-node"):
        assert not link.send([FRAME])  # the first failure: counted, warned, no reopen yet
        assert (link.health.outages, link.health.errors["send"], state["opens"]) == (1, 1, 1)
        clock.advance(0.5)
        assert not link.send([FRAME])  # within the interval: no reopen
        assert state["opens"] == 1
        clock.advance(0.6)
        assert not link.send([FRAME])  # past it: reopened (and still failing)
        assert state["opens"] == 2 and link.health.reopens == 1
        state["refuse"] = True
        clock.advance(1.1)
        assert not link.send([FRAME])  # a reopen that fails is counted, not raised
        assert link.bus is None and link.health.errors["open"] == 1
        state["refuse"], state["down"] = False, False
        clock.advance(1.1)
        link.receive_until(clock.now())  # no bus: the receive side reopens it
        assert link.bus is not None and link.health.reopens == 2
        assert link.send([FRAME]) and link.health.up
    messages = [r.getMessage() for r in caplog.records if r.name == "hil.test-node"]
    assert any("send failed (Network is down)" in m for m in messages)
    assert sum("bus vcanX reopened" in m for m in messages) == 2
    assert any("sending again after" in m for m in messages)
    assert link.health.errors["open"] == 1 and link.sent["DamperCmd"] == 2
    link.close()


def test_the_daemon_and_the_ecu_report_bus_faults_on_their_own_loggers():
    # The CLI prints the "hil.run" and "hil.ecu" loggers; a link on another logger would
    # keep its reopen lines out of sight (the vcan link-down test reads them).
    from hil.model.bundled import default_model_card
    from hil.model.runner import ModelRunner
    from service.config import DaemonConfig
    from service.daemon import Daemon
    from sim_ecu.config import EcuConfig
    from sim_ecu.node import EcuNode

    ecu = EcuNode(EcuConfig(interface="virtual"), open_bus=lambda: None)
    daemon = Daemon(DaemonConfig(interface="virtual"), ModelRunner(default_model_card()),
                    open_bus=lambda: None)
    assert (ecu.link.log.name, daemon.link.log.name) == ("hil.ecu", "hil.run")
