"""The ECU's control laws: each mode's currents, within the limits."""

from __future__ import annotations

import numpy as np
import pytest

from hil.sim.mr_damper import MRDamperParams
from sim_ecu.control import (
    HEAVE,
    PITCH,
    ControlConfig,
    StopClearance,
    currents_for,
    preview_currents,
    scheduled_sky_ns_per_m,
    skyhook_currents,
    stop_guard_currents,
)
from sim_ecu.modes import DamperMode

# The laws under test with round parameters (not the shipped defaults, which the development
# runs of docs/ecu.md chose).
CFG = ControlConfig(skyhook_ns_per_m=10000.0, preview_current_a=2.0, preview_law="floor",
                    groundhook_share=0.0, stop_guard_m=0.0)
DAMPER = MRDamperParams()
QUIET = np.full((3, 4), -60.0)
STILL = np.zeros(4)


def test_fixed_modes():
    v = np.array([0.3, -0.2, 0.1, 0.0])
    for mode, want in ((DamperMode.HARD_FAULT, 0.0), (DamperMode.FAILSAFE, 1.0),
                       (DamperMode.PASSIVE, 0.25)):
        np.testing.assert_array_equal(currents_for(mode, CFG, DAMPER, v, v, None), want)


def test_skyhook_gives_the_sky_force_where_the_damper_can_and_the_minimum_where_not():
    v_body = np.array([0.2, 0.2, -0.1, 0.8])
    v_rel = np.array([0.3, -0.3, -0.2, 0.01])  # FR pushes the wrong way: minimum current
    i = skyhook_currents(v_body, v_rel, CFG, DAMPER)
    assert i[1] == pytest.approx(0.0, abs=1e-4)
    force = DAMPER.force_at_n(v_rel, i)
    # FL and RL: the damper force is the skyhook force -c_sky * v_body (2 kN and 1 kN), to
    # within what 16 halvings of the current range leave (under 1 N here).
    np.testing.assert_allclose(force[[0, 2]], -CFG.skyhook_ns_per_m * v_body[[0, 2]], atol=1)
    # RR: 8 kN demanded at 1 cm/s is beyond the firmest damper (2.7 kN): it saturates at 2 A.
    assert i[3] == pytest.approx(2.0, abs=1e-3)


def test_preview_maps_the_loudest_mode_band_onto_all_corners():
    energy = QUIET.copy()
    energy[0, 2] = 0.0  # heave 8-15 Hz half way between -10 and +10 dB
    np.testing.assert_allclose(preview_currents(energy, CFG), 1.0)
    energy[1, 0] = 20.0  # pitch 0-3 Hz beyond full
    np.testing.assert_allclose(preview_currents(energy, CFG), 2.0)
    np.testing.assert_allclose(preview_currents(QUIET, CFG), 0.0)
    energy = QUIET.copy()
    energy[0, 3] = 20.0  # 15-20 Hz is not a band the law reads
    np.testing.assert_allclose(preview_currents(energy, CFG), 0.0)


def test_preview_is_at_least_skyhook_and_falls_back_without_energies():
    v_body = np.array([0.4, 0.0, 0.0, 0.05])
    v_rel = np.array([0.05, 0.1, -0.1, -0.2])
    sky = skyhook_currents(v_body, v_rel, CFG, DAMPER)
    assert sky[0] > 0.5 and sky[3] == pytest.approx(0.0, abs=1e-4)
    energy = QUIET.copy()
    energy[0, 0] = -5.0  # a quarter: 0.5 A
    got = currents_for(DamperMode.PREVIEW, CFG, DAMPER, v_body, v_rel, energy)
    np.testing.assert_allclose(got, np.maximum(sky, 0.5))
    np.testing.assert_allclose(currents_for(DamperMode.PREVIEW, CFG, DAMPER, v_body, v_rel,
                                            None), sky)
    np.testing.assert_allclose(currents_for(DamperMode.SKYHOOK, CFG, DAMPER, v_body, v_rel,
                                            energy), sky)


@pytest.mark.parametrize("bad", [dict(current_max_a=0.0), dict(passive_current_a=3.0),
                                 dict(preview_full_db=-20.0), dict(skyhook_ns_per_m=-1.0),
                                 dict(failsafe_current_a=float("nan"))])
def test_configuration_is_checked(bad):
    with pytest.raises(ValueError):
        ControlConfig(**bad)


def test_the_schedule_law_firms_for_body_motion_and_softens_for_harsh_input():
    cfg = ControlConfig(preview_law="schedule", preview_body_gain=1.0, preview_harsh_soften=0.5,
                        skyhook_ns_per_m=10000.0)
    energy = QUIET.copy()
    assert scheduled_sky_ns_per_m(energy, cfg) == pytest.approx(cfg.skyhook_ns_per_m)
    energy[HEAVE, 0] = 10.0  # body band full: twice c_sky
    assert scheduled_sky_ns_per_m(energy, cfg) == pytest.approx(2 * cfg.skyhook_ns_per_m)
    energy[HEAVE, 1] = 0.0  # 3-8 Hz half way: x (1 - 0.25)
    assert scheduled_sky_ns_per_m(energy, cfg) == pytest.approx(1.5 * cfg.skyhook_ns_per_m)
    energy[PITCH, 2] = 20.0  # pitch and roll do not steer the schedule
    assert scheduled_sky_ns_per_m(energy, cfg) == pytest.approx(1.5 * cfg.skyhook_ns_per_m)
    v_body, v_rel = np.array([0.1, 0.1, -0.1, 0.1]), np.array([0.2, -0.2, -0.2, 0.2])
    got = currents_for(DamperMode.PREVIEW, cfg, DAMPER, v_body, v_rel, energy)
    np.testing.assert_allclose(got, skyhook_currents(
        v_body, v_rel, cfg, DAMPER, 1.5 * cfg.skyhook_ns_per_m))
    assert got[0] > skyhook_currents(v_body, v_rel, cfg, DAMPER)[0]
    with pytest.raises(ValueError, match="preview_law"):
        ControlConfig(preview_law="groundhook")
    with pytest.raises(ValueError, match="preview_harsh_soften"):
        ControlConfig(preview_harsh_soften=1.5)


def test_groundhook_share_follows_the_wheel_and_one_half_mixes_both():
    v_body = np.array([0.0, 0.0, 0.2, 0.2])
    v_rel = np.array([0.3, -0.3, 0.3, 0.1])  # wheel velocity = body - rel
    pure_ground = ControlConfig(skyhook_ns_per_m=10000.0, groundhook_share=1.0)
    i = skyhook_currents(v_body, v_rel, pure_ground, DAMPER)
    # FL: wheel moving down (-0.3) while extending: a groundhook force pushes the wheel up,
    # the body down: reachable, |F| = c·|v_wheel|.
    force = DAMPER.force_at_n(v_rel, i)
    assert force[0] == pytest.approx(-10000.0 * 0.3, rel=1e-3)
    # FR: wheel moving up while compressing: the force would pull the wheel down: reachable.
    assert force[1] == pytest.approx(10000.0 * 0.3, rel=1e-3)
    # RR: half sky, half ground: demand c·(0.5·0.2 - 0.5·0.1) = c·0.05 against extension
    # (firmer than 0 A gives at 0.1 m/s, so reachable).
    half = ControlConfig(skyhook_ns_per_m=10000.0, groundhook_share=0.5)
    f_half = DAMPER.force_at_n(v_rel, skyhook_currents(v_body, v_rel, half, DAMPER))
    assert abs(DAMPER.force_at_n(v_rel[3], 0.0)) < 500.0
    assert f_half[3] == pytest.approx(-500.0, rel=1e-3)


def test_the_stop_guard_firms_a_damper_running_out_of_travel_and_only_that_one():
    clearance = StopClearance(bump_m=(0.08,) * 4, rebound_m=(0.10,) * 4)
    cfg = ControlConfig(stop_guard_m=0.04, groundhook_share=0.0)
    travel = np.array([-0.06, -0.06, 0.09, 0.0])  # FL, FR 2 cm from the bump stop
    v_rel = np.array([-0.5, 0.5, 0.2, -0.2])  # FL toward it, FR away; RL 1 cm from rebound
    i = stop_guard_currents(travel, v_rel, clearance, cfg)
    np.testing.assert_allclose(i, [1.0, 0.0, 1.5, 0.0])  # half, none, three quarters, none
    off = stop_guard_currents(travel, v_rel, clearance, ControlConfig(stop_guard_m=0.0))
    np.testing.assert_array_equal(off, 0.0)
    # In a cycle: skyhook's current, raised where the guard asks for more.
    got = currents_for(DamperMode.SKYHOOK, cfg, DAMPER, STILL, v_rel, None, travel_m=travel,
                       clearance=clearance)
    np.testing.assert_allclose(got, [1.0, 0.0, 1.5, 0.0])
    assert np.all(currents_for(DamperMode.FAILSAFE, cfg, DAMPER, STILL, v_rel, None,
                               travel_m=travel, clearance=clearance) == 1.0)


def test_event_law_floors_every_corner_by_the_level_over_skyhook():
    cfg = ControlConfig(preview_law="event", event_current_a=1.2, event_sky_ns_per_m=0.0)
    v = np.array([0.3, -0.2, 0.1, 0.0])
    quiet = currents_for(DamperMode.PREVIEW, cfg, DAMPER, v, v, QUIET, event_level=0.0)
    np.testing.assert_allclose(quiet, 0.0)  # no sky gain, no event: the softest
    half = currents_for(DamperMode.PREVIEW, cfg, DAMPER, v, v, QUIET, event_level=0.5)
    np.testing.assert_allclose(half, 0.6)
    # A fallback to skyhook ignores the level.
    sky = currents_for(DamperMode.SKYHOOK, cfg, DAMPER, v, v, QUIET, event_level=1.0)
    np.testing.assert_allclose(sky, skyhook_currents(v, v, cfg, DAMPER))


@pytest.mark.parametrize("key, value", [("groundhook_share", 1.5), ("stop_guard_m", -0.01),
                                        ("event_baseline_s", 0.0), ("event_full_db", 3.0),
                                        ("event_current_a", 3.0), ("event_hold_s", -1.0)])
def test_bad_event_and_guard_parameters_are_refused(key, value):
    with pytest.raises(ValueError, match=key):
        ControlConfig(**{key: value})
