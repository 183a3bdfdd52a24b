"""The damper ECU's mode logic: which control law may run, given the health of its inputs.

A pure ``ModeManager.step(now_s, health) -> ModeDecision``, evaluated every control cycle,
so a fault changes the mode in the cycle that first sees it. The rules, from the most
severe down:

* **HardFault** (0 A on every corner): an internal fault of the ECU itself. Latched.
* **FailSafe** (a fixed medium current on every corner): the IMU is lost (no valid frame
  within ``imu_timeout_s``) or its frames fail their E2E check; or the dampers' travel
  sensors are (``FaultActuator``: no valid SuspensionTravel within ``travel_timeout_s``, or
  one failing its E2E check), without which no semi-active law knows which way a damper
  can push. An MR damper at 0 A is at its softest, so "current off" is not a safe state
  while the ECU is alive.
* **Passive** or **Skyhook** when that is the configured mode.
* **Preview** (skyhook plus the feed-forward from the predicted energies) when configured
  and the predictions are healthy: a valid prediction (PredValid = 1, frames passing CRC and
  alive-counter checks) within ``prediction_timeout_s``, and none of those faults for the
  last ``preview_recovery_s``. Otherwise **Skyhook**, with the fault bits saying why.

Every transition is counted and kept (time, from, to, why) for the ECU's log and status.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hil.canbus.bus_facts import DamperMode, FaultBit

#: The faults that leave no semi-active law to run.
FAILSAFE_FAULTS = frozenset({FaultBit.IMU_LOST, FaultBit.IMU_E2E, FaultBit.ACTUATOR})
CONFIGURABLE = (DamperMode.PASSIVE, DamperMode.SKYHOOK, DamperMode.PREVIEW)


@dataclass(frozen=True)
class ModeConfig:
    #: The mode the ECU runs when its inputs allow it.
    requested: DamperMode = DamperMode.PREVIEW
    prediction_timeout_s: float = 0.050
    #: Healthy predictions needed after a prediction fault before preview resumes.
    preview_recovery_s: float = 0.5
    imu_timeout_s: float = 0.020
    wheel_timeout_s: float = 0.050
    travel_timeout_s: float = 0.020

    def __post_init__(self) -> None:
        if self.requested not in CONFIGURABLE:
            raise ValueError(f"the requested mode must be one of "
                             f"{', '.join(m.name.lower() for m in CONFIGURABLE)}")
        for name in ("prediction_timeout_s", "preview_recovery_s", "imu_timeout_s",
                     "wheel_timeout_s", "travel_timeout_s"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")


@dataclass(frozen=True)
class InputHealth:
    """What the ECU's listener saw, as times on the ECU's clock (None = never)."""

    last_valid_prediction_s: float | None = None  # PredStatus with PredValid = 1, E2E ok
    last_prediction_e2e_error_s: float | None = None  # a Pred* frame failed CRC/counter
    prediction_says_invalid: bool = True  # the newest PredStatus has PredValid = 0
    last_imu_s: float | None = None
    last_imu_e2e_error_s: float | None = None
    last_wheel_s: float | None = None
    last_travel_s: float | None = None
    last_travel_e2e_error_s: float | None = None
    internal_fault: bool = False
    actuator_fault: bool = False


@dataclass(frozen=True)
class ModeDecision:
    mode: DamperMode
    faults: frozenset[FaultBit]
    changed: bool


@dataclass(frozen=True)
class Transition:
    time_s: float
    old: DamperMode
    new: DamperMode
    faults: frozenset[FaultBit]


@dataclass
class ModeManager:
    config: ModeConfig = field(default_factory=ModeConfig)
    mode: DamperMode = DamperMode.SKYHOOK
    transitions: list[Transition] = field(default_factory=list)
    _hard_fault: bool = False
    _last_prediction_fault_s: float = -math.inf

    @property
    def transition_count(self) -> int:
        return len(self.transitions)

    def step(self, now_s: float, health: InputHealth) -> ModeDecision:
        cfg = self.config
        faults: set[FaultBit] = set()

        def stale(last_s: float | None, timeout_s: float) -> bool:
            return last_s is None or now_s - last_s > timeout_s

        def recent(error_s: float | None, window_s: float) -> bool:
            return error_s is not None and now_s - error_s <= window_s

        if stale(health.last_valid_prediction_s, cfg.prediction_timeout_s):
            faults.add(FaultBit.PRED_STALE)
        if recent(health.last_prediction_e2e_error_s, cfg.prediction_timeout_s):
            faults.add(FaultBit.PRED_E2E)
        if health.prediction_says_invalid:
            faults.add(FaultBit.PRED_INVALID)
        if faults:
            self._last_prediction_fault_s = now_s
        if stale(health.last_imu_s, cfg.imu_timeout_s):
            faults.add(FaultBit.IMU_LOST)
        if recent(health.last_imu_e2e_error_s, cfg.imu_timeout_s):
            faults.add(FaultBit.IMU_E2E)
        if stale(health.last_wheel_s, cfg.wheel_timeout_s):
            faults.add(FaultBit.WHEEL_SPEED_LOST)
        if (health.actuator_fault or stale(health.last_travel_s, cfg.travel_timeout_s)
                or recent(health.last_travel_e2e_error_s, cfg.travel_timeout_s)):
            faults.add(FaultBit.ACTUATOR)
        if health.internal_fault:
            faults.add(FaultBit.INTERNAL)
            self._hard_fault = True

        if self._hard_fault:
            new = DamperMode.HARD_FAULT
        elif faults & FAILSAFE_FAULTS:
            new = DamperMode.FAILSAFE
        elif cfg.requested is not DamperMode.PREVIEW:
            new = cfg.requested
        elif now_s - self._last_prediction_fault_s >= cfg.preview_recovery_s:
            new = DamperMode.PREVIEW
        else:
            new = DamperMode.SKYHOOK
        frozen = frozenset(faults)
        changed = new is not self.mode
        if changed:
            self.transitions.append(Transition(now_s, self.mode, new, frozen))
            self.mode = new
        return ModeDecision(new, frozen, changed)
