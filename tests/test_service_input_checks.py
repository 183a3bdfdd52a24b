"""The plausibility checks on their own: stuck channels, full scale, a stream's timing."""

from __future__ import annotations

import numpy as np
import pytest

from hil.node.inputs import Entries
from service.input_checks import StreamTiming, StuckDetector, TimingConfig, at_full_scale

PERIOD_S = 0.002


def entries(frame_s, counters, rx_s=None) -> Entries:
    frame_s = np.asarray(frame_s, dtype=float)
    rx = frame_s if rx_s is None else np.asarray(rx_s, dtype=float)
    n = len(frame_s)
    return Entries(frame_s, rx, np.zeros(n), np.asarray(counters, dtype=np.int64) % 16,
                   np.zeros((n, 3)))


def regular(n: int, t0: float = 0.0, c0: int = 0, period: float = PERIOD_S) -> Entries:
    return entries(t0 + period * np.arange(n), c0 + np.arange(n))


# ---------------------------------------------------------------------------- stuck
GROUPS = ((0, 1, 2), (3, 4, 5))


def test_noise_is_never_stuck():
    rng = np.random.default_rng(1)
    detector = StuckDetector(GROUPS, limit_samples=10, axis_limit_samples=125)
    noise = np.round(rng.normal(0, 5, (50_000, 6))) * 0.03125  # 5 LSB of noise
    assert not any(detector.feed(noise[i:i + 5]) for i in range(0, len(noise), 5))


def test_a_frozen_message_is_found_at_the_limit_across_blocks():
    rng = np.random.default_rng(2)
    detector = StuckDetector(GROUPS, limit_samples=10, axis_limit_samples=125)
    block = rng.normal(0, 1, (40, 6))
    block[20:, 3:] = block[20, 3:]  # the gyro's three axes freeze at sample 20
    hits = [detector.feed(block[i:i + 3]) for i in range(0, 40, 3)]
    first = hits.index(True)
    # The 10th equal sample is sample 29, in the block of samples 27..29.
    assert first == 9 and not any(hits[:first]) and all(hits[first:])
    detector.reset()
    assert not detector.feed(np.full((9, 6), 0.5))  # 9 in a row is below the limit
    assert detector.feed(np.full((1, 6), 0.5))


def test_one_axis_needs_the_longer_limit():
    rng = np.random.default_rng(3)
    detector = StuckDetector(GROUPS, limit_samples=10, axis_limit_samples=125)
    block = rng.normal(0, 1, (300, 6))
    block[100:, 2] = 0.5  # AccelZ alone freezes at sample 100
    hits = [detector.feed(block[i:i + 5]) for i in range(0, 300, 5)]
    # The 125th equal sample is sample 224, in the block of samples 220..224.
    assert hits.index(True) == 44 and all(hits[44:])


def test_full_scale():
    full = np.array([156.9] * 3 + [34.9] * 3)
    ok = np.zeros((5, 6))
    assert not at_full_scale(ok, full) and not at_full_scale(np.zeros((0, 6)), full)
    ok[3, 2] = -156.905  # the negative rail counts too
    assert at_full_scale(ok, full)


# ---------------------------------------------------------------------------- timing
def timing(**kw) -> StreamTiming:
    return StreamTiming(TimingConfig(PERIOD_S, **kw))


def test_nominal_stream_with_jitter_and_a_late_burst_is_fine():
    rng = np.random.default_rng(3)
    t = PERIOD_S * np.arange(2000) + rng.uniform(0, 0.5e-3, 2000)
    t[500:505] = t[505]  # a sender that stalled 10 ms and then sent its backlog at once
    check = timing()
    assert not any(check.feed(entries(t[i:i + 5], np.arange(i, i + 5)))
                   for i in range(0, 2000, 5))
    assert check.ratio == pytest.approx(1.0, abs=0.05)


def test_half_rate_is_found_and_a_fast_clock_is_not_judged():
    check = timing()
    assert not check.feed(regular(17))
    # From here the sensor's clock runs at half rate: 2 periods per counter step.
    t0 = 16 * PERIOD_S
    flags = [check.feed(entries([t0 + 2 * PERIOD_S * k], [16 + k])) for k in range(1, 30)]
    # Each of the last 8 intervals stretched, and the span of the last 16 over 1.5 times
    # what the counter says: from the 9th stretched interval ((16 + 9) / 16 > 1.5).
    first = flags.index(True) + 1
    assert first == 9 and all(flags[first - 1:])
    # Twice as fast: what a sender's burst looks like, so not judged.
    fast = timing()
    assert not any(fast.feed(entries([0.5 * PERIOD_S * k], [k])) for k in range(60))


def test_forward_jump_of_the_time_stamps_is_found_at_once():
    check = timing()
    assert not check.feed(regular(20))
    k = np.arange(20, 25)
    # The frames arrive on time, but their stamps jumped 0.5 s ahead: the first of them
    # says so (the caller holds the reason for a window); the next ones step as they
    # should again.
    assert check.feed(entries(0.5 + PERIOD_S * k, k, rx_s=PERIOD_S * k))
    later = [check.feed(entries([0.5 + PERIOD_S * k], [k], rx_s=[PERIOD_S * k]))
             for k in range(25, 45)]
    assert not any(later)
    # A stall of the sender, its stamps and arrivals late together, is no jump.
    stalled = timing()
    stalled.feed(regular(20))
    assert not stalled.feed(entries([20 * PERIOD_S + 0.03], [20]))


def test_a_burst_after_a_stall_is_no_rate_fault():
    """The pattern of a loaded sender: 20 ms of nothing, then its backlog at once (ten
    intervals of 0), then on time again: short intervals among long ones, and the span
    about right."""
    check = timing()
    t = list(PERIOD_S * np.arange(40))
    t[20:30] = [t[29]] * 10
    assert not any(check.feed(entries([t[i]], [i])) for i in range(40))


def test_step_back_and_gap_restart_the_judgement():
    check = timing()
    check.feed(regular(20))
    # A step back: the input store flags it (out of order); here it only restarts.
    assert not check.feed(regular(20, t0=20 * PERIOD_S - 0.5, c0=20))
    # A gap of 50 ms on arrival: a new span (the counter cannot bridge it).
    assert not check.feed(regular(20, t0=1.0, c0=3))


def test_a_quarter_of_frames_lost_is_found():
    check = timing()
    # every other frame lost: counter steps of 2, time stamps agree with the counter
    assert check.feed(entries(2 * PERIOD_S * np.arange(20), 2 * np.arange(20)))
    assert check.lost_fraction == pytest.approx(0.5)
    assert check.ratio == pytest.approx(1.0)
    fine = timing()
    lost_one_in_eight = [k for k in range(40) if k % 8 != 7]
    assert not fine.feed(entries(PERIOD_S * np.array(lost_one_in_eight), lost_one_in_eight))
