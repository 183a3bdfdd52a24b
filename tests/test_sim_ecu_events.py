"""The event law's level: an excess over the road's own running level, held a while."""

from __future__ import annotations

import numpy as np
import pytest

from sim_ecu.control import ControlConfig
from sim_ecu.events import EventLevel

CFG = ControlConfig(preview_law="event", event_on_db=3.0, event_full_db=13.0,
                    event_baseline_s=2.0, event_hold_s=0.3)


def run(levels_db, cfg=CFG, dt_s=0.01):
    ev = EventLevel(cfg)
    return [ev.update(k * dt_s, np.full((3, 4), db)) for k, db in enumerate(levels_db)]


def test_a_steady_road_reads_as_nothing_new_however_loud_it_is():
    for road_db in (-60.0, 0.0, 20.0):  # smooth, rough, very rough
        assert max(run([road_db] * 300)) == 0.0


def test_a_jump_over_the_running_level_is_an_event_in_proportion():
    out = run([0.0] * 500 + [8.0] + [30.0])
    assert out[500] == pytest.approx(0.5, abs=0.01)  # 8 dB over a 0 dB road: half
    assert out[501] == 1.0


def test_the_level_is_held_then_released():
    out = run([0.0] * 500 + [30.0] + [0.0] * 60)
    held = out[501:531]  # 0.3 s at 10 ms
    assert min(held) == 1.0
    assert out[-1] == 0.0


def test_a_mode_far_below_heave_counts_by_its_own_level():
    ev = EventLevel(CFG)
    e = np.zeros((3, 4))
    e[1] = -40.0  # pitch 40 dB under heave
    for k in range(300):
        ev.update(k * 0.01, e)
    bump = e.copy()
    bump[1, 0] = -25.0  # pitch body band up 15 dB: still far below heave's level
    assert ev.update(3.0, bump) == 1.0


def test_the_running_level_follows_a_road_that_gets_rougher():
    out = run([0.0] * 300 + [10.0] * 2000)
    assert out[300] > 0.5
    assert out[-1] == 0.0  # after 20 s (10 time constants) the rougher road is the norm
