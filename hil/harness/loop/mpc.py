"""A clairvoyant, NON-CAUSAL model-predictive controller: what any semi-active law could
reach with this van, these MR dampers (coil lag included) and these roads.

It is no ECU: it reads the plant's true full state and the true road ahead. Every
``period_s`` (on an ECU cycle) it copies the plant's state (body and wheels, positions and
velocities) and its dampers' effective currents, and for each of a set of candidate current
plans simulates the plant ahead over ``horizon_s`` — the same ride model, MR damper forces
and first-order coil lag, on the true road under the wheels (``mpc``) — then applies the
best plan's first period. A plan holds, for ``hold`` periods, one action per corner (or per
axle): a constant current from ``levels_a`` or skyhook; after its hold every corner follows
skyhook (the base law). The all-skyhook plan is always a candidate, so in its own cost the
controller never does worse than skyhook over the horizon.

* In the simulation ahead, **skyhook** is the ECU's law (the tuned coefficient, hybrid share
  and stop guard of the ECU's ``[ecu.control]``) fed with the *true* corner velocities and
  travel, every 5 ms. In the loop a skyhook corner takes the ECU's own command (its
  estimated velocities), so with skyhook as its only candidate the run is the ECU's skyhook
  run, bit for bit.
* **Cost** of a plan over the horizon's output samples: the ISO 2631-1 Wk-weighted heave
  acceleration at the centre of mass squared (the filter continued from its state on the
  true record so far: the ride metric's own signal), plus ``tyre_weight`` × the mean over
  the corners of the dynamic tyre load coefficient squared, plus ``stop_weight`` per corner
  and sample beyond a stop's clearance (the ride metric's stop hits).
* ``mpc_rear`` (``rear_only``): the front corners stay on the ECU's skyhook, the plans
  choose the rear corners' currents only, and the road is known only where the front axle
  has already been (the causal ceiling's road, :func:`hil.model.ceiling.known_road`): the
  rear wheels' road for the next L/v, the front wheels' held at its last height. Its road
  knowledge is causal, its state knowledge (the true state) is not: still NON-CAUSAL.

The plant's forward simulation is :meth:`hil.sim.vehicle.RideModel.substep_many` over all
candidate plans at once, with the damper forces of ``MRDamperParams.force_at_n`` and the
coil lag of ``MRDamper`` (no transport delay: refused): a fixed number of numpy calls per
substep whatever the number of plans, 0.5-0.7 s per decision for 511 plans over 0.4 s on
the development machine. Slow by design; docs/ecu.md has what it measured.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.metrics.iso2631 import _sos as weighting_sos
from hil.model.ceiling import known_road
from hil.sim.mr_damper import MRDamperParams
from hil.sim.vehicle import N_DOF
from sim_ecu.control import ControlConfig

if TYPE_CHECKING:
    from hil.harness.loop.plant import PlantNode
    from sim_ecu.controller import EcuController, EcuCycle
    from sim_ecu.inputs import EcuInputs

#: The closed loop's names of the two variants (both NON-CAUSAL).
MPC_CONTROLLERS = ("mpc", "mpc_rear")
NON_CAUSAL = "NON-CAUSAL"
ECU_PERIOD_S = 0.005


@dataclass(frozen=True)
class MpcConfig:
    """The clairvoyant controller's search: how often, how far ahead, which plans."""

    #: A decision every this long (s; a whole number of 5 ms ECU cycles).
    period_s: float = 0.02
    #: How far ahead each plan is simulated (s).
    horizon_s: float = 0.4
    #: The constant currents (A) a corner may hold instead of skyhook.
    levels_a: tuple[float, ...] = (0.0, 0.5, 2.0)
    #: How many periods a plan's action is held before skyhook takes over.
    holds: tuple[int, ...] = (1, 4)
    #: One action per corner (True: (1 + levels)^4 actions, the per-axle ones among them) or
    #: per axle. The simulation's cost is mostly numpy's per-call overhead: 511 plans cost
    #: about twice 31.
    per_corner: bool = True
    #: The cost's weights (per output sample): the mean squared dynamic tyre load
    #: coefficient against the Wk-weighted heave acceleration squared (m²/s⁴), and each
    #: corner beyond a stop. From two exploratory 8 s runs of dev_proving at 50 km/h
    #: (20: Wk -17 %, tyre load -6 %; 60: Wk -15 %, tyre load +1 %, against skyhook).
    tyre_weight: float = 20.0
    stop_weight: float = 10.0
    #: The rear-axle variant: front on the ECU's skyhook, the road ahead of the front axle
    #: unknown (see the module docstring).
    rear_only: bool = False
    #: A corner on skyhook takes the true-state skyhook's current (the simulation's) in the
    #: loop too, not the ECU's: with no levels, skyhook with perfect velocities and travel.
    true_skyhook: bool = False

    def __post_init__(self) -> None:
        ticks = self.period_s / ECU_PERIOD_S
        if not self.period_s > 0 or abs(ticks - round(ticks)) > 1e-9:
            raise ValueError(f"mpc period_s = {self.period_s!r}: a whole number of 5 ms cycles")
        if not self.horizon_s >= self.period_s:
            raise ValueError("mpc horizon_s must be at least one period")
        if not self.holds or min(self.holds) < 1:
            raise ValueError("mpc holds must be one or more whole periods >= 1")
        if self.tyre_weight < 0 or self.stop_weight < 0:
            raise ValueError("mpc weights must not be negative")

    @property
    def ticks_per_period(self) -> int:
        return round(self.period_s / ECU_PERIOD_S)

    @property
    def horizon_ticks(self) -> int:
        return math.ceil(self.horizon_s / ECU_PERIOD_S - 1e-9)

    def plans(self) -> np.ndarray:
        """(R, horizon ticks, 4) the candidate plans' currents per ECU cycle and corner; NaN:
        skyhook. Row 0 is all skyhook."""
        actions = (math.nan, *self.levels_a)
        if self.rear_only:
            groups = [(2,), (3,)] if self.per_corner else [(2, 3)]
        else:
            groups = [(0,), (1,), (2,), (3,)] if self.per_corner else [(0, 1), (2, 3)]
        per_period = self.ticks_per_period
        n = self.horizon_ticks
        rows = [np.full((n, 4), math.nan)]
        for choice in itertools.product(actions, repeat=len(groups)):
            if all(math.isnan(c) for c in choice):
                continue
            corners = np.full(4, math.nan)
            for group, value in zip(groups, choice, strict=True):
                corners[list(group)] = value
            for hold in self.holds:
                plan = np.full((n, 4), math.nan)
                plan[:min(n, hold * per_period)] = corners
                rows.append(plan)
        return np.array(rows)


class TrueSkyhook:
    """The ECU's skyhook (hybrid share and stop guard included) on true states (R, 14)."""

    def __init__(self, control: ControlConfig, damper: MRDamperParams,
                 deflection: np.ndarray, bump_m: np.ndarray, rebound_m: np.ndarray) -> None:
        self.control = control
        self.damper = damper
        self._d = deflection
        self._d_body = deflection[:, :3]
        self._bump, self._rebound = bump_m, rebound_m

    def currents(self, x: np.ndarray) -> np.ndarray:
        cfg = self.control
        qd = x[:, N_DOF:]
        v_rel = qd @ self._d.T
        v_body = qd[:, :3] @ self._d_body.T
        s = cfg.groundhook_share
        if s:
            v_body = (1.0 - s) * v_body - s * (v_body - v_rel)
        out = self.damper.current_for_force_many_a(v_rel, -cfg.skyhook_ns_per_m * v_body)
        out = np.clip(out, cfg.current_min_a, cfg.current_max_a)
        if cfg.stop_guard_m > 0:
            travel = x[:, :N_DOF] @ self._d.T
            margin = np.where(v_rel < 0, self._bump + travel, self._rebound - travel)
            level = np.clip(1.0 - margin / cfg.stop_guard_m, 0.0, 1.0)
            guard = cfg.current_min_a + level * (v_rel != 0) * (cfg.current_max_a
                                                                 - cfg.current_min_a)
            out = np.maximum(out, guard)
        return out


class Planner:
    """The decisions: reads the plant node (true state, road, record so far), chooses a
    plan every period and gives each ECU cycle its currents."""

    def __init__(self, plant: PlantNode, control: ControlConfig, ecu_damper: MRDamperParams,
                 config: MpcConfig) -> None:
        damper = plant.ride.damper.params
        if damper.delay_s > 0:
            raise ValueError("the clairvoyant controller models no transport delay "
                             "(--delay-ms 0 only)")
        self.plant = plant
        self.config = config
        self.setup = setup = plant.setup
        self.model = plant.ride.model
        self.damper = damper
        self.plans = config.plans()
        params = setup.params
        self.law = TrueSkyhook(control, ecu_damper, self.model.matrices.deflection,
                               np.array(params.bump_stop_clearance_m),
                               np.array(params.rebound_clearance_m))
        self._c0 = damper.viscous_ns_per_m
        self._decay = math.exp(-setup.h / damper.lag_s) if damper.lag_s > 0 else 0.0
        self._tick_substeps = round(ECU_PERIOD_S / setup.h)
        self._steps = config.horizon_ticks * self._tick_substeps
        self._static = np.array(params.static_tyre_load_n())
        self._sos = weighting_sos("Wk", setup.scenario.sample_rate_hz)
        self._zi = np.zeros((len(self._sos), 2))
        self._seen = 0  # record samples the Wk state has taken
        self._plan: np.ndarray | None = None  # the chosen plan's ticks of this period
        self._tick = 0
        self.decisions = 0
        self.chosen: Counter[int] = Counter()
        self.decide_s = 0.0
        #: The chosen plan's own predicted cost and the skyhook plan's, summed.
        self.cost_chosen = 0.0
        self.cost_skyhook = 0.0

    # ----------------------------------------------------------------- the loop
    def currents(self, now_s: float, ecu_currents: np.ndarray) -> np.ndarray:
        """The currents of the ECU cycle at ``now_s``, given the ECU's own (skyhook)."""
        if now_s < 0 or self.plant.done:
            return ecu_currents
        if self._plan is None or self._tick >= self.config.ticks_per_period:
            self._plan = self.decide()
            self._tick = 0
        row = self._plan[self._tick]
        self._tick += 1
        if self.config.true_skyhook:
            ecu_currents = self.law.currents(self.plant.ride.model.x[None])[0]
        return np.where(np.isnan(row), ecu_currents, row)

    def decide(self) -> np.ndarray:
        """Simulate every plan ahead from the plant's state now; the best one's ticks."""
        t0 = time.perf_counter()
        new = self.plant.heave_accel_since(self._seen)
        if len(new):
            from scipy.signal import sosfilt

            _, self._zi = sosfilt(self._sos, new, zi=self._zi)
            self._seen += len(new)
        # One plan: nothing to choose, nothing to simulate.
        costs = self.costs(self.plans) if len(self.plans) > 1 else np.zeros(1)
        best = int(np.argmin(costs))
        self.decisions += 1
        self.chosen[best] += 1
        self.cost_chosen += float(costs[best])
        self.cost_skyhook += float(costs[0])
        self.decide_s += time.perf_counter() - t0
        return self.plans[best]

    # ------------------------------------------------------------ the plant ahead
    def road_ahead(self, k0: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Road under the wheels (steps + 1, 4) and pitch moments (steps + 1,) from substep
        ``k0``: the true road, or (``rear_only``) the road known at ``k0``."""
        k = np.arange(k0, k0 + steps + 1)
        if self.config.rear_only:
            zr, accel = known_road(self.setup, k)
        else:
            distance, _, accel = self.setup.kinematics(k)
            zr = self.setup.road_under_wheels(distance)
        return zr, self.setup.pitch_moment_nm(accel)

    def costs(self, plans: np.ndarray) -> np.ndarray:
        """Each plan's cost over the horizon from the plant's state now (R,)."""
        ahead = self.simulate(plans)
        cost = self.config.tyre_weight * ahead["tyre"] + self.config.stop_weight * ahead["hits"]
        if ahead["heave"].shape[1]:
            from scipy.signal import sosfilt

            zi = np.repeat(self._zi[:, None, :], len(plans), axis=1)
            aw, _ = sosfilt(self._sos, ahead["heave"], axis=-1, zi=zi)
            cost = cost + np.sum(aw**2, axis=1)
        return cost

    def simulate(self, plans: np.ndarray) -> dict[str, np.ndarray]:
        """The plant ahead from its state now under each plan (R, ticks, 4): the heave
        acceleration at each output sample (R, S), and summed over them the mean squared
        dynamic tyre load coefficient (R,) and the corners beyond a stop (R,)."""
        plant, model, setup = self.plant, self.model, self.setup
        k0, steps = plant.k, min(self._steps, setup.n_steps - plant.k)
        zr, moment = self.road_ahead(k0, steps)
        rows = len(plans)
        x = np.repeat(plant.ride.model.x[None].astype(float), rows, axis=0)
        eff = np.repeat(plant.ride.damper.effective_current_a[None], rows, axis=0)
        target = np.repeat(plant.ride.damper.commanded_current_a[None], rows, axis=0)
        p = self.damper
        lo, hi = p.current_min_a, p.current_max_a
        d = model.matrices.deflection
        heave, tyre, hits = [], np.zeros(rows), np.zeros(rows)
        bump, rebound = np.array(setup.params.bump_stop_clearance_m), np.array(
            setup.params.rebound_clearance_m)
        moments = np.empty(rows)
        for j in range(steps):
            if j % self._tick_substeps == 0:
                plan = plans[:, j // self._tick_substeps]
                free = np.isnan(plan)
                target = np.clip(np.where(free, self.law.currents(x), plan) if free.any()
                                 else plan, lo, hi)
            v = x[:, N_DOF:] @ d.T
            i = np.clip(eff, lo, hi)
            force = -((p.viscous_ns_per_m + p.viscous_growth_ns_per_m_per_a * i) * v
                      + (p.yield_zero_n - p.yield_max_n * np.expm1(-i / p.yield_saturation_a))
                      * np.tanh(v / p.smoothing_velocity_mps))
            moments.fill(moment[j])
            x_next, w = model.substep_many(x, zr[j], zr[j + 1], moments,
                                           external_force_n=force + self._c0 * v)
            if (k0 + j - setup.n_lead) % setup.n_sub == 0 and k0 + j >= setup.n_lead:
                w_out = model.output_inputs(w, x, zr[j])
                heave.append(model.accelerations(x, zr[j], w_out)[:, 0])
                load = model.tyre_load_n(x, zr[j], w_out)
                tyre += np.mean(((load - self._static) / self._static) ** 2, axis=1)
                travel = x[:, :N_DOF] @ d.T
                hits += np.sum((travel < -bump) | (travel > rebound), axis=1)
            eff = target + (eff - target) * self._decay
            x = x_next
        return {"heave": np.array(heave).T.reshape(rows, len(heave)), "tyre": tyre,
                "hits": hits}

    def summary(self) -> dict[str, Any]:
        return {"non_causal": NON_CAUSAL, "config": dataclasses.asdict(self.config),
                "candidates": len(self.plans), "decisions": self.decisions,
                "decide_s": self.decide_s,
                "skyhook_chosen_share": (self.chosen.get(0, 0) / self.decisions
                                         if self.decisions else 1.0),
                "predicted_cost_chosen": self.cost_chosen,
                "predicted_cost_skyhook": self.cost_skyhook}


class MpcController:
    """The ECU's controller with the planner's currents in place of its own: the ECU's
    cycle (inputs, estimator, modes, skyhook) runs unchanged, so its skyhook command is
    there for the corners a plan leaves on skyhook."""

    def __init__(self, inner: EcuController, planner: Planner) -> None:
        self.inner = inner
        self.planner = planner

    def step(self, now_s: float, inputs: EcuInputs) -> EcuCycle:
        out = self.inner.step(now_s, inputs)
        return dataclasses.replace(out, currents_a=self.planner.currents(now_s,
                                                                         out.currents_a))

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def run_cost(record: Any, config: MpcConfig, params: Any) -> float:
    """The planner's cost function over a whole recorded run (the metric's Wk filter from
    rest, the tyre and stop terms on every sample): to compare runs in its own terms."""
    from hil.metrics.iso2631 import weight

    aw = weight(record.heave_accel_mps2, record.sample_rate_hz, "Wk")
    static = np.array(params.static_tyre_load_n())
    load = record.extras["tyre_load_n"]
    travel = record.extras["suspension_travel_m"]
    hits = ((travel < -np.array(params.bump_stop_clearance_m))
            | (travel > np.array(params.rebound_clearance_m))).sum()
    tyre = np.mean(((load - static) / static) ** 2, axis=1).sum()
    return float(np.sum(aw**2) + config.tyre_weight * tyre + config.stop_weight * hits)
