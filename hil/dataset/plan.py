"""The seed paper's training set (section 3.1.2-3.1.3) as a list of scenarios.

Three categories of road, equally many runs each: ISO 8608 class C and D random roads;
symmetric (bilateral) bumps; single-sided bumps. The bump runs lie on a mildly rough
class A or B road, so that "flat" stretches carry the sensor-realistic texture a real
road has. Speeds cover the seed's training range (30-100 km/h, a third of the runs
changing speed along the way) and the mass its "normal payload" (4500-6500 kg for the
5500 kg van). Potholes, the 15 cm obstacles of Track B and everything outside those
speed and mass ranges are held out: they are the test tracks' out-of-distribution
boundary. (``speed_kmh`` and ``total_mass_kg``, ``hil dataset --speed-kmh/--mass-kg``,
widen them for a model meant to cover the whole envelope.)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from hil.sim.road import Obstacle
from hil.sim.scenario import Scenario
from hil.sim.speed import SpeedProfile
from hil.units import KMH_PER_MPS

CATEGORIES = ("random_road", "symmetric_bumps", "single_sided_bumps")
#: The optional fourth category (``DatasetPlan.quiet_runs``): smooth and class A roads
#: without obstacles, where nothing is coming and a predictor must stay at the floor.
QUIET = "quiet_road"


@dataclass(frozen=True)
class DatasetPlan:
    """What to build; every field lands in the dataset's manifest."""

    runs: int = 96
    seed: int = 0
    run_duration_s: float = 45.0
    vehicle: str = "lcf_van"
    speed_kmh: tuple[float, float] = (30.0, 100.0)
    total_mass_kg: tuple[float, float] = (4500.0, 6500.0)
    random_classes: tuple[str, ...] = ("C", "D")
    bump_background_classes: tuple[str, ...] = ("A", "B")
    bump_height_m: tuple[float, float] = (0.02, 0.12)
    bump_length_m: tuple[float, float] = (0.3, 3.0)
    bump_spacing_m: tuple[float, float] = (35.0, 90.0)
    #: Share of steady-state samples kept (seed: 10 %); transient samples are all kept.
    steady_keep: float = 0.10
    #: A sample is transient if an axle meets an obstacle within this window around it...
    transient_window_s: tuple[float, float] = (-0.5, 1.0)
    #: ...or any target channel exceeds its run median by this much.
    transient_excess_db: float = 6.0
    validation_share: float = 0.2
    #: Extra runs on smooth or class A roads without obstacles (none in the seed's plan),
    #: appended after the ``runs``: those keep the roads, seeds and splits they have
    #: without them. Their steady samples are kept at ``quiet_steady_keep``.
    quiet_runs: int = 0
    quiet_classes: tuple[str, ...] = ("smooth", "A")
    quiet_steady_keep: float = 0.3

    def __post_init__(self) -> None:
        if self.quiet_runs < 0 or not 0.0 < self.quiet_steady_keep <= 1.0:
            raise ValueError("quiet_runs >= 0 and quiet_steady_keep in (0, 1] required")
        if self.runs < len(CATEGORIES) * 2:
            raise ValueError(f"need at least {len(CATEGORIES) * 2} runs (got {self.runs})")
        if not 0.0 < self.steady_keep <= 1.0:
            raise ValueError(f"steady_keep must be in (0, 1] (got {self.steady_keep})")
        if not 0.0 < self.validation_share < 1.0:
            raise ValueError(f"validation_share must be in (0, 1) (got {self.validation_share})")
        for name, (lo, hi), bound in (("speed_kmh", self.speed_kmh, (5.0, 200.0)),
                                      ("total_mass_kg", self.total_mass_kg,
                                       (1000.0, 20000.0))):
            if not bound[0] <= lo <= hi <= bound[1]:
                raise ValueError(f"{name} must be a range LO <= HI within {bound[0]:g}-"
                                 f"{bound[1]:g} (got {lo:g} {hi:g})")
        if not 10.0 <= self.run_duration_s <= 600.0:
            raise ValueError(
                f"run_duration_s must be between 10 and 600 s (got {self.run_duration_s})"
            )

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class RunSpec:
    index: int
    category: str
    split: str  # "train" or "val"
    scenario: Scenario


def plan_runs(plan: DatasetPlan) -> list[RunSpec]:
    """Deterministic from ``plan.seed``: the same plan gives the same runs."""
    rng = np.random.default_rng([plan.seed, 0xDA7A])
    categories = [CATEGORIES[i % len(CATEGORIES)] for i in range(plan.runs)]
    # The split has its own generator: changing the validation share moves runs between
    # splits but does not change any run's road.
    splits = _split_by_run(categories, plan.validation_share,
                           np.random.default_rng([plan.seed, 0x5B17]))
    specs = []
    for i, (category, split) in enumerate(zip(categories, splits, strict=True)):
        run_seed = int(rng.integers(0, 2**31 - 1))
        specs.append(RunSpec(i, category, split, _scenario(plan, i, category, run_seed, rng)))
    quiet_split = np.random.default_rng([plan.seed, 0x9013])
    n_val = round(plan.quiet_runs * plan.validation_share) if plan.quiet_runs > 1 else 0
    val = set(quiet_split.choice(plan.quiet_runs, size=n_val, replace=False).tolist())
    for j in range(plan.quiet_runs):
        i = plan.runs + j
        run_seed = int(rng.integers(0, 2**31 - 1))
        specs.append(RunSpec(i, QUIET, "val" if j in val else "train",
                             _scenario(plan, i, QUIET, run_seed, rng)))
    return specs


def _split_by_run(categories: list[str], share: float, rng: np.random.Generator) -> list[str]:
    """Whole runs go to validation, the same share from each category (never windows)."""
    splits = ["train"] * len(categories)
    for category in CATEGORIES:
        members = [i for i, c in enumerate(categories) if c == category]
        n_val = max(1, round(len(members) * share))
        for i in rng.choice(members, size=n_val, replace=False):
            splits[int(i)] = "val"
    return splits


def _speed_profile(plan: DatasetPlan, rng: np.random.Generator) -> SpeedProfile:
    lo, hi = plan.speed_kmh
    v0 = float(rng.uniform(lo, hi))
    if rng.random() < 2 / 3:
        return SpeedProfile.constant(round(v0, 2))
    # Change speed once, at a comfortable 0.5-1.5 m/s², somewhere in the run.
    v1 = float(rng.uniform(lo, hi))
    accel = float(rng.uniform(0.5, 1.5))
    ramp_s = max(abs(v1 - v0) / KMH_PER_MPS / accel, 1.0)
    t0 = float(rng.uniform(5.0, max(plan.run_duration_s - ramp_s - 5.0, 5.5)))
    return SpeedProfile(((0.0, round(v0, 2)), (round(t0, 3), round(v0, 2)),
                         (round(t0 + ramp_s, 3), round(v1, 2))))


def _scenario(
    plan: DatasetPlan, index: int, category: str, seed: int, rng: np.random.Generator
) -> Scenario:
    speed = _speed_profile(plan, rng)
    mass = round(float(rng.uniform(*plan.total_mass_kg)), 1)
    distance_m = float(speed.distance_m(np.array([plan.run_duration_s]))[0])
    obstacles: list[Obstacle] = []
    road_class: str | None
    if category == QUIET:
        road_class = plan.quiet_classes[index % len(plan.quiet_classes)]
        road_class = None if road_class == "smooth" else road_class
    elif category == "random_road":
        road_class = str(rng.choice(plan.random_classes))
    else:
        road_class = str(rng.choice(plan.bump_background_classes))
        position = float(rng.uniform(*plan.bump_spacing_m)) * 0.5 + 10.0
        while position < distance_m - 10.0:
            side = "both" if category == "symmetric_bumps" else str(rng.choice(["left", "right"]))
            obstacles.append(Obstacle(
                kind="bump",
                position_m=round(position, 3),
                height_m=round(float(rng.uniform(*plan.bump_height_m)), 4),
                length_m=round(float(rng.uniform(*plan.bump_length_m)), 3),
                side=side,
                shape=str(rng.choice(["haversine", "trapezoid"])),
            ))
            position += float(rng.uniform(*plan.bump_spacing_m))
    return Scenario(
        name=f"train_{index:03d}_{category}",
        description=f"training run {index}: {category} on "
                    + (f"class {road_class}" if road_class else "a smooth road"),
        vehicle=plan.vehicle,
        speed=speed,
        seed=seed,
        total_mass_kg=mass,
        duration_s=plan.run_duration_s,
        road_class=road_class,
        obstacles=tuple(obstacles),
        source="hil.dataset.plan",
    )
