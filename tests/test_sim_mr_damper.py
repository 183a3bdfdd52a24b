"""The MR damper model: field lag, force characteristic, clamps, parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.errors import InputFileError
from hil.sim.mr_damper import DBC_CURRENT_MAX_A, MRDamper, MRDamperParams
from hil.sim.params import load_vehicle
from hil.sim.vehicle import N_DOF, RideModel

VELOCITY_GRID = np.linspace(-1.5, 1.5, 301)
CURRENT_GRID = np.linspace(0.0, 2.0, 81)


def _run_step(damper: MRDamper, current: float, dt: float, n: int) -> np.ndarray:
    """Command ``current`` at t = 0 and return the effective current after each of n steps."""
    damper.command(current)
    return np.array([damper.step(dt)[0] for _ in range(n)])


# ---- field lag ---------------------------------------------------------------------------


@pytest.mark.parametrize("lag_s", [0.020, 0.025, 0.040])
@pytest.mark.parametrize("dt_s", [0.0005, 0.001, 0.0025, 0.005])
def test_first_order_lag_hits_63_and_95_percent(lag_s: float, dt_s: float) -> None:
    damper = MRDamper(MRDamperParams(lag_s=lag_s))
    n_tau = round(lag_s / dt_s)
    trace = _run_step(damper, 2.0, dt_s, 3 * n_tau)
    assert trace[n_tau - 1] / 2.0 == pytest.approx(1 - math.exp(-1), abs=1e-9)  # 63.2 %
    assert trace[3 * n_tau - 1] / 2.0 == pytest.approx(1 - math.exp(-3), abs=1e-9)  # 95.0 %
    assert 0.632 < trace[n_tau - 1] / 2.0 < 0.633
    assert 0.950 < trace[3 * n_tau - 1] / 2.0 < 0.951


@pytest.mark.parametrize("dt_s", [0.0007, 0.0013, 0.003, 0.011])
def test_lag_is_exact_for_any_step(dt_s: float) -> None:
    lag = 0.025
    damper = MRDamper(MRDamperParams(lag_s=lag))
    damper.command(np.array([0.5, 1.0, 1.5, 2.0]))
    for k in range(1, 40):
        got = damper.step(dt_s)
        want = np.array([0.5, 1.0, 1.5, 2.0]) * -math.expm1(-k * dt_s / lag)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_lag_releases_on_a_down_step() -> None:
    damper = MRDamper(MRDamperParams(lag_s=0.03))
    damper.command(2.0)
    damper.step(1.0)  # settled
    damper.command(0.0)
    after = damper.step(0.03)
    np.testing.assert_allclose(after, 2.0 * math.exp(-1), atol=1e-12)


def test_steps_compose() -> None:
    """One step of 10 ms equals ten of 1 ms: the discretisation has no step-size error."""
    a, b = MRDamper(), MRDamper()
    a.command(1.7)
    b.command(1.7)
    a.step(0.010)
    for _ in range(10):
        b.step(0.001)
    np.testing.assert_allclose(a.effective_current_a, b.effective_current_a, atol=1e-13)


@pytest.mark.parametrize(("delay_s", "dt_s"), [(0.005, 0.001), (0.0073, 0.001), (0.012, 0.005)])
def test_transport_delay_shifts_the_response_exactly(delay_s: float, dt_s: float) -> None:
    lag = 0.025
    damper = MRDamper(MRDamperParams(lag_s=lag, delay_s=delay_s))
    trace = _run_step(damper, 2.0, dt_s, 60)
    t = dt_s * np.arange(1, 61)
    want = np.where(t > delay_s, 2.0 * -np.expm1(-(t - delay_s) / lag), 0.0)
    np.testing.assert_allclose(trace, want, rtol=0, atol=1e-12)
    assert trace[t <= delay_s + 1e-12].max(initial=0.0) == 0.0


def test_delayed_commands_apply_in_order() -> None:
    damper = MRDamper(MRDamperParams(lag_s=0.0, delay_s=0.010))
    damper.command(1.0)
    damper.step(0.004)
    damper.command(2.0)
    assert damper.commanded_current_a[0] == 2.0
    assert damper.step(0.005)[0] == 0.0  # t = 9 ms: nothing has arrived
    assert damper.step(0.002)[0] == 1.0  # t = 11 ms: the first command
    assert damper.step(0.004)[0] == 2.0  # t = 15 ms: the second


def test_zero_lag_is_instantaneous() -> None:
    damper = MRDamper(MRDamperParams(lag_s=0.0))
    damper.command(1.2)
    np.testing.assert_array_equal(damper.step(1e-6), np.full(4, 1.2))


def test_published_response_time_point() -> None:
    """An MR damper built for vehicles, measured with the 63.2 % (one time constant)
    definition: activation 15.4 ms (ASME IDETC-CIE 2003, paper 37033, "response time of
    MR dampers for automotive suspensions"). With ``lag_s`` set to it, the model reaches
    63.2 % of a 0→1 A step at 15.4 ms (within one 0.1 ms sample) and not before."""
    damper = MRDamper(MRDamperParams(lag_s=0.0154))
    trace = _run_step(damper, 1.0, 0.0001, 300)
    first = int(np.argmax(trace >= 1 - math.exp(-1) - 1e-12)) + 1
    assert abs(first * 0.0001 - 0.0154) <= 0.0001 + 1e-12


# ---- force characteristic ----------------------------------------------------------------


def test_force_grows_with_current() -> None:
    p = MRDamperParams()
    f = p.force_at_n(VELOCITY_GRID[:, None], CURRENT_GRID[None, :])
    mag = np.abs(f)
    assert np.all(np.diff(mag, axis=1) >= -1e-9)
    moving = np.abs(VELOCITY_GRID) > 0.01
    assert np.all(np.diff(mag[moving], axis=1) > 0)  # strictly, once the fluid moves


def test_force_is_dissipative_on_a_grid() -> None:
    p = MRDamperParams()
    v = VELOCITY_GRID[:, None]
    power = p.force_at_n(v, CURRENT_GRID[None, :]) * v
    assert np.all(power <= 0.0)
    assert np.all(power[np.abs(VELOCITY_GRID) > 0] < 0.0)


def test_force_is_odd_in_velocity() -> None:
    p = MRDamperParams()
    v, i = VELOCITY_GRID[:, None], CURRENT_GRID[None, :]
    np.testing.assert_allclose(p.force_at_n(-v, i), -p.force_at_n(v, i), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(p.force_at_n(0.0, CURRENT_GRID), 0.0)


def test_softer_than_passive_at_0a_firmer_at_max() -> None:
    """The van's passive dampers (front and rear) bracket the MR range at 0.5 m/s."""
    van = load_vehicle("lcf_van")
    passive = 0.5 * np.array(van.damper_ns_per_m)  # N, per corner
    p = MRDamperParams()
    soft, firm = p.force_range_n(0.5)
    assert np.all(abs(soft) < passive.min())
    assert np.all(abs(firm) > 1.5 * passive.max())


def test_dynamic_range_at_low_velocity() -> None:
    """MR dampers raise their force "by a factor of 10 or more" with the field (Gavin,
    Hoagg and Dobossy, "Optimal design of MR dampers", 2001); the defaults give that at
    0.1 m/s, and less at 0.5 m/s, where the viscous part dominates."""
    p = MRDamperParams()
    soft, firm = p.force_range_n(np.array([0.1, 0.5]))
    ratio = firm / soft
    assert ratio[0] >= 10.0
    assert 3.0 < ratio[1] < ratio[0]


def test_same_sign_as_the_plants_passive_damper() -> None:
    """On a state of the ride model, the MR force has the sign of the plant's own
    ``passive_damper_force_n`` (extension positive on the body), corner by corner."""
    model = RideModel(load_vehicle("lcf_van"))
    rng = np.random.default_rng(3)
    damper = MRDamper()
    damper.command(1.0)
    damper.step(1.0)
    for _ in range(20):
        x = np.zeros(2 * N_DOF)
        x[N_DOF:] = rng.normal(0.0, 0.3, N_DOF)
        v = model.suspension_velocity_mps(x)
        mr = damper.force_n(v)
        np.testing.assert_array_equal(np.sign(mr), np.sign(model.passive_damper_force_n(x)))


def test_force_uses_the_lagged_current() -> None:
    damper = MRDamper()
    damper.command(2.0)
    damper.step(0.025)
    v = np.full(4, 0.3)
    np.testing.assert_allclose(
        damper.force_n(v), damper.params.force_at_n(v, damper.effective_current_a)
    )
    assert np.all(np.abs(damper.force_n(v)) < np.abs(damper.force_range_n(0.3)[1]))


def test_current_for_force_inverts_the_characteristic() -> None:
    p = MRDamperParams()
    v = np.array([-0.8, -0.1, 0.05, 0.4])
    i = np.array([0.1, 0.7, 1.3, 1.9])
    f = p.force_at_n(v, i)
    np.testing.assert_allclose(p.current_for_force_a(v, f), i, atol=1e-9)
    # Out of reach: saturates at the limits; wrong sign (would need energy): minimum.
    assert p.current_for_force_a(0.4, -1e6) == pytest.approx(2.0)
    assert p.current_for_force_a(0.4, -1.0) == pytest.approx(0.0)
    assert p.current_for_force_a(0.4, +500.0) == pytest.approx(0.0)
    assert p.current_for_force_a(0.0, -500.0) == pytest.approx(0.0)
    assert p.current_for_force_a(float("nan"), -500.0) == pytest.approx(2.0)


def _bisection_a(p: MRDamperParams, v: float, f: float, halvings: int = 60) -> float:
    """The inverse by bisection on the characteristic: slow and sure, the oracle."""
    want = abs(f) if f * v < 0 else 0.0
    lo, hi = p.current_min_a, p.current_max_a
    for _ in range(halvings):
        mid = 0.5 * (lo + hi)
        if abs(float(p.force_at_n(v, mid))) >= want:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def test_current_for_force_agrees_with_bisection_everywhere() -> None:
    """Reachable or not, slow or fast, soft or firm: within a µA of the oracle (the DBC
    resolves 2 mA)."""
    p = MRDamperParams()
    rng = np.random.default_rng(3)
    v = np.concatenate([rng.normal(0, 0.3, 300), rng.normal(0, 0.005, 100)])
    f = np.concatenate([rng.normal(0, 4000, 300), rng.normal(0, 400, 100)])
    got = p.current_for_force_a(v, f)
    want = np.array([_bisection_a(p, a, b) for a, b in zip(v, f, strict=True)])
    assert np.abs(got - want).max() < 1e-6
    assert 0.1 < np.mean((got > 0.0) & (got < 2.0)) < 0.9  # both saturated and interior


# ---- command clamps ----------------------------------------------------------------------


def test_command_clamps_and_counts() -> None:
    damper = MRDamper(MRDamperParams(current_min_a=0.1, current_max_a=1.8))
    out = damper.command(np.array([-0.5, 0.5, 1.8, 8.188]))
    np.testing.assert_array_equal(out, [0.1, 0.5, 1.8, 1.8])
    np.testing.assert_array_equal(damper.clamp_count, [1, 0, 0, 1])
    damper.command(5.0)
    np.testing.assert_array_equal(damper.clamp_count, [2, 1, 1, 2])
    damper.step(10.0)
    np.testing.assert_allclose(damper.effective_current_a, 1.8)


def test_command_rejects_nan_and_bad_shape() -> None:
    damper = MRDamper()
    with pytest.raises(ValueError, match="finite"):
        damper.command(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError):
        damper.command(np.zeros(3))
    with pytest.raises(ValueError, match="dt_s"):
        damper.step(-0.001)


def test_force_at_clamps_current() -> None:
    p = MRDamperParams()
    assert p.force_at_n(0.5, 7.0) == p.force_at_n(0.5, p.current_max_a)
    assert p.force_at_n(0.5, -1.0) == p.force_at_n(0.5, 0.0)


# ---- parameters --------------------------------------------------------------------------


def test_defaults_and_mapping() -> None:
    p = MRDamperParams.from_mapping({"lag_s": 0.03, "current_max_a": 1.5})
    assert p.lag_s == 0.03 and p.current_max_a == 1.5
    assert p.viscous_ns_per_m == MRDamperParams().viscous_ns_per_m
    assert 0.020 <= MRDamperParams().lag_s <= 0.040
    assert MRDamperParams.from_mapping({}) == MRDamperParams()


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"lag_ms": 25}, "unknown keys lag_ms"),
        ({"lag_s": "fast"}, "lag_s = 'fast' is not a number"),
        ({"lag_s": True}, "lag_s = True is not a number"),
        ({"lag_s": -0.01}, "lag_s = -0.01 must not be negative"),
        ({"delay_s": float("nan")}, "delay_s = nan must be finite"),
        ({"yield_saturation_a": 0}, "yield_saturation_a = 0 must be positive"),
        ({"smoothing_velocity_mps": 0.0}, "smoothing_velocity_mps = 0 must be positive"),
        ({"viscous_ns_per_m": 0}, "viscous_ns_per_m = 0 must be positive"),
        ({"current_min_a": 1.0, "current_max_a": 1.0}, "current_max_a = 1.0 must exceed"),
        ({"current_max_a": 9.0}, "exceeds the DBC range"),
    ],
)
def test_parameter_errors_name_the_key(table: dict, match: str) -> None:
    with pytest.raises(InputFileError, match=match) as err:
        MRDamperParams.from_mapping(table)
    assert "\n" not in str(err.value)


def test_mapping_must_be_a_table() -> None:
    with pytest.raises(InputFileError, match="expected a table"):
        MRDamperParams.from_mapping([("lag_s", 0.02)])  # type: ignore[arg-type]


def test_dbc_limit_is_allowed() -> None:
    assert MRDamperParams(current_max_a=DBC_CURRENT_MAX_A).current_max_a == DBC_CURRENT_MAX_A
