"""The simulator as a bus node: what it sends is what its sensors read, at the DBC's rates;
what the ECU commands acts from the next plant cycle; a bad command is counted and held."""

from __future__ import annotations

import numpy as np
import pytest

from hil.canbus.bus_facts import CURRENT_SIGNALS, TRAVEL_SIGNALS
from hil.canbus.codec import Decoded, Packer
from hil.canbus.drive_frames import decoded_signals
from hil.clock import ManualClock
from hil.errors import HilError
from hil.harness.loop.closed_loop import StampedVirtualBus, run_lockstep
from hil.harness.loop.plant import PlantNode
from hil.sim.mr_damper import MRDamperParams
from hil.sim.scenario import load_scenario
from tests.ecu_traffic import CODEC

#: Every run on both plant paths: numpy and the compiled kernel (hil/sim/kernel.py).
pytestmark = pytest.mark.usefixtures("plant_kernel")
SCENARIO = load_scenario("track_a").with_overrides(duration_s=1.0)


class Sender:
    """A node that sends DamperCmd frames at given bus times (the ECU's part, scripted)."""

    def __init__(self, clock, bus, commands):
        self.clock, self.commands = clock, list(commands)
        from hil.canbus.link import BusLink
        from hil.ratekeeper import RateKeeper

        self.link = BusLink(lambda: bus, clock, lambda msg: None, CODEC.contract)
        self.keeper = RateKeeper(0.0005, clock)
        self.packer = Packer(CODEC)

    def start(self):
        self.link.open()
        self.keeper = type(self.keeper)(0.0005, self.clock)

    def cycle(self):
        while self.commands and self.commands[0][0] <= self.clock.now() + 1e-12:
            _, currents, corrupt = self.commands.pop(0)
            msg = self.packer.pack("DamperCmd", dict(zip(CURRENT_SIGNALS, currents,
                                                         strict=True))).message
            if corrupt:
                data = bytearray(msg.data)
                data[2] ^= 0x40
                msg.data = bytes(data)
            self.link.send([msg])

    def finish(self):
        pass


def run_plant(commands=(), bus_lead_s=0.5):
    clock = ManualClock(-SCENARIO.lead_in_s)
    channel = f"plant-test-{id(clock)}"
    tap = StampedVirtualBus(clock, channel=channel)

    def bus():
        return StampedVirtualBus(clock, channel=channel)

    plant = PlantNode(SCENARIO, MRDamperParams(), open_bus=bus, clock=clock,
                      contract=CODEC.contract, bus_lead_s=bus_lead_s)
    nodes = [plant]
    seen = []
    if commands:
        sender = Sender(clock, bus(), commands)
        nodes.append(sender)
        original = plant.cycle

        def cycle():  # what the plant commands at the start of each of its cycles
            original()
            seen.append((clock.now(), plant.ride.damper.commanded_current_a.copy()))
        plant.cycle = cycle
    run_lockstep(clock, nodes, lambda: plant.done)
    frames = []
    while (msg := tap.recv(timeout=0)) is not None:
        frames.append(msg)
    tap.shutdown()
    return plant, frames, seen


def test_what_goes_on_the_bus_is_what_the_sensors_read_at_the_dbc_rates():
    plant, frames, _ = run_plant()
    record = plant.record()
    assert record.n_samples == 500 and plant.done
    by_name: dict[str, list] = {}
    for msg in frames:
        decoded = CODEC.decode(msg)
        assert isinstance(decoded, Decoded), decoded
        by_name.setdefault(decoded.name, []).append((msg.timestamp, decoded))
    # Sent from bus_lead_s (0.5 s) before the track's start, at 2, 10 and 5 ms.
    for name, period_s in (("ImuAccel", 0.002), ("WheelSpeeds", 0.010),
                           ("SuspensionTravel", 0.005)):
        times = np.array([t for t, _ in by_name[name]])
        assert times[0] == pytest.approx(-0.5)
        np.testing.assert_allclose(np.diff(times), period_s, atol=1e-9)
    on_track = [m for m in frames if m.timestamp >= -1e-9]
    accel, rate, wheels = decoded_signals(on_track, CODEC)
    np.testing.assert_allclose(accel, record.imu_accel_mps2, atol=0.0025 / 2 + 1e-9)
    np.testing.assert_allclose(rate, record.imu_rate_radps, atol=np.deg2rad(0.03125) / 2)
    np.testing.assert_allclose(wheels, record.wheel_speed_mps[::5], atol=0.005 + 1e-9)
    travel = np.array([[d.values[s] for s in TRAVEL_SIGNALS] for t, d
                       in by_name["SuspensionTravel"] if t >= -1e-9])
    truth_mm = record.extras["suspension_travel_m"][::5][:, :] * 1e3  # 5 ms = every 2.5
    # Travel frames at 0, 5, 10 ms ... and the record at 0, 2, 4 ms ...: compare at 0, 10, 20.
    np.testing.assert_allclose(travel[::2], truth_mm[: len(travel[::2])], atol=0.025 + 1e-6)
    assert np.ptp(travel) > 10  # Track A moves the suspension by centimetres


def test_a_command_acts_from_the_next_plant_cycle_and_a_bad_one_is_held():
    commands = [(0.1, (0.5, 0.6, 0.7, 0.8), False), (0.2, (2.0, 2.0, 2.0, 2.0), True),
                (0.3, (0.0, 0.1, 0.2, 0.3), False)]
    plant, _, seen = run_plant(commands)
    at = dict((round(t, 6), c) for t, c in seen)
    np.testing.assert_allclose(at[0.1], 1.0)  # sent after the plant's cycle at 0.1 s
    np.testing.assert_allclose(at[0.101], [0.5, 0.6, 0.7, 0.8], atol=0.001)
    np.testing.assert_allclose(at[0.25], [0.5, 0.6, 0.7, 0.8], atol=0.001)  # corrupt: held
    np.testing.assert_allclose(at[0.301], [0.0, 0.1, 0.2, 0.3], atol=0.001)
    assert plant.commands == 2 and plant.command_rejects == {"bad_crc": 1}
    record = plant.record()
    cmd = record.extras["damper_current_cmd_a"]
    eff = record.extras["damper_current_a"]
    k = round(0.25 * 500)
    np.testing.assert_allclose(cmd[k], [0.5, 0.6, 0.7, 0.8], atol=0.001)
    # The coil lags: 150 ms (6 time constants) after the step from 1.0 A it has settled.
    np.testing.assert_allclose(eff[k], cmd[k], atol=0.01)
    assert abs(eff[round(0.11 * 500), 3] - 1.0) > 0.02  # 9 ms in, on its way


def test_a_plant_stopped_in_its_lead_in_says_so_in_one_line():
    """Stopped before the first track sample (a Ctrl-C or SIGTERM right after the start),
    there is no drive: a user-facing error, not an IndexError from an empty array."""
    clock = ManualClock(-SCENARIO.lead_in_s)
    plant = PlantNode(SCENARIO, MRDamperParams(), clock=clock, contract=CODEC.contract,
                      open_bus=lambda: StampedVirtualBus(clock, channel=f"lead-{id(clock)}"))
    plant.start()
    for _ in range(10):  # 10 ms of the lead-in, far from the track's start
        plant.cycle()
        clock.advance(0.001)
    with pytest.raises(HilError, match="lead-in, before the track began"):
        plant.record()


def test_the_lockstep_bus_filters_at_the_sender_and_copies_per_receiver():
    """A node's virtual bus queues only the ids it reads (as its kernel filters would on
    SocketCAN), so a zero-timeout read finds every frame it wants behind any it does not;
    each receiver gets its own frame with the sender's clock time; an unfiltered bus gets
    all."""
    import can

    from hil.harness.loop.closed_loop import frame_ids

    clock = ManualClock(1.25)
    channel = f"filter-test-{id(clock)}"
    sender = StampedVirtualBus(clock, channel=channel)
    wanted = frame_ids(CODEC.contract, ["DamperCmd"])
    picky = StampedVirtualBus(clock, wanted, channel=channel)
    everything = StampedVirtualBus(clock, channel=channel)
    deaf = StampedVirtualBus(clock, (), channel=channel)
    (cmd_id,) = wanted
    try:
        for fid in (0x0A0, cmd_id, 0x7E0, cmd_id):
            sender.send(can.Message(arbitration_id=fid, is_extended_id=False,
                                    data=bytes([fid & 0xFF] * 8)))
        got = [picky.recv(0) for _ in range(3)]
        assert [m.arbitration_id for m in got[:2]] == [cmd_id, cmd_id] and got[2] is None
        assert all(m.timestamp == 1.25 and m.is_rx and m.channel == channel for m in got[:2])
        assert got[0].data == bytearray([cmd_id & 0xFF] * 8)
        all_ids = [everything.recv(0).arbitration_id for _ in range(4)]
        assert all_ids == [0x0A0, cmd_id, 0x7E0, cmd_id] and everything.recv(0) is None
        assert deaf.recv(0) is None
        sender.send(can.Message(arbitration_id=cmd_id, is_extended_id=False, data=b"\x01"))
        again, everything_copy = picky.recv(0), everything.recv(0)
        assert again is not everything_copy and again.data == everything_copy.data
        again.data[0] = 9  # one receiver's frame is its own
        assert everything_copy.data[0] == 1
    finally:
        for bus in (sender, picky, everything, deaf):
            bus.shutdown()


def test_a_full_lockstep_queue_raises_after_the_others_have_the_frame():
    """As python-can's virtual bus: a receiver whose queue is full makes the send raise,
    and every other receiver still gets the frame."""
    import can

    clock = ManualClock(0.0)
    channel = f"full-test-{id(clock)}"
    sender = StampedVirtualBus(clock, channel=channel)
    small = StampedVirtualBus(clock, channel=channel, rx_queue_size=1)
    other = StampedVirtualBus(clock, channel=channel)
    msg = can.Message(arbitration_id=0x090, is_extended_id=False, data=bytes(8))
    try:
        sender.send(msg)
        with pytest.raises(can.CanOperationError):
            sender.send(msg, timeout=0.0)
        assert [other.recv(0) is not None for _ in range(3)] == [True, True, False]
        assert small.recv(0) is not None and small.recv(0) is None
    finally:
        for bus in (sender, small, other):
            bus.shutdown()
