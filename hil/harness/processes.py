"""Nodes of a harness run as ``hil`` subcommands in processes of their own.

``hil demo``, the soak run and the restart bench start ``hil run`` and ``hil ecu`` the same
way: each child's output goes to a log file, the harness waits for a line of it to know the
node is up, and stops it with SIGINT so that it ends with its summary and JSON.
"""

from __future__ import annotations

import os
import random
import re
import signal
import socket
import subprocess
import time
from pathlib import Path

from hil.child import hil_argv, hil_env
from hil.errors import HilError


class Node:
    """A ``hil`` subcommand in its own process, its output in a log file."""

    def __init__(self, name: str, argv: list[str], log_path: Path,
                 env: dict[str, str] | None = None) -> None:
        self.name, self.log_path = name, log_path
        self._log = log_path.open("w", encoding="utf-8")
        self.proc = subprocess.Popen(hil_argv(*argv), stdout=self._log,
                                     stderr=subprocess.STDOUT, env=hil_env(env),
                                     stdin=subprocess.DEVNULL)

    def text(self) -> str:
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match[str]:
        """The first match of ``pattern`` in the log; a :class:`HilError` naming the log's
        last line if the process ends or ``timeout_s`` passes first."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = re.search(pattern, self.text())
            if m:
                return m
            if self.proc.poll() is not None:
                break
            time.sleep(0.1)
        tail = self.text().strip().splitlines()[-1:] or ["(no output)"]
        if self.proc.poll() is None:
            raise HilError(f"hil {self.name} did not start within {timeout_s:g} s "
                           f"({self.log_path}; a slow machine: --start-timeout): {tail[0]}")
        raise HilError(f"hil {self.name} did not start ({self.log_path}): {tail[0]}")

    def cpu_s(self) -> float | None:
        """CPU seconds the process has used so far (user + system), None once it is gone."""
        return process_cpu_s(self.proc.pid) if self.proc.poll() is None else None

    def stop(self, timeout_s: float = 30.0) -> None:
        """SIGINT (the node ends with its summary and JSON), SIGKILL after ``timeout_s``."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()


def free_port(host: str) -> int:
    """A TCP port free on ``host`` now (for a child's API: it binds it itself)."""
    with socket.socket() as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def multicast_group() -> str:
    """A ``udp_multicast`` group drawn per run, so two runs on one host do not hear each
    other (docs/demo.md)."""
    return f"239.74.{random.randint(1, 254)}.{random.randint(1, 254)}"


def write_ecu_config(scenario, path: Path) -> Path:  # type: ignore[no-untyped-def]
    """The ``hil ecu --config`` file for a drive: its vehicle, mass and IMU position, so the
    ECU's estimator and laws match the plant."""
    s = scenario
    path.write_text(
        f'[ecu]\nvehicle = "{s.vehicle}"\ntotal_mass_kg = {s.total_mass_kg}\n'
        f"imu_position_m = [{', '.join(f'{v:g}' for v in s.sensors.imu_position_m)}]\n",
        encoding="utf-8")
    return path


def process_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` (all its threads) from /proc; None where
    there is no such process or no /proc."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    # After the command: state is field 3; utime and stime are fields 14 and 15.
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
