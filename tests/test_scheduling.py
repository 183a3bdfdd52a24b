"""CPU affinity and SCHED_FIFO for a node: parsed, applied where the kernel allows, a
one-line warning where it does not. Applied in child processes: the test process keeps its
own scheduling."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from hil.scheduling import parse_cpus

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.parametrize(("text", "cpus"), [("1", (1,)), ("0,1", (0, 1)), ("0-3", (0, 1, 2, 3)),
                                            ("3,0-1", (0, 1, 3)), (" 2 ", (2,))])
def test_cpu_lists(text, cpus):
    assert parse_cpus(text) == cpus


@pytest.mark.parametrize("text", ["", "a", "1-", "3-1", "-1", "1,,2"])
def test_bad_cpu_lists_are_refused(text):
    with pytest.raises(ValueError, match=r"CPU list|upwards"):
        parse_cpus(text)


def _child(code: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")
def test_pinning_moves_every_thread_including_later_ones():
    cpu = min(os.sched_getaffinity(0))
    got = _child(f"""
        import os, threading
        from hil.scheduling import pin_process
        before = threading.Thread(target=threading.Event().wait, args=(5,), daemon=True)
        before.start()
        assert pin_process(({cpu},)) is None
        after = []
        t = threading.Thread(target=lambda: after.append(os.sched_getaffinity(0)))
        t.start(); t.join()
        print(sorted(os.sched_getaffinity(before.native_id)), sorted(after[0]))
    """)
    assert got == [f"[{cpu}]", f"[{cpu}]"]


def test_an_unavailable_cpu_is_a_warning_not_a_failure():
    got = _child("""
        from hil.scheduling import pin_process
        print(pin_process((4096,)) is not None)
    """)
    assert got == ["True"]


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux only")
def test_realtime_applies_to_the_calling_thread_only_or_warns():
    got = _child("""
        import threading
        from hil.scheduling import make_this_thread_realtime, policy_of_this_thread
        seen = []
        def other():
            seen.append(policy_of_this_thread())
        warning = make_this_thread_realtime(7)
        t = threading.Thread(target=other); t.start(); t.join()
        print("refused" if warning else policy_of_this_thread(), seen[0])
    """)
    if got[0] == "refused":  # no privilege here: normal priority, said so
        assert got[1] == "normal"
    else:  # granted: this thread runs FIFO 7, and a thread it starts inherits it
        assert got == ["fifo:7", "fifo:7"]


def test_hil_run_refuses_bad_scheduling_arguments_in_one_line():
    for args in (["--cpu", "x"], ["--rt-priority", "0"], ["--rt-priority", "100"]):
        out = subprocess.run([sys.executable, "-m", "hil", "run", *args], cwd=ROOT,
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 2
        assert "error: argument" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")
@pytest.mark.parametrize("command", ["run", "ecu"])
def test_the_nodes_say_what_they_got(command):
    cpu = min(os.sched_getaffinity(0))
    out = subprocess.run([sys.executable, "-m", "hil", command, "--interface", "virtual",
                          "--iface", f"sched-{command}", "--duration", "0.3s", "--quiet",
                          *(["--no-api"] if command == "run" else []),
                          "--cpu", str(cpu), "--rt-priority", "5"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert f"hil {command}: pinned to CPU {cpu}" in out.stderr
    assert (f"hil {command}: the cycle runs under SCHED_FIFO 5" in out.stderr
            or f"hil {command}: warning: SCHED_FIFO priority 5 refused" in out.stderr)
