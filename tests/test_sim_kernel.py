"""The compiled plant kernel (hil/sim/kernel.py) against the numpy plant: the same drives
through both paths agree to round-off, the sensors read the same, the dampers' currents are
the same to the bit; a missing or stale library falls back to numpy with a note.

Tolerances. The C code repeats the numpy code operation by operation (no fused
multiply-add), so each substep differs only by the summation order of numpy's 14-term
matrix products and its sin/cos/tanh: a few units in the last place, ~1e-16 relative. The
plant is stable and damped, so these do not grow: over thousands of substeps, lift-off and
stop contact included, the measured gap is below 1e-14 of each channel's peak. The tests
allow 1e-12 (RTOL), a hundred times that. The sensors' readings are quantised: a gap of
1e-14 can move a reading across a rounding boundary only by extraordinary chance (about
1e-10 per sample), so the readings must agree exactly but for at most a few one-LSB steps.
"""

from __future__ import annotations

import dataclasses
import subprocess

import numpy as np
import pytest

from hil.canbus.contract import load_contract
from hil.errors import HilError
from hil.harness.loop.closed_loop import LoopCase, run_case
from hil.model.ceiling import CeilingConfig, rerun_modes
from hil.sim import kernel
from hil.sim.mr_damper import MRDamper, MRDamperParams
from hil.sim.params import load_vehicle
from hil.sim.run import prepare, simulate
from hil.sim.scenario import load_scenario
from hil.sim.vehicle import RideModel

RTOL = 1e-12
#: A development road hard enough for tyre lift-off (and a short lead-in: a quick test).
ROUGH = dataclasses.replace(
    load_scenario("dev_rough").with_overrides(duration_s=2.5, speed_kmh=60), lead_in_s=1.0)


@pytest.fixture
def both(monkeypatch, _kernel_library):
    """Run ``fn`` on the numpy path, then on the C kernel: (numpy result, C result)."""
    lib, where = _kernel_library
    if lib is None:
        pytest.skip(f"no plant kernel: {where}")
    monkeypatch.setattr(kernel, "_load", lambda: (lib, where))

    def run(fn):  # type: ignore[no-untyped-def]
        out = []
        for path in ("numpy", "c"):
            monkeypatch.setenv(kernel.ENV, path)
            out.append(fn())
        return out
    return run


def assert_close(a: np.ndarray, b: np.ndarray, what: str) -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, what
    scale = max(float(np.max(np.abs(a), initial=0.0)), 1e-300)
    gap = float(np.max(np.abs(a - b), initial=0.0))
    assert gap <= RTOL * scale, f"{what}: {gap:.3g} of {scale:.3g}"


def assert_readings(a: np.ndarray, b: np.ndarray, lsb: float, what: str) -> None:
    steps = np.abs(a - b)
    assert np.all(steps <= lsb * (1 + 1e-9)), what
    assert np.count_nonzero(steps) <= max(2, a.size // 1000), what


def compare_records(a, b) -> None:  # type: ignore[no-untyped-def]
    assert a.n_samples == b.n_samples
    for name in ("heave_accel_mps2", "pitch_rate_radps", "roll_rate_radps", "vehicle_speed_mps"):
        assert_close(getattr(a, name), getattr(b, name), name)
    assert set(a.extras) == set(b.extras)
    for name in a.extras:
        assert_close(a.extras[name], b.extras[name], name)
    assert_readings(a.imu_accel_mps2, b.imu_accel_mps2, 0.0025, "imu_accel")
    assert_readings(a.imu_rate_radps, b.imu_rate_radps, np.deg2rad(0.03125), "imu_rate")
    assert_readings(a.wheel_speed_mps, b.wheel_speed_mps, 0.01, "wheel_speed")


def test_an_open_loop_drive_agrees_on_both_paths(both):
    numpy_run, c_run = both(lambda: simulate(ROUGH, chunk_substeps=1500, keep_state=True))
    compare_records(numpy_run, c_run)
    # The drive exercised the nonlinear forces: tyres left the road.
    assert np.mean(numpy_run.extras["tyre_load_n"] == 0.0) > 0.01


def test_bump_stops_agree_on_both_paths(both):
    """A heavy van over a ramp: the stops carry force in many substeps."""
    def drive():  # type: ignore[no-untyped-def]
        model = RideModel(load_vehicle("lcf_van", total_mass_kg=9000), substep_s=0.0005)
        n = 2000
        road = np.zeros((n + 1, 4))
        road[:, 2] = road[:, 3] = np.clip((np.arange(n + 1) - 100) / 100, 0, 1) * 0.15
        states, inputs = model.run(road, pitch_moment_nm=np.full(n, 3000.0))
        return states, inputs, model.x.copy()

    (s0, w0, x0), (s1, w1, x1) = both(drive)
    assert np.count_nonzero(w0[:, 9:13]) > 50  # stop forces
    assert_close(s0, s1, "states")
    assert_close(w0, w1, "inputs")
    assert_close(x0, x1, "final state")


def test_a_closed_loop_run_agrees_on_both_paths(both):
    """Plant and skyhook ECU in lockstep, the dampers with a transport delay: the ECU reads
    the same frames, so it commands the same currents, and the plant follows them the
    same way (the damper's lag and delay are the same arithmetic: bit for bit)."""
    case = LoopCase(dataclasses.replace(ROUGH, lead_in_s=0.6).with_overrides(duration_s=1.2),
                    "skyhook", MRDamperParams(delay_s=0.003))
    contract = load_contract()
    numpy_run, c_run = both(lambda: run_case(case, contract=contract))
    compare_records(numpy_run.record, c_run.record)
    for name in ("damper_current_cmd_a", "damper_current_a"):
        np.testing.assert_array_equal(numpy_run.record.extras[name], c_run.record.extras[name])
    assert np.ptp(numpy_run.record.extras["damper_current_cmd_a"]) > 0.3  # the ECU acted
    assert numpy_run.ecu["mode_cycles"] == c_run.ecu["mode_cycles"]


def test_the_ceilings_reruns_agree_on_both_paths(both):
    record = simulate(ROUGH, keep_state=True)
    setup = prepare(ROUGH)
    model = RideModel(setup.params, substep_s=setup.h)
    rows = np.arange(500, 1000, 40)
    state = record.extras["state"][rows]
    numpy_modes, c_modes = both(lambda: rerun_modes(setup, model, state, rows, CeilingConfig()))
    assert numpy_modes.shape == (len(rows), 3, 500)
    for channel in range(3):
        assert_close(numpy_modes[:, channel], c_modes[:, channel], f"mode {channel}")


def test_the_shared_state_damper_steps_as_the_numpy_one():
    """The kernel's damper keeps its state in the C struct; stepped by numpy it is the
    MRDamper to the bit (the C cycle's damper arithmetic is the same, as the closed-loop
    test shows)."""
    params = MRDamperParams(delay_s=0.0032, lag_s=0.02)
    plain, shared = MRDamper(params), kernel.SharedStateDamper(params, kernel._State())
    for k in range(200):
        if k % 7 == 0:
            currents = np.array([0.1, 0.7, 1.3, 2.5]) * (1 + 0.1 * np.sin(k))
            np.testing.assert_array_equal(plain.command(currents), shared.command(currents))
        np.testing.assert_array_equal(plain.step(0.0005), shared.step(0.0005))
    assert plain.time_s == shared.time_s
    np.testing.assert_array_equal(plain.clamp_count, shared.clamp_count)
    np.testing.assert_array_equal(plain.commanded_current_a, shared.commanded_current_a)


def test_no_library_falls_back_to_numpy_with_a_note(monkeypatch, tmp_path):
    monkeypatch.setattr(kernel, "_candidates", lambda: [tmp_path / "_plant_kernel.so"])
    kernel._load.cache_clear()
    try:
        monkeypatch.setenv(kernel.ENV, "auto")
        assert kernel.active() is None
        note = kernel.fallback_note()
        assert note is not None and "numpy fallback" in note and "setup.sh" in note
        monkeypatch.setenv(kernel.ENV, "c")
        with pytest.raises(HilError, match="does not load"):
            kernel.active()
        monkeypatch.setenv(kernel.ENV, "numpy")
        assert kernel.active() is None and kernel.fallback_note() is None
        assert "HIL_PLANT_KERNEL=numpy" in kernel.describe()
        monkeypatch.setenv(kernel.ENV, "fast")
        with pytest.raises(HilError, match="use one of auto, c, numpy"):
            kernel.active()
    finally:
        kernel._load.cache_clear()


def test_a_stale_library_is_refused(monkeypatch, tmp_path):
    """Built from another version of the source: never loaded (its structs or its
    arithmetic may differ); the reason is in the note."""
    import shutil

    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler")
    stale = tmp_path / "_plant_kernel.so"
    subprocess.run([cc, *kernel.CFLAGS, '-DHIL_KERNEL_SHA256="0000"', "-o", str(stale),
                    str(kernel.SOURCE), "-lm"], check=True)
    with pytest.raises(OSError, match="stale"):
        kernel._open(stale)
    monkeypatch.setattr(kernel, "_candidates", lambda: [stale])
    monkeypatch.setenv(kernel.ENV, "auto")
    kernel._load.cache_clear()
    try:
        assert kernel.active() is None
        assert "stale" in (kernel.fallback_note() or "")
    finally:
        kernel._load.cache_clear()


def test_build_makes_a_library_that_loads(tmp_path):
    try:
        path = kernel.build(tmp_path / "k.so")
    except HilError as exc:
        pytest.skip(str(exc))
    lib = kernel._open(path)
    assert lib.hil_kernel_abi() == kernel.ABI
    assert not list(tmp_path.glob(".*.tmp"))
