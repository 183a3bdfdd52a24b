"""The ECU's control laws: a mode and its inputs in, four coil currents out. Pure functions.

* **Passive**: one fixed current on every corner.
* **Skyhook** (semi-active, on/off-quadrant): the force a damper to the sky would give,
  ``F = -c_sky·v_body``, where the damper can give it. A damper only pushes against its own
  relative velocity ``v_rel`` (extension positive), so the demand is reachable when
  ``v_body·v_rel > 0``; the current is then the one whose steady-state force at ``v_rel`` is
  ``c_sky·|v_body|`` (the ECU's calibration of its dampers, ``MRDamperParams``, inverted),
  and ``current_min_a`` otherwise. ``v_body`` is the corner's vertical body velocity from
  the IMU (:mod:`sim_ecu.estimator`), ``v_rel`` the derivative of the corner's suspension
  travel (``SuspensionTravel``).
* **Preview**: skyhook plus a feed-forward from the predicted energies. Each mode's predicted
  energy of the next 0.5 s, the larger of its body band (0–3 Hz) and its wheel-hop band
  (8–15 Hz), maps linearly from ``preview_on_db`` (nothing added) to ``preview_full_db``
  (the full ``preview_current_a``); the largest of heave, pitch and roll sets the
  feed-forward, and each corner takes the larger of skyhook and feed-forward. The
  predictions say how much energy comes in each mode, not which wheel meets it (and an
  energy has no sign), so the feed-forward firms all four corners alike, ahead of a shock,
  so that the coil's field has built up (20–40 ms) when the shock arrives.
* **FailSafe**: ``failsafe_current_a`` on every corner; **HardFault**: 0 A.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from hil.sim.mr_damper import MRDamperParams
from sim_ecu.modes import DamperMode

N_CORNERS = 4
HEAVE, PITCH, ROLL = 0, 1, 2
BODY_BAND, WHEEL_HOP_BAND = 0, 2  # 0-3 Hz and 8-15 Hz


@dataclass(frozen=True)
class ControlConfig:
    current_min_a: float = 0.0
    current_max_a: float = 2.0
    #: Passive: about the van's own passive dampers at 0.3 m/s (docs/ecu.md).
    passive_current_a: float = 0.25
    failsafe_current_a: float = 1.0
    #: Skyhook: the sky damper's coefficient (about half the body's critical damping per
    #: corner for the loaded van).
    skyhook_ns_per_m: float = 10000.0
    #: Preview feed-forward: predicted energy (dB) where it starts and where it is full.
    preview_on_db: float = -10.0
    preview_full_db: float = 10.0
    preview_current_a: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise ValueError(f"{f.name} must be a finite number, got {value!r}")
        if not 0 <= self.current_min_a < self.current_max_a:
            raise ValueError("need 0 <= current_min_a < current_max_a")
        for name in ("passive_current_a", "failsafe_current_a", "preview_current_a"):
            if not self.current_min_a <= getattr(self, name) <= self.current_max_a:
                raise ValueError(f"{name} must lie within the current limits")
        if self.skyhook_ns_per_m < 0:
            raise ValueError("skyhook_ns_per_m must not be negative")
        if self.preview_full_db <= self.preview_on_db:
            raise ValueError("preview_full_db must be above preview_on_db")


def skyhook_currents(body_velocity_mps: np.ndarray, relative_velocity_mps: np.ndarray,
                     cfg: ControlConfig, damper: MRDamperParams) -> np.ndarray:
    """(4,) corner body velocities and (4,) suspension velocities (extension positive) ->
    (4,) currents."""
    demand_n = -cfg.skyhook_ns_per_m * np.asarray(body_velocity_mps, dtype=float)
    i = damper.current_for_force_a(relative_velocity_mps, demand_n, iterations=16)
    return np.clip(i, cfg.current_min_a, cfg.current_max_a)


def preview_currents(energy_db: np.ndarray, cfg: ControlConfig) -> np.ndarray:
    """(3, 4) predicted band energies (heave/pitch/roll x bands, dB) -> (4,) feed-forward
    currents."""
    def level(db: float) -> float:
        return float(np.clip((db - cfg.preview_on_db) / (cfg.preview_full_db - cfg.preview_on_db),
                             0.0, 1.0))

    share = max(level(energy_db[m, band]) for m in (HEAVE, PITCH, ROLL)
                for band in (BODY_BAND, WHEEL_HOP_BAND))
    return np.full(N_CORNERS, cfg.current_min_a + share * (cfg.preview_current_a
                                                           - cfg.current_min_a))


def currents_for(mode: DamperMode, cfg: ControlConfig, damper: MRDamperParams,
                 body_velocity_mps: np.ndarray, relative_velocity_mps: np.ndarray,
                 energy_db: np.ndarray | None) -> np.ndarray:
    """The four coil currents of one control cycle."""
    if mode is DamperMode.HARD_FAULT:
        return np.zeros(N_CORNERS)
    if mode is DamperMode.FAILSAFE:
        return np.full(N_CORNERS, cfg.failsafe_current_a)
    if mode is DamperMode.PASSIVE:
        return np.full(N_CORNERS, cfg.passive_current_a)
    sky = skyhook_currents(body_velocity_mps, relative_velocity_mps, cfg, damper)
    if mode is DamperMode.PREVIEW and energy_db is not None:
        return np.maximum(sky, preview_currents(energy_db, cfg))  # both within the limits
    return sky
