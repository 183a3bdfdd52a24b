"""The harness's child-process helpers: a node's CPU seconds from /proc."""

from __future__ import annotations

import subprocess
import sys

from hil.harness.processes import process_cpu_s

_SPIN = ("import time, sys\n"
         "t = time.process_time()\n"
         "while time.process_time() - t < 0.4: pass\n"
         "print('spun', flush=True)\n"
         "sys.stdin.read()\n")


def test_process_cpu_seconds_count_what_a_child_used():
    # CPU time, not wall time: the same on a loaded machine, where the spin takes longer.
    child = subprocess.Popen([sys.executable, "-c", _SPIN], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "spun"
        used = process_cpu_s(child.pid)
        assert used is not None and 0.4 <= used < 3.0, used
    finally:
        child.communicate("")
    assert process_cpu_s(child.pid) is None  # gone (reaped): no such process


def test_no_such_process_is_none():
    assert process_cpu_s(2**22 + 12345) is None

    assert process_cpu_s(0) is None  # no /proc/0/stat
