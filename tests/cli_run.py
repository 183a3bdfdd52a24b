"""Running the ``hil`` CLI in-process and capturing what it printed."""

from __future__ import annotations

import can
import pytest

from hil.cli import main


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of ``hil ARGV``."""
    try:
        rc = main(list(argv))
    except SystemExit as exc:  # argparse exits on --help and bad arguments
        rc = int(exc.code or 0)
    out, err = capsys.readouterr()
    return rc, out, err


def drain(bus: can.BusABC, quiet_s: float = 0.2) -> list[can.Message]:
    """Every frame waiting on ``bus``, until it has been quiet for ``quiet_s``."""
    got = []
    while (msg := bus.recv(timeout=quiet_s)) is not None:
        got.append(msg)
    return got
