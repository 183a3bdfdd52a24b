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


@pytest.fixture(scope="session")
def small_dataset_path(tmp_path_factory):
    """A 6-run, 12 s-per-run dataset (about 5 s to build), shared by the dataset and model
    tests."""
    from hil.dataset import DatasetPlan
    from hil.dataset.build import build_dataset

    out = tmp_path_factory.mktemp("ds") / "small"
    build_dataset(out, DatasetPlan(runs=6, run_duration_s=12.0, seed=5))
    return out


@pytest.fixture(scope="module")
def torch_one_thread():
    """Tiny forwards: intra-op threads only contend with whatever else runs on the box."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
