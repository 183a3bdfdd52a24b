"""Edited copies of the bundled DBC for tests of the contract's optional parts."""

from __future__ import annotations

from pathlib import Path

from dbc import DEFAULT_DBC_PATH

_HEARTBEAT_E2E_LINES = (
    'BA_ "E2E_Profile" BO_ 1008 "P02";\n',
    'BA_ "E2E_DataIDList" BO_ 1008 "0xA0 0xA1 0xA2 0xA3 0xA4 0xA5 0xA6 0xA7 0xA8 '
    '0xA9 0xAA 0xAB 0xAC 0xAD 0xAE 0xAF";\n',
)


def unprotected_heartbeat_dbc(folder: Path, name: str) -> Path:
    """The bundled DBC with PredHeartbeat's E2E attributes removed (the contract allows it)."""
    text = DEFAULT_DBC_PATH.read_text()
    for line in _HEARTBEAT_E2E_LINES:
        assert text.count(line) == 1
        text = text.replace(line, "")
    path = folder / name
    path.write_text(text)
    return path
