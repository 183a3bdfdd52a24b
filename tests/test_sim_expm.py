"""hil.sim.expm against scipy.linalg.expm, which it replaces in the plant's discretisation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from hil.sim.expm import expm
from hil.sim.params import load_vehicle
from hil.sim.vehicle import RideModel


@pytest.mark.parametrize("norm", [1e-4, 0.01, 0.2, 0.9, 2.0, 5.0, 40.0, 600.0])
def test_random_matrices_of_every_degree_and_with_squaring(norm):
    a = np.random.default_rng(7).standard_normal((12, 12))
    a *= norm / np.abs(a).sum(axis=0).max()
    want = scipy.linalg.expm(a)
    np.testing.assert_allclose(expm(a), want, rtol=0, atol=1e-13 * np.abs(want).max())


def test_the_plants_discretisation_is_scipys():
    """The van's matrices at the plant's 0.5 ms substep (and a coarse 10 ms one)."""
    import hil.sim.vehicle as vehicle

    params = load_vehicle("lcf_van")
    for h in (0.0005, 0.01):
        a, br, bw = RideModel(params, substep_s=h).matrices.state_space()
        ours = vehicle._discretise(a, br, bw, h)
        original = vehicle.expm
        try:
            vehicle.expm = scipy.linalg.expm
            theirs = vehicle._discretise(a, br, bw, h)
        finally:
            vehicle.expm = original
        for x, y in zip(ours, theirs, strict=True):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-13 * max(1.0, np.abs(y).max()))


def test_zero_and_bad_input():
    np.testing.assert_array_equal(expm(np.zeros((3, 3))), np.eye(3))
    with pytest.raises(ValueError, match="square"):
        expm(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="finite"):
        expm(np.array([[np.nan]]))
