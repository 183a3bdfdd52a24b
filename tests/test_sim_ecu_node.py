"""``hil ecu``'s node on recorded traffic: DamperCmd every cycle, DamperStatus every 20 ms
and at each mode change, decoded by cantools straight from the DBC; each prediction fault
shows in the frames of the cycle that sees it."""

from __future__ import annotations

import cantools
import numpy as np
import pytest

from dbc import DEFAULT_DBC_PATH
from hil.canbus.replay import ReplayBus
from hil.clock import ManualClock
from sim_ecu.config import EcuConfig
from sim_ecu.node import EcuNode
from tests.ecu_traffic import CODEC, traffic

DB = cantools.database.load_file(str(DEFAULT_DBC_PATH))
CMD, STATUS = DB.get_message_by_name("DamperCmd"), DB.get_message_by_name("DamperStatus")
CURRENTS = ("DamperCurrentFL_A", "DamperCurrentFR_A", "DamperCurrentRL_A", "DamperCurrentRR_A")
#: Heave 0-3 Hz at 0 dB: the feed-forward's half-way point, 1.0 A on every corner.
LOUD = np.array([[0.0, -30.0, -40.0, -50.0], [-40.0] * 4, [-40.0] * 4])


def run_node(frames, t_end_s: float, **config):
    clock = ManualClock(0.0)
    bus = ReplayBus(frames, clock)
    # Pure skyhook and the floor law, whose 1.0 A for LOUD (a 2 A floor at full level)
    # marks preview on the bus; the shipped event law and stop guard have their own tests.
    cfg = EcuConfig(interface="virtual", status_every_s=0.0).with_overrides(
        {"duration_s": t_end_s, "control.preview_current_a": 2.0,
         "control.preview_law": "floor", "control.skyhook_ns_per_m": 5000.0,
         "control.groundhook_share": 0.0, "control.stop_guard_m": 0.0, **config})
    node = EcuNode(cfg, open_bus=lambda: bus, clock=clock, contract=CODEC.contract,
                   wall=clock.now, keep_history=True)
    node.run()
    cmds = [(m.timestamp, CMD.decode(m.data)) for m in bus.sent
            if m.arbitration_id == CMD.frame_id]
    status = [(m.timestamp, STATUS.decode(m.data, decode_choices=False)) for m in bus.sent
              if m.arbitration_id == STATUS.frame_id]
    return node, cmds, status


def currents(decoded) -> np.ndarray:
    return np.array([decoded[s] for s in CURRENTS])


def test_commands_every_cycle_and_status_every_20_ms():
    node, cmds, status = run_node(traffic(2.0, energy_db=LOUD, motion=True), 2.0)
    assert node.controller.cycles == 400
    assert len(cmds) == 401  # + the final fail-safe command
    times = np.array([t for t, _ in cmds[:-1]])
    np.testing.assert_allclose(np.diff(times), 0.005, atol=1e-9)
    periodic = [t for t, _ in status if abs(t / 0.02 - round(t / 0.02)) < 1e-6]
    assert len(periodic) >= 99
    # Preview from 0.5 s on: every corner at least the 1.0 A feed-forward, status says so.
    late = [(t, d) for t, d in cmds[:-1] if t > 0.55]
    assert all(currents(d).min() >= 1.0 - 0.002 for _, d in late)
    assert all(d["DamperMode"] == 2 for t, d in status[:-1] if t > 0.55)
    final = currents(cmds[-1][1])
    np.testing.assert_allclose(final, 1.0, atol=0.002)
    assert status[-1][1]["DamperMode"] == 3


def test_skyhook_currents_follow_the_body_where_the_dampers_can_push():
    node, cmds, _ = run_node(traffic(3.0, motion=True), 3.0, mode="skyhook")
    hist = node.history[200:]  # after the estimator has settled
    v_body = np.array([h.body_velocity_mps[0] for h in hist])
    v_rel = np.array([h.relative_velocity_mps[0] for h in hist])
    i = np.array([h.currents_a[0] for h in hist])
    can_push = v_body * v_rel > 0
    assert 0.3 < can_push.mean() < 0.9  # in phase, with the estimator's lead
    assert np.all(i[~can_push] < 1e-3)
    # Where it can, the damper gives the sky force c_sky·|v_body| (about 2 kN at the crest,
    # some 0.27 A at these speeds) as far as its softest and firmest allow, to the 1 N that
    # 16 bisection steps leave.
    damper, c_sky = node.config.damper, node.config.control.skyhook_ns_per_m
    softest, firmest = (np.abs(f) for f in damper.force_range_n(v_rel[can_push]))
    want = np.clip(c_sky * np.abs(v_body[can_push]), softest, firmest)
    force = np.abs(damper.force_at_n(v_rel[can_push], i[can_push]))
    np.testing.assert_allclose(force, want, atol=1.0)
    assert (want > softest + 100).mean() > 0.5  # mostly the law, not the floor
    assert i[can_push].max() > 0.2
    # What went on the bus is what the controller decided, to the DBC's 2 mA.
    np.testing.assert_allclose(currents(cmds[300][1]), node.history[300].currents_a,
                               atol=0.0011)


@pytest.mark.parametrize("fault, bit", [
    (dict(predictions_until_s=1.0), "FaultPredStale"),
    (dict(corrupt_at_s=1.0), "FaultPredE2E"),
    (dict(invalid_from_s=1.0), "FaultPredInvalid"),
])
@pytest.mark.parametrize("law", ["floor", "axle"])
def test_a_prediction_fault_shows_in_the_frames_of_the_cycle_that_sees_it(fault, bit, law):
    node, cmds, status = run_node(traffic(2.0, energy_db=LOUD, motion=True, **fault), 2.0,
                                  **{"control.preview_law": law})
    change = next(t for t, d in status if t > 0.9 and d["DamperMode"] == 1)
    seen = 1.041 if bit == "FaultPredStale" else 1.001  # the last set + 50 ms, or the bad one
    assert seen <= change <= seen + 0.005 + 1e-9
    frame = dict(status)[change]
    assert frame[bit] == 1 and frame["ModeTransitions"] >= 2
    # The same cycle's command is skyhook's: the 1.0 A floor is gone where it cannot push.
    cmd = dict(cmds)[change]
    hist = next(h for h in node.history if abs(h.time_s - change) < 1e-9)
    np.testing.assert_allclose(currents(cmd), hist.currents_a, atol=0.0011)
    later = [currents(d) for t, d in cmds if change <= t < change + 0.3]
    assert min(c.min() for c in later) < 0.01
    transition = node.controller.modes.transitions[-2 if bit == "FaultPredE2E" else -1]
    assert transition.new.name == "SKYHOOK" and bit in transition.faults


def test_a_lost_imu_commands_the_fail_safe_current():
    _, cmds, status = run_node(traffic(1.5, imu_until_s=1.0, motion=True), 1.5,
                                  mode="skyhook")
    change = next(t for t, d in status if d["DamperMode"] == 3 and t > 0.9)
    assert 0.998 + 0.020 <= change <= 0.998 + 0.025 + 1e-9
    assert dict(status)[change]["FaultImuLost"] == 1
    np.testing.assert_allclose(currents(dict(cmds)[change]), 1.0, atol=0.002)


def test_a_spoofed_prediction_with_a_stale_counter_is_rejected_and_counted():
    # Another node replays a PredHeave it recorded 30 ms earlier (a valid frame, its CRC
    # right for its counter) with loud energies the daemon never predicted.
    frames = traffic(2.0, motion=True)
    heave_id = CODEC.contract.message("PredHeave").frame_id
    genuine = [m for m in frames if m.arbitration_id == heave_id]
    now = next(m for m in genuine if m.timestamp > 1.0)
    stale_counter = (CODEC.decode(now).counter - 3) % 16
    values = {band: 30.0 for band in CODEC.decode(now).values}  # +30 dB in every band
    spoof = CODEC.encode("PredHeave", values, stale_counter, timestamp=now.timestamp + 0.0005
                         ).message
    node, _, status = run_node(sorted([*frames, spoof], key=lambda m: m.timestamp), 2.0)
    faults = node.listener.store.fault_counts
    assert faults.get("counter_jump", 0) >= 1, faults  # rejected, counted by kind
    # Its energies never became the prediction the ECU acts on.
    assert node.listener.latest is not None
    assert node.listener.latest.energy_db.max() < 0.0
    # The ECU, in preview until then, fell back to skyhook at the cycle that saw it, with
    # the E2E bit.
    assert [d for t, d in status if t < spoof.timestamp][-1]["DamperMode"] == 2
    change = next(t for t, d in status if t > 1.0 and d["DamperMode"] == 1)
    assert change - spoof.timestamp <= 0.005 + 1e-9
    assert dict(status)[change]["FaultPredE2E"] == 1


def test_the_stop_guard_reads_the_travel_frames_and_the_loaded_vans_clearances():
    # The traffic's travel swings +-TRAVEL_MM; a guard wider than the clearance left at the
    # swing's ends firms the dampers there, in whichever direction they move.
    node, _, _ = run_node(traffic(2.0, motion=True), 2.0, mode="skyhook",
                          **{"control.stop_guard_m": 0.2, "control.skyhook_ns_per_m": 0.0})
    clearance = node.controller.clearance
    assert clearance is not None and 0.05 < clearance.bump_m[0] < 0.12
    hist = node.history[200:]
    i = np.array([h.currents_a for h in hist])
    assert node.controller.travel_m is not None and node.controller.travel_m.shape == (4,)
    assert i.max() > 0.3  # the guard alone (no sky gain) commands current
    plain, _, _ = run_node(traffic(2.0, motion=True), 2.0, mode="skyhook",
                           **{"control.skyhook_ns_per_m": 0.0})
    assert max(h.currents_a.max() for h in plain.history[200:]) < 1e-3
