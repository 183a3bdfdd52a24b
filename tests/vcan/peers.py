"""can-utils as independent peers: ``candump -L`` in the background, helpers for its format."""

from __future__ import annotations

import queue
import subprocess
import sys
import threading
import time

import can

# Start-up of anything under the VM's software emulation takes seconds: generous timeouts.
TIMEOUT_S = 60.0
SYNC_ID = 0x7FF

#: Optional imports a Python peer's command line never uses here: python-can's MF4 support
#: (asammdf, which loads pandas and sympy) and cantools' plotting (matplotlib). Under the
#: VM's emulation they are most of a peer's start-up (1.5 s of cantools' 1.6 s on the host).
_LEAN_START = ("import runpy, sys; sys.modules.update(asammdf=None, matplotlib=None); "
               "sys.argv[0] = {module!r}; runpy.run_module({module!r}, run_name='__main__', "
               "alter_sys=True)")


def python_tool(module: str, *args: str) -> list[str]:
    """The command line of ``python -m module args`` (the cantools CLI, can.player,
    can.logger) with the optional imports it does not need marked absent; the tool itself is
    unchanged."""
    return [sys.executable, "-c", _LEAN_START.format(module=module), *args]


class Candump:
    """``candump -L`` as a subprocess whose lines a test can wait for."""

    def __init__(self, channel: str, filters: str = "") -> None:
        """``filters``: candump's own (kernel) filter list, e.g. ``"200:7FC,3F0:7FF"``; a
        filtered candump drops nothing of a busy bus it does not need to print."""
        self.channel = channel
        spec = f"{channel},{filters}" if filters else channel
        self.proc = subprocess.Popen(["candump", "-L", spec], stdout=subprocess.PIPE,
                                     text=True, bufsize=1)
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        self._pump_thread = threading.Thread(target=self._pump, daemon=True)
        self._pump_thread.start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def wait_for(self, frame_text: str, sender: can.BusABC | None = None,
                 marker: can.Message | None = None) -> list[str]:
        """Collect lines until one contains ``frame_text``; resend ``marker`` meanwhile (a
        freshly started candump may not be listening yet)."""
        deadline = time.monotonic() + TIMEOUT_S
        next_send = 0.0
        collected: list[str] = []
        while time.monotonic() < deadline:
            if sender is not None and marker is not None and time.monotonic() >= next_send:
                sender.send(marker)
                next_send = time.monotonic() + 0.5
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            collected.append(line)
            if frame_text in line:
                self.seen += collected
                return collected
        raise AssertionError(f"candump never showed {frame_text!r}; got {collected[-5:]}")

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)

    def stop_and_collect(self) -> list[str]:
        """Stop candump and return every line it printed, those waited for included."""
        self.stop()
        self._pump_thread.join(timeout=10)
        rest = []
        while not self.lines.empty():
            rest.append(self.lines.get_nowait())
        return self.seen + rest


def sync_marker(tag: int) -> can.Message:
    return can.Message(arbitration_id=SYNC_ID, data=bytes([tag]), is_extended_id=False)


def parse_candump_l(line: str) -> tuple[float, str, int, bytes]:
    """'(1700000000.123456) vcan0 0A0#9C81...' -> (timestamp, channel, id, data)."""
    stamp, channel, frame = line.split()
    frame_id, _, data = frame.partition("#")
    return float(stamp.strip("()")), channel, int(frame_id, 16), bytes.fromhex(data)
