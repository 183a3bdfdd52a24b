"""The ridge baseline: causal inputs with the wheelbase term, development roads only."""

from __future__ import annotations

import numpy as np
import pytest

from hil.errors import HilError
from hil.model.bundled import default_ridge
from hil.model.features import FeatureConfig
from hil.model.ridge import RidgeBaseline, check_development, fit_ridge, ridge_features
from hil.sim.scenario import load_scenario


@pytest.mark.parametrize("scenario", [
    load_scenario("track_a"),
    load_scenario("track_b").with_overrides(speed_kmh=30),
    load_scenario("dev_rough").with_overrides(seed=2),  # Track B's seed
])
def test_the_ridge_refuses_test_track_data(scenario) -> None:
    with pytest.raises(HilError, match="development roads only"):
        fit_ridge([scenario], FeatureConfig())  # before any simulation


def test_the_bundled_ridge_was_fitted_on_development_roads_only() -> None:
    ridge = RidgeBaseline.load(default_ridge())
    assert ridge.fitted_on and all(n.startswith(("dev_rough ", "dev_proving "))
                                   for n in ridge.fitted_on)
    check_development([load_scenario(n.split()[0]) for n in ridge.fitted_on])
    assert ridge.coef.shape == (38, 12) and np.isfinite(ridge.coef).all()


def test_features_see_nothing_after_t_and_the_wheelbase_term_looks_l_over_v_back() -> None:
    features = FeatureConfig()
    rng = np.random.default_rng(1)
    power = rng.random((3, features.n_scales, 3000)).astype(np.float32)
    speed = np.full(3000, 5.0, np.float32)  # L/v = 0.7 s for L = 3.5 m
    rows = np.array([1000, 2000])
    base = ridge_features(power, speed, 3.5, rows, features)
    later = power.copy()
    later[..., 2001:] *= 100.0  # everything after the last row
    np.testing.assert_array_equal(ridge_features(later, speed, 3.5, rows, features), base)
    burst = power.copy()
    burst[..., 2000 - 350 + 10] *= 1e4  # 0.68 s before t: inside the wheelbase window only
    moved = ridge_features(burst, speed, 3.5, rows, features)
    assert (moved[1, 24:36] > base[1, 24:36]).all()  # the wheelbase term (third block)
    np.testing.assert_allclose(moved[1, :12], base[1, :12], rtol=1e-9)  # the past 0.14 s: not


def test_save_and_load(tmp_path) -> None:
    ridge = RidgeBaseline.load(default_ridge())
    again = RidgeBaseline.load(ridge.save(tmp_path / "ridge.json"))
    np.testing.assert_array_equal(again.coef, ridge.coef)
    assert again.features == ridge.features
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(HilError, match=r"bad\.json: cannot read the ridge baseline"):
        RidgeBaseline.load(tmp_path / "bad.json")
