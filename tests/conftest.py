"""Shared fixtures. The vcan fixtures live in tests/vcan/conftest.py."""

from __future__ import annotations

import pytest

from hil.canbus import Codec, load_contract
from hil.canbus.contract import BusContract


@pytest.fixture(scope="session")
def contract() -> BusContract:
    return load_contract()


@pytest.fixture(scope="session")
def codec(contract: BusContract) -> Codec:
    return Codec(contract)
