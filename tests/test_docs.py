"""The docs quote the code's own output; these tests keep them true when either changes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from hil.cli import main

ROOT = Path(__file__).resolve().parent.parent


def _output(capsys: pytest.CaptureFixture[str], *argv: str) -> list[str]:
    assert main(list(argv)) == 0
    return capsys.readouterr().out.splitlines()


def test_bus_contract_doc_quotes_hil_dbc(capsys):
    doc = (ROOT / "docs/bus-contract.md").read_text()
    table = _output(capsys, "dbc")[1:]  # the first line holds this checkout's absolute path
    for line in table:
        assert line in doc, f"docs/bus-contract.md is out of date: {line!r}"
    for line in _output(capsys, "dbc", "--vectors"):
        assert line in doc, f"docs/bus-contract.md lacks test vector {line!r}"


def test_readme_commands_exist():
    readme = (ROOT / "README.md").read_text()
    commands = re.findall(r"^\s*(scripts/\S+)", readme, flags=re.M)
    assert "scripts/demo.sh" in commands and "scripts/test.sh" in commands
    for cmd in commands:
        assert (ROOT / cmd).is_file(), cmd
    ci = (ROOT / ".ci/run").read_text()
    assert "scripts/test.sh" in ci


def test_simulator_doc_quotes_the_natural_frequencies():
    from hil.sim.validate import natural_frequency_table

    doc = (ROOT / "docs/simulator.md").read_text()
    for line in natural_frequency_table():
        assert line in doc, f"docs/simulator.md is out of date: {line!r}"


def test_simulator_doc_lists_the_shipped_scenarios_and_vehicles():
    from hil.sim.params import builtin_vehicles
    from hil.sim.scenario import builtin_scenarios

    doc = (ROOT / "docs/simulator.md").read_text()
    for name in builtin_scenarios() + builtin_vehicles():
        assert f"`{name}`" in doc, name
