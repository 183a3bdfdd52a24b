"""What a hil process leaves out of its start-up: MF4 support where the command cannot
touch an MF4 file, and only there."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hil.startup import leave_out_mf4

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(("argv", "left_out"), [
    (["run", "--iface", "vcan0"], True),
    (["ecu", "--config", "configs/ecu.toml"], True),
    (["--debug", "loop", "track_b"], True),
    (["demo", "--duration", "5"], True),
    (["demo", "--bus-only", "--record", "drive.log"], False),  # the bus demo records
    (["replay", "drive.log", "--iface", "vcan0"], True),  # its one trace, named: not MF4
    (["replay", "drive.mf4"], False),
    (["record", "--out", "bench.blf"], True),
    (["record", "--out=bench.MF4"], False),
    (["convert", "pvs", "PVS 9", "--out", "x.blf"], False),
    (["eval", "--trace", "bench.blf"], True),  # its one trace, named: not MF4
    (["eval", "--trace", "bench.mf4", "--json", "e.json"], False),
    (["train", "configs/pigcnn-cpu.toml", "--epochs", "1"], True),
    (["bench", "trace", "--trace-file", "long.mf4"], False),
    (["convert", "trace", "a.blf", "--out", "b.log"], False),  # the trace tool keeps it all
    (["run", "--iface", "vcan0", "--json", "odd.MF4"], False),  # an .mf4 named anywhere
    ([], False),
])
def test_which_command_lines_leave_mf4_out(argv, left_out):
    assert leave_out_mf4(argv) is left_out


def _imported(*argv: str) -> set[str]:
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "hil", *argv], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return {line.rsplit("|", 1)[1].strip() for line in out.stderr.splitlines()
            if line.startswith("import time:") and "|" in line}


def test_a_node_starts_without_asammdf_and_a_trace_command_with_it():
    node = _imported("dbc")
    assert "can" in node and "cantools" in node
    assert not {m for m in node if m.startswith("asammdf.")}  # only the absent marker
    assert "sympy" not in node and "pandas" not in node
    trace = _imported("convert", "--help")
    assert "can.io.mf4" in trace
