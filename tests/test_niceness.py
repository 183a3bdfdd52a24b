"""A thread's OS priority is lowered for it and the threads it starts, not for the process."""

from __future__ import annotations

import os
import sys
import threading

import pytest

from hil.niceness import lower_this_thread

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="per-thread nice values are Linux's")


def _nice() -> int:
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


def test_the_thread_and_its_children_run_lower_and_the_rest_unchanged():
    before = _nice()
    seen: dict[str, int | None] = {}

    def child() -> None:
        seen["child"] = _nice()

    def worker() -> None:
        seen["returned"] = lower_this_thread(5)
        seen["worker"] = _nice()
        t = threading.Thread(target=child)
        t.start()
        t.join()

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    expected = min(before + 5, 19)
    assert seen == {"returned": expected, "worker": expected, "child": expected}
    assert _nice() == before  # the calling thread, and so the cycle, keep theirs


def test_zero_leaves_the_thread_alone():
    before = _nice()
    assert lower_this_thread(0) is None and _nice() == before
