"""Wheelbase preview: the rear corners are given what their front corners met L/v earlier."""

from __future__ import annotations

import numpy as np
import pytest

from hil.sim.mr_damper import MRDamperParams
from sim_ecu.axle import AxlePreview
from sim_ecu.control import ControlConfig, StopClearance, currents_for
from sim_ecu.modes import DamperMode

DAMPER = MRDamperParams()
CLEAR = StopClearance((0.10, 0.10, 0.10, 0.10), (0.12, 0.12, 0.12, 0.12))
QUIET = np.full((3, 4), -60.0)
STILL = np.zeros(4)


def drive(preview: AxlePreview, front_travel_m, dt_s: float = 0.005, speed_mps: float = 5.0):
    """Push a front-travel sequence (the rear still), its rate by difference."""
    prev = 0.0
    for k, x in enumerate(front_travel_m):
        travel = np.array([x, -x, 0.0, 0.0])
        rate = (travel - np.array([prev, -prev, 0.0, 0.0])) / dt_s
        preview.push(k * dt_s, travel, rate, speed_mps)
        prev = x


def test_the_rear_sees_the_front_a_wheelbase_earlier_and_lead_ahead():
    axle = AxlePreview(wheelbase_m=5.0)
    x = np.where(np.arange(400) == 100, -0.05, 0.0)  # one 5 ms spike at t = 0.5 s
    drive(axle, x)
    assert axle.delay_s() == pytest.approx(1.0)  # 5 m at 5 m/s
    travel, _ = axle.rear_view(1.5, lead_s=0.0)  # 1.5 s - 1 s: the spike
    np.testing.assert_allclose(travel, [-0.05, 0.05])
    travel, _ = axle.rear_view(1.45, lead_s=0.05)  # the same instant, asked a lead early
    np.testing.assert_allclose(travel, [-0.05, 0.05])
    travel, _ = axle.rear_view(1.52, lead_s=0.0)  # later: the front was back at rest
    np.testing.assert_allclose(travel, [0.0, 0.0])
    travel, _ = axle.rear_view(1.508, lead_s=0.0, window_s=0.01)  # a window keeps the peak
    np.testing.assert_allclose(travel, [-0.05, 0.05])


def test_no_view_without_speed_or_history_that_old():
    axle = AxlePreview(wheelbase_m=5.0)
    assert axle.rear_view(0.0, 0.0) is None
    drive(axle, np.zeros(100))  # 0.5 s of history
    assert axle.rear_view(0.5, 0.0) is None  # it would need the front at -0.5 s
    slow = AxlePreview(wheelbase_m=5.0)
    drive(slow, np.zeros(400), speed_mps=0.5)  # standing (almost): no preview
    assert slow.delay_s() is None and slow.rear_view(2.0, 0.0) is None
    with pytest.raises(ValueError):
        AxlePreview(0.0)


def axle_cfg(**kw) -> ControlConfig:
    base = {"preview_law": "axle", "skyhook_ns_per_m": 0.0, "event_sky_ns_per_m": 0.0,
            "stop_guard_m": 0.0, "event_guard_m": 0.0, "axle_guard_m": 0.05,
            "groundhook_share": 0.0, "axle_mass_kg": 0.0, "axle_extend_a": 0.0}
    return ControlConfig(**{**base, **kw})


def test_the_rear_guard_firms_on_what_the_front_met_and_only_in_preview():
    cfg = axle_cfg()
    # the front corners were 1 cm from their bump stops, compressing at 1 m/s
    view = (np.array([-0.09, -0.09]), np.array([-1.0, -1.0]))
    i = currents_for(DamperMode.PREVIEW, cfg, DAMPER, STILL, STILL, QUIET, travel_m=STILL,
                     clearance=CLEAR, rear_view=view)
    np.testing.assert_allclose(i[:2], 0.0)  # the front corners have no preview of their own
    np.testing.assert_allclose(i[2:], 2.0 * (1 - 0.01 / 0.05))  # the linear guard's level
    for mode, energy in ((DamperMode.SKYHOOK, QUIET), (DamperMode.PREVIEW, None)):
        # skyhook (a fallback) or no prediction: the rear on its own sensors alone
        i = currents_for(mode, cfg, DAMPER, STILL, STILL, energy, travel_m=STILL,
                         clearance=CLEAR, rear_view=view)
        np.testing.assert_allclose(i, 0.0)


def test_a_rear_wheel_is_held_up_over_a_pit_its_front_wheel_fell_into():
    cfg = axle_cfg(axle_guard_m=0.0, axle_extend_a=1.5, axle_extend_m=0.03,
                   axle_extend_mps=0.5)
    pit = (np.array([0.05, 0.01]), np.array([1.0, 1.0]))  # FL 5 cm down and falling, FR 1 cm
    i = currents_for(DamperMode.PREVIEW, cfg, DAMPER, STILL, STILL, QUIET, travel_m=STILL,
                     clearance=CLEAR, rear_view=pit)
    np.testing.assert_allclose(i, [0.0, 0.0, 1.5, 0.0])


def test_a_rear_coil_is_let_go_before_its_wheel_falls_off_a_bump():
    cfg = axle_cfg(axle_guard_m=0.0, stop_guard_m=0.05, axle_release_m=0.04,
                   axle_extend_mps=0.5)
    travel = np.array([0.0, 0.0, -0.08, -0.08])  # the rear compressed, 2 cm from its stops
    rate = np.array([0.0, 0.0, -0.2, -0.2])  # still compressing: its own guard firms it
    top = (np.array([-0.06, -0.06]), np.array([1.0, 0.2]))  # FL falling off fast, FR slowly
    i = currents_for(DamperMode.PREVIEW, cfg, DAMPER, STILL, rate, QUIET, travel_m=travel,
                     clearance=CLEAR, rear_view=top, release_view=top)
    assert i[2] == 0.0 and i[3] == pytest.approx(2.0 * (1 - 0.02 / 0.05))


def test_the_gate_leaves_the_rear_alone_while_the_prediction_sees_nothing_new():
    cfg = axle_cfg(axle_gate_level=0.0)
    view = (np.array([-0.09, -0.09]), np.array([-1.0, -1.0]))
    for level, firm in ((0.0, False), (None, False), (0.2, True)):
        i = currents_for(DamperMode.PREVIEW, cfg, DAMPER, STILL, STILL, QUIET, travel_m=STILL,
                         clearance=CLEAR, rear_view=view, event_level=level)
        assert (i[2:] > 1.0).all() == firm, level
