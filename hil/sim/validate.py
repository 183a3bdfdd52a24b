"""Print the simulator's validation figures (the tables in docs/simulator.md).

    python -m hil.sim.validate

Every number here is also asserted, with a tolerance, by tests/test_sim_vehicle.py.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from hil.sim.params import VehicleParams, load_vehicle
from hil.sim.vehicle import RideModel, natural_frequencies_hz

H_S = 0.0005


def _symmetric() -> VehicleParams:
    p = load_vehicle("lcf_van")
    return dataclasses.replace(
        p, cg_behind_front_axle_m=p.wheelbase_m / 2, track_rear_m=p.track_front_m,
        spring_n_per_m=(150e3,) * 4, damper_ns_per_m=(8e3,) * 4,
        anti_roll_front_nm_per_rad=0.0, anti_roll_rear_nm_per_rad=0.0,
        unsprung_mass_kg=(175.0,) * 4, tyre_stiffness_n_per_m=(1.2e6,) * 4,
        tyre_damping_ns_per_m=(700.0,) * 4, bump_stop_clearance_m=(1.0,) * 4,
        rebound_clearance_m=(1.0,) * 4,
    )


def _quarter_car(p: VehicleParams, f_hz: float) -> complex:
    w = 2 * math.pi * f_hz
    ms, mu = p.sprung_mass_kg / 4, p.unsprung_mass_kg[0]
    susp = p.spring_n_per_m[0] + 1j * w * p.damper_ns_per_m[0]
    tyre = p.tyre_stiffness_n_per_m[0] + 1j * w * p.tyre_damping_ns_per_m[0]
    a = np.array([[-(w**2) * ms + susp, -susp], [-susp, -(w**2) * mu + susp + tyre]])
    return complex(np.linalg.solve(a, np.array([0.0, tyre]))[0])


def _simulated_gain(p: VehicleParams, f_hz: float) -> complex:
    model = RideModel(p, substep_s=H_S)
    n = int(8.0 / H_S)
    t = np.arange(n + 1) * H_S
    road = 0.002 * np.sin(2 * math.pi * f_hz * t)
    z = np.empty(n + 1)
    z[0] = 0.0
    for k in range(n):
        model.substep(np.full(4, road[k]), np.full(4, road[k + 1]))
        z[k + 1] = model.x[0]
    keep = t > 6.0
    w = 2 * math.pi * f_hz
    basis = np.column_stack([np.sin(w * t[keep]), np.cos(w * t[keep])])
    (s, c), *_ = np.linalg.lstsq(basis, z[keep], rcond=None)
    return complex(s, c) / 0.002


def natural_frequency_table() -> list[str]:
    """The natural-frequency table of docs/simulator.md, line by line (fast: eigenvalues)."""
    lines = ["| total mass | body modes (heave/pitch/roll, coupled) [Hz] | wheel hop [Hz] |",
             "|---|---|---|"]
    cases = [(f"{m:.0f} kg", load_vehicle("lcf_van", total_mass_kg=m))
             for m in (3000.0, 5500.0, 9000.0)]
    cases.append(("passenger_car", load_vehicle("passenger_car")))
    for label, params in cases:
        f = natural_frequencies_hz(params)
        lines.append(f"| {label} | {', '.join(f'{x:.2f}' for x in f[:3])} | "
                     f"{', '.join(f'{x:.2f}' for x in f[3:])} |")
    return lines


def main() -> None:
    p = _symmetric()
    print("Quarter-car check (symmetric van, in-phase road, body displacement / road)")
    print("| f [Hz] | analytic gain | simulated gain | gain error | phase error [mrad] |")
    print("|---|---|---|---|---|")
    for f in (0.7, 1.5, 4.0, 10.0, 14.0, 20.0):
        exact, sim = _quarter_car(p, f), _simulated_gain(p, f)
        phase_mrad = 1e3 * (np.angle(sim) - np.angle(exact))
        print(f"| {f:g} | {abs(exact):.5f} | {abs(sim):.5f} | "
              f"{abs(sim) / abs(exact) - 1:+.1e} | {phase_mrad:+.3f} |")
    print()
    print("Natural frequencies of the lcf_van (undamped linear model) [Hz]")
    for line in natural_frequency_table():
        print(line)
    print()
    van = load_vehicle("lcf_van")
    undamped = dataclasses.replace(van, damper_ns_per_m=(0.0,) * 4,
                                   tyre_damping_ns_per_m=(0.0,) * 4)
    for label, init in (("linear range", [0.01, 0.003, 0.0, 0.0, 0.001]),
                        ("with lift-off", [0.02, 0.01, 0.0, 0.0, 0.005])):
        model = RideModel(undamped, substep_s=H_S)
        model.x[: len(init)] = init
        e0 = float(model.energy_j(model.x))
        worst, contacts = 0.0, 0
        for _ in range(int(30.0 / H_S)):
            w = model.substep(np.zeros(4), np.zeros(4))
            contacts += bool(np.any(w[9:] != 0))
            worst = max(worst, abs(float(model.energy_j(model.x)) - e0))
        print(f"Undamped 30 s, {label}: worst energy error {worst / e0:.1e} of {e0:.1f} J "
              f"({contacts} substeps with contact forces)")
    model = RideModel(van, substep_s=H_S)
    start = time.perf_counter()
    for _ in range(20000):
        model.substep(np.zeros(4), np.zeros(4))
    us = (time.perf_counter() - start) / 20000 * 1e6
    print(f"Integrator cost (numpy): {us:.1f} µs per 0.5 ms substep ({500 / us:.1f}x real "
          "time for the model alone)")
    from hil.sim import kernel

    if kernel.active() is not None:
        model.x[0] = 0.01
        road = np.zeros((200001, 4))
        start = time.perf_counter()
        model.run(road)
        us = (time.perf_counter() - start) / 200000 * 1e6
        print(f"Integrator cost (compiled kernel, RideModel.run): {us:.2f} µs per substep "
              f"({500 / us:.0f}x real time)")
    else:
        print(kernel.describe())


if __name__ == "__main__":
    main()
