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


@pytest.fixture(scope="session")
def _kernel_library(tmp_path_factory):
    """The compiled plant kernel of this checkout's source: the package's build where it is
    current, else one made here (None without a C compiler)."""
    from hil.errors import HilError
    from hil.sim import kernel

    lib, where = kernel._load()
    if lib is not None:
        return lib, where
    try:
        path = kernel.build(tmp_path_factory.mktemp("kernel") / "_plant_kernel.so")
    except HilError as exc:
        return None, str(exc)
    return kernel._open(path), str(path)


@pytest.fixture(params=["numpy", "c"])
def plant_kernel(request, monkeypatch, _kernel_library):
    """Runs a test on both plant paths (``HIL_PLANT_KERNEL``): numpy, and the compiled
    kernel of hil/sim/kernel.py."""
    from hil.sim import kernel

    monkeypatch.setenv(kernel.ENV, request.param)
    if request.param == "c":
        lib, where = _kernel_library
        if lib is None:
            pytest.skip(f"no plant kernel: {where}")
        monkeypatch.setattr(kernel, "_load", lambda: (lib, where))
    return request.param
