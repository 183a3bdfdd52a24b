"""The ``hil`` command line: subcommands listed, one-line errors, real output."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from hil.canbus.vectors import e2e_vectors
from hil.cli import SUBCOMMANDS, main
from hil.cli.options import positive_seconds
from hil.errors import ContractError
from tests.cli_run import run_cli


def test_help_lists_every_subcommand(capsys):
    rc, out, _ = run_cli(capsys, "--help")
    assert rc == 0
    for name in SUBCOMMANDS:
        assert f"    {name} " in out


def test_the_console_entry_point_runs():
    out = subprocess.run([sys.executable, "-m", "hil", "--version"], capture_output=True,
                         text=True, check=True).stdout
    assert out.startswith("hil ")


def test_a_reader_that_goes_away_ends_the_command_quietly():
    import os

    read, write = os.pipe()
    os.close(read)  # `hil dbc | head` with head already gone: every write is EPIPE
    proc = subprocess.run([sys.executable, "-m", "hil", "dbc"], stdout=write,
                          stderr=subprocess.PIPE, text=True, timeout=60)
    os.close(write)
    assert proc.returncode == 141  # 128 + SIGPIPE, as a Unix tool ends
    assert proc.stderr == ""  # no traceback, no "Exception ignored"


@pytest.mark.parametrize("argv", [
    ["--frobnicate"],
    ["demo", "--frobnicate"],
    ["demo", "--duration", "-3"],
    ["demo", "--duration", "soon"],
    ["dbc", "--bitrate", "0"],
    ["nosuchcommand"],
])
def test_bad_arguments_end_in_one_line(capsys, argv):
    rc, out, err = run_cli(capsys, *argv)
    assert rc == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1 and "error:" in err
    assert "Traceback" not in err


def test_user_errors_are_one_line_and_debug_shows_the_traceback(capsys, tmp_path):
    missing = tmp_path / "none.dbc"
    rc, _, err = run_cli(capsys, "dbc", "--dbc", str(missing))
    assert rc == 1
    assert err.strip() == f"hil dbc: error: DBC file not found: {missing}"
    with pytest.raises(ContractError):
        main(["--debug", "dbc", "--dbc", str(missing)])


def test_unknown_bus_interface_is_a_one_line_error(capsys):
    rc, _, err = run_cli(capsys, "demo", "--bus-only", "--interface", "nosuchbus",
                           "--duration", "1")
    assert rc == 1
    assert len(err.strip().splitlines()) == 2  # the start banner, then the error
    assert "unknown python-can interface 'nosuchbus'" in err


def test_unwritable_recording_is_a_one_line_error(capsys, tmp_path):
    target = tmp_path / "missing-folder" / "run.log"
    rc, _, err = run_cli(capsys, "demo", "--bus-only", "--duration", "1", "--record",
                         str(target))
    assert rc == 1
    assert err.strip().splitlines()[-1].startswith(f"hil demo: error: cannot record to {target}")
    rc, _, err = run_cli(capsys, "demo", "--bus-only", "--duration", "1", "--record",
                         str(tmp_path / "x.xyz"))
    assert rc == 1 and "unknown log format" in err


def test_a_demo_too_short_for_its_faults_is_refused(capsys):
    rc, _, err = run_cli(capsys, "demo", "--bus-only", "--duration", "200ms")
    assert rc == 1
    assert "needs at least 1 s" in err and "--no-faults" in err


def test_dbc_table_shows_the_worst_case_bus_load(capsys):
    rc, out, _ = run_cli(capsys, "dbc")
    assert rc == 0
    assert "ImuAccel         0x0A0   8      2ms IMU" in out
    assert out.rstrip().splitlines()[-2].endswith("262200 bit/s = 52.44%")


def test_dbc_json_and_bitrate(capsys):
    rc, out, _ = run_cli(capsys, "dbc", "--json", "--bitrate", "1000000")
    assert rc == 0
    doc = json.loads(out)
    assert doc["bitrate_bps"] == 1_000_000
    assert doc["load_pct"] == pytest.approx(26.22)
    assert {m["name"] for m in doc["messages"]} >= {"ImuAccel", "PredStatus", "DamperCmd"}


def test_dbc_vectors_match_the_library(capsys, contract):
    rc, out, _ = run_cli(capsys, "dbc", "--vectors", "--json")
    assert rc == 0
    assert [v["data"] for v in json.loads(out)] == [
        v.data.hex().upper() for v in e2e_vectors(contract)]


@pytest.mark.parametrize(("text", "seconds"), [
    ("10", 10.0), ("2.5s", 2.5), ("500ms", 0.5), (" 3S ", 3.0)])
def test_durations_parse_with_units(text, seconds):
    assert positive_seconds(text) == pytest.approx(seconds)


def test_a_socketcan_name_on_a_host_only_bus_means_socketcan():
    import argparse

    from hil.cli.options import UDP_MULTICAST_GROUP, resolve_bus

    def bus(interface, channel):  # type: ignore[no-untyped-def]
        return resolve_bus(argparse.Namespace(interface=interface, channel=channel), "local")

    assert bus("virtual", "vcan0") == bus("udp_multicast", "vcan0") == ("socketcan", "vcan0")
    assert bus("udp_multicast", None) == ("udp_multicast", UDP_MULTICAST_GROUP)
    assert bus("udp_multicast", "239.74.1.2") == ("udp_multicast", "239.74.1.2")
    assert bus("virtual", None) == ("virtual", "local")
    assert bus("socketcan", None) == ("socketcan", "vcan0")
