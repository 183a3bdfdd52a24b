"""RateKeeper on an injected clock (hil/ratekeeper.py) and the clocks themselves (hil/clock.py)."""

from __future__ import annotations

import math
import random
import time

import pytest

from hil.clock import ManualClock, MonotonicClock
from hil.ratekeeper import RateKeeper

#: Against the wall clock (threads, processes, real sleeps): scripts/beside_busy_loop.sh
#: runs these beside a busy loop.
pytestmark = pytest.mark.realtime

# 2**-9 s: a binary-exact period, so ``start + k * period`` has no rounding at all and any
# difference from the grid is the keeper's logic, not floating point.
EXACT_PERIOD = 1 / 512


# ----------------------------------------------------------------------- on-time cycles
def test_short_cycles_sleep_to_the_grid_exactly_over_10000_cycles() -> None:
    rng = random.Random(1234)
    start = 100.0
    clock = ManualClock(start)
    keeper = RateKeeper(EXACT_PERIOD, clock)
    assert keeper.deadline_s == start
    for k in range(1, 10_001):
        clock.advance(rng.uniform(0.0, 0.95) * EXACT_PERIOD)  # irregular but short work
        assert keeper.wait() == 0
        assert clock.now() == start + k * EXACT_PERIOD
        assert keeper.deadline_s == start + k * EXACT_PERIOD
    assert keeper.cycles == 10_000
    assert keeper.missed_total == 0


def test_short_cycles_with_decimal_period_do_not_drift() -> None:
    # 1 ms is not representable in binary; deadlines may differ from start + k * period by
    # rounding only, never by the accumulated work time.
    rng = random.Random(99)
    clock = ManualClock(0.0)
    keeper = RateKeeper(0.001, clock)
    for k in range(1, 10_001):
        clock.advance(rng.uniform(0.0, 0.0009))
        assert keeper.wait() == 0
        assert clock.now() == pytest.approx(k * 0.001, abs=1e-9)
    assert keeper.missed_total == 0


def test_deadlines_stay_on_grid_at_realistic_monotonic_time() -> None:
    start, period = 86_400.0, 0.001
    clock = ManualClock(start)
    keeper = RateKeeper(period, clock)
    for k in range(1, 10_001):
        clock.advance(0.0004)
        keeper.wait()
        assert abs(keeper.deadline_s - (start + k * period)) <= 1e-9, k


def test_wait_returns_zero_when_on_time_and_reports_lag() -> None:
    clock = ManualClock(10.0)
    keeper = RateKeeper(0.25, clock)
    clock.advance(0.1)
    assert keeper.wait() == 0
    assert keeper.last_lag_s == pytest.approx(0.1)
    assert clock.now() == 10.25
    # finishing exactly on the next deadline is still on time
    clock.advance(0.25)
    assert keeper.wait() == 0
    assert clock.now() == 10.5
    assert keeper.cycles == 2


def test_explicit_start() -> None:
    clock = ManualClock(0.0)
    keeper = RateKeeper(0.5, clock, start_s=3.0)
    assert keeper.deadline_s == 3.0
    assert keeper.wait() == 0
    assert clock.now() == 3.5


# -------------------------------------------------------------------------- overruns
def test_overrun_by_two_and_a_half_periods_misses_three() -> None:
    # The cycle starts at t=0 and should end by the next deadline t=P; it overruns that by
    # 2.5 P and ends at 3.5 P. The deadlines P, 2P and 3P are all past: 3 missed, and the
    # next cycle starts at 4P (on the grid, in the future), not back to back.
    period = 0.25
    clock = ManualClock(0.0)
    keeper = RateKeeper(period, clock)
    clock.advance(3.5 * period)
    assert keeper.wait() == 3
    assert keeper.last_lag_s == 3.5 * period
    assert keeper.deadline_s == 4 * period
    assert clock.now() == 4 * period
    assert keeper.missed_total == 3
    # the following short cycle is on time and on the grid
    clock.advance(0.1 * period)
    assert keeper.wait() == 0
    assert clock.now() == 5 * period


def test_cycle_lasting_two_and_a_half_periods_misses_two() -> None:
    # Ends at 2.5 P: deadlines P and 2P are past, 3P is ahead.
    clock = ManualClock(0.0)
    keeper = RateKeeper(1.0, clock)
    clock.advance(2.5)
    assert keeper.wait() == 2
    assert keeper.deadline_s == 3.0
    assert clock.now() == 3.0


def test_missed_total_accumulates_and_grid_is_kept() -> None:
    period = 0.125
    start = 7.0
    clock = ManualClock(start)
    keeper = RateKeeper(period, clock)
    total = 0
    # (work time of the cycle in periods, deadlines missed): a cycle ending past its own
    # deadline by x periods skips ceil(x) deadlines.
    for work_periods, expected in [(2.5, 2), (0.5, 0), (5.25, 5), (3.75, 3), (1.0, 0), (1.2, 1)]:
        before = keeper.deadline_s
        assert clock.now() == before
        clock.advance(work_periods * period)
        missed = keeper.wait()
        assert missed == expected, work_periods
        total += missed
        assert keeper.missed_total == total
        assert keeper.deadline_s == before + (1 + missed) * period
        k = (keeper.deadline_s - start) / period
        assert k == int(k)  # still on start + k * period
        assert clock.now() == keeper.deadline_s
    assert keeper.missed_total == 11
    assert keeper.cycles == 6


def test_deadline_exactly_at_now_is_not_skipped() -> None:
    clock = ManualClock(0.0)
    keeper = RateKeeper(0.5, clock)
    clock.advance(1.0)  # deadline 0.5 is past, deadline 1.0 is now
    assert keeper.wait() == 1
    assert keeper.deadline_s == 1.0


def test_next_deadline_after_an_overrun_is_in_the_future() -> None:
    rng = random.Random(7)
    clock = ManualClock(0.0)
    keeper = RateKeeper(EXACT_PERIOD, clock)
    for _ in range(2000):
        clock.advance(rng.uniform(0.0, 6.0) * EXACT_PERIOD)
        before = clock.now()
        missed = keeper.wait()
        assert keeper.deadline_s >= before
        assert keeper.deadline_s - before <= EXACT_PERIOD
        assert missed >= 0
        assert (keeper.deadline_s / EXACT_PERIOD).is_integer()
    assert keeper.cycles == 2000


@pytest.mark.parametrize("period", [0.0, -1.0, math.nan, math.inf, -math.inf])
def test_invalid_periods(period: float) -> None:
    with pytest.raises(ValueError):
        RateKeeper(period, ManualClock())


# ------------------------------------------------------------------------------ clocks
def test_manual_clock_advance_and_sleep() -> None:
    clock = ManualClock(5.0)
    assert clock.now() == 5.0
    clock.advance(0.0)
    assert clock.now() == 5.0
    clock.advance(1.5)
    assert clock.now() == 6.5
    clock.sleep_until(8.0)
    assert clock.now() == 8.0
    clock.sleep_until(2.0)  # a past deadline does not move time back
    assert clock.now() == 8.0
    assert ManualClock().now() == 0.0


def test_manual_clock_rejects_negative_advance() -> None:
    clock = ManualClock(1.0)
    with pytest.raises(ValueError):
        clock.advance(-0.001)
    assert clock.now() == 1.0


def test_monotonic_clock_past_deadline_returns_without_sleeping(monkeypatch) -> None:
    clock = MonotonicClock()
    calls: list[float] = []
    monkeypatch.setattr(time, "sleep", calls.append)
    clock.sleep_until(clock.now() - 1.0)
    clock.sleep_until(0.0)
    assert calls == []


def test_monotonic_clock_does_not_return_before_deadline() -> None:
    clock = MonotonicClock()
    deadline = clock.now() + 0.020
    clock.sleep_until(deadline)
    assert clock.now() >= deadline
    assert time.monotonic() >= deadline


def test_monotonic_clock_is_monotonic() -> None:
    clock = MonotonicClock()
    samples = [clock.now() for _ in range(1000)]
    assert samples == sorted(samples)


def test_rate_keeper_on_monotonic_clock_does_not_run_early() -> None:
    clock = MonotonicClock()
    keeper = RateKeeper(0.005, clock)
    start = keeper.deadline_s
    for k in range(1, 5):
        keeper.wait()
        assert clock.now() >= keeper.deadline_s
        assert keeper.deadline_s >= start + k * 0.005 - 1e-12


def test_advance_moves_to_the_next_deadline_without_sleeping() -> None:
    clock = ManualClock(0.0)
    keeper = RateKeeper(0.01, clock)
    assert keeper.advance() == 0 and keeper.deadline_s == pytest.approx(0.01)
    assert clock.now() == 0.0  # no sleep: the caller works until the deadline itself
    clock.advance(0.035)  # the cycle ran past three more deadlines' start
    assert keeper.advance() == 2 and keeper.deadline_s == pytest.approx(0.04)
    assert keeper.missed_total == 2 and keeper.cycles == 2


def test_shift_moves_the_grid_and_keeps_it_a_grid() -> None:
    clock = ManualClock(0.0)
    keeper = RateKeeper(0.01, clock)
    keeper.shift(-0.0017)
    deadlines = []
    for _ in range(1000):
        keeper.wait()
        deadlines.append(keeper.deadline_s)
    # start + k·period with the shifted start: no drift however many cycles pass.
    assert deadlines[-1] == pytest.approx(1000 * 0.01 - 0.0017, abs=1e-12)
    assert keeper.missed_total == 0
