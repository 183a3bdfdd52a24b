"""Garbage collection in a loop's slack: the automatic collector is off while a loop runs
and the loop's own thread collects, only when the time to its next deadline covers it."""

from __future__ import annotations

import gc
import weakref

import pytest

from hil.slackgc import SlackCollector


class Node:
    """Cyclic garbage: each instance refers to itself, so only the collector frees it."""

    def __init__(self) -> None:
        self.me = self


def cyclic_garbage(n: int) -> weakref.ref:
    """``n`` unreachable cycles (net new tracked objects) and a weak reference to one."""
    probe = None
    for _ in range(n):
        node = Node()
        probe = probe or weakref.ref(node)
    return probe


@pytest.fixture
def collector():
    gc.collect()
    c = SlackCollector()
    c.start()
    yield c
    c.stop()


def test_start_turns_the_automatic_collector_off_and_stop_gives_it_back():
    was = gc.isenabled()
    c = SlackCollector()
    c.start()
    try:
        assert not gc.isenabled()
        assert c.summary()["automatic"] is False
    finally:
        c.stop()
    assert gc.isenabled() == was
    gc.disable()  # a collector started with it off leaves it off
    try:
        c.start()
        c.stop()
        assert not gc.isenabled()
    finally:
        if was:
            gc.enable()


def test_nothing_runs_until_the_allocation_threshold(collector):
    gc.collect()
    assert collector.collect_in(1.0) == 0.0
    assert collector.collections == [0, 0, 0]


def test_cyclic_garbage_waits_for_a_slack_that_covers_a_collection(collector):
    probe = cyclic_garbage(2 * collector.threshold)
    assert collector.collect_in(0.0002) == 0.0  # 0.2 ms left: not even generation 0 fits
    assert collector.postponed == 1 and probe() is not None
    pause_s = collector.collect_in(0.009)
    assert pause_s > 0 and collector.collections[0] == 1
    assert probe() is None  # freed, by the loop's own call
    assert collector.max_pause_s[0] == pytest.approx(pause_s)


def test_older_generations_every_tenth_run_and_only_when_they_fit(collector):
    for _ in range(9):
        cyclic_garbage(collector.threshold + 10)
        collector.collect_in(1.0)
    assert collector.collections == [9, 0, 0]
    cyclic_garbage(collector.threshold + 10)
    assert collector.due_generation() == 1
    collector.collect_in(0.0015)  # fits generation 0 (1 ms) but not 1 (2 ms)
    assert collector.collections == [10, 0, 0]
    cyclic_garbage(collector.threshold + 10)
    assert collector.due_generation() == 1  # still owed: runs when it fits
    collector.collect_in(1.0)
    assert collector.collections == [10, 1, 0]
    for _ in range(89):  # eight more (nine gen-0, one gen-1) rounds, then nine gen-0 runs
        cyclic_garbage(collector.threshold + 10)
        collector.collect_in(1.0)
    assert collector.collections == [91, 9, 0]
    cyclic_garbage(collector.threshold + 10)
    assert collector.due_generation() == 2  # the hundredth counted run is a full one
    collector.collect_in(1.0)
    assert collector.collections == [91, 9, 1]
    assert collector.forced == 0


def test_the_slack_must_cover_the_typical_pause_and_one_outlier_does_not_count(collector):
    collector._pauses_s[0].append(0.030)  # one pass is no estimate yet
    assert collector.needs_s(0) == collector.min_slack_s[0]
    collector._pauses_s[0].extend([0.004, 0.004])  # typically 4 ms, once 30 ms
    assert collector.needs_s(0) == pytest.approx(1.5 * 0.004)
    cyclic_garbage(collector.threshold + 10)
    assert collector.collect_in(0.005) == 0.0 and collector.postponed == 1
    assert collector.collect_in(0.007) > 0


def test_a_collection_that_never_fits_is_forced_so_memory_stays_bounded(collector):
    collector.force_after = 5
    probe = cyclic_garbage(2 * collector.threshold)
    for _ in range(4):
        assert collector.collect_in(0.0) == 0.0
    assert collector.postponed == 4 and collector.forced == 0 and probe() is not None
    assert collector.collect_in(0.0) > 0  # the fifth time: run anyway, and counted
    assert collector.forced == 1 and probe() is None


def test_an_older_generation_owed_too_long_is_forced(collector):
    collector.force_after = 3
    collector._since = [9, 0]  # the next run is a generation-1 run
    for _ in range(2):
        cyclic_garbage(collector.threshold + 10)
        collector.collect_in(0.0015)  # generation 0 only; generation 1 stays owed
    assert collector.collections == [2, 0, 0]
    cyclic_garbage(collector.threshold + 10)
    collector.collect_in(0.0015)
    assert collector.collections == [2, 1, 0] and collector.forced == 1


def test_one_loop_collects_for_the_process_and_the_next_takes_over():
    first, second = SlackCollector(), SlackCollector()
    first.start()
    second.start()
    try:
        assert first.collecting and not second.collecting and not gc.isenabled()
        cyclic_garbage(first.threshold + 10)
        assert second.collect_in(1.0) == 0.0 and second.collections == [0, 0, 0]
        first.stop()
        assert gc.isenabled()  # automatic until the second reaches its slack
        second.collect_in(1.0)
        assert second.collecting and not gc.isenabled()
        probe = cyclic_garbage(second.threshold + 10)
        assert second.collect_in(1.0) > 0 and probe() is None
    finally:
        first.stop()
        second.stop()
    assert gc.isenabled()
