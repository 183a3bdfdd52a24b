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
* **Preview**, one of two laws (``preview_law``). A predicted energy (dB) becomes a level
  from 0 at ``preview_on_db`` to 1 at ``preview_full_db``.

  - ``floor``: skyhook plus a feed-forward. Each mode's predicted energy of the next 0.5 s,
    the larger of its body band (0–3 Hz) and its wheel-hop band (8–15 Hz), sets a level;
    the largest of heave, pitch and roll sets a current floor of level ·
    ``preview_current_a`` on all four corners, and each corner takes the larger of skyhook
    and floor. The predictions say how much energy comes in each mode, not which wheel
    meets it (and an energy has no sign), so the floor firms all corners alike, ahead of a
    shock, so that the coil's field has built up (20–40 ms) when the shock arrives. (Pitch
    and roll energies are of rad/s² and sit some 20–40 dB below heave's m/s²: with one
    threshold for all three, heave decides.)
  - ``schedule``: skyhook with its coefficient scheduled on the predicted heave spectrum,
    ``c_sky · (1 + preview_body_gain · body) · (1 − preview_harsh_soften · harsh)``, with
    ``body`` the level of the 0–3 Hz band and ``harsh`` that of the louder of 3–8 and
    8–15 Hz: firmer body control when body motion is coming, softer when harsh (Wk-weighted,
    4–8 Hz) input is, which a damper can only transmit.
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
BODY_BAND, MID_BAND, WHEEL_HOP_BAND = 0, 1, 2  # 0-3, 3-8 and 8-15 Hz
PREVIEW_LAWS = ("floor", "schedule")


@dataclass(frozen=True)
class ControlConfig:
    current_min_a: float = 0.0
    current_max_a: float = 2.0
    #: Passive: about the van's own passive dampers at 0.3 m/s (docs/ecu.md).
    passive_current_a: float = 0.25
    failsafe_current_a: float = 1.0
    #: Skyhook: the sky damper's coefficient (the best of 2.5, 5, 10 and 20 kN·s/m on the
    #: development runs of docs/ecu.md; about a quarter of the loaded van's critical body
    #: damping per corner).
    skyhook_ns_per_m: float = 5000.0
    #: Preview: "floor" (a feed-forward current floor) or "schedule" (skyhook's coefficient
    #: scheduled on the predicted spectrum); see the module docstring.
    preview_law: str = "floor"
    #: Predicted energy (dB) where the preview's level starts (0) and where it is full (1).
    preview_on_db: float = -10.0
    preview_full_db: float = 10.0
    #: floor: the current at full level (the best of 0.5, 1 and 2 A on the development runs).
    preview_current_a: float = 0.5
    #: schedule: c_sky · (1 + body_gain · body level) · (1 − harsh_soften · harsh level).
    preview_body_gain: float = 1.0
    preview_harsh_soften: float = 0.5

    def __post_init__(self) -> None:
        if self.preview_law not in PREVIEW_LAWS:
            raise ValueError(f"preview_law must be one of {', '.join(PREVIEW_LAWS)}, got "
                             f"{self.preview_law!r}")
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "preview_law":
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{f.name} must be a number, got {value!r}")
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
        if self.preview_body_gain < 0:
            raise ValueError("preview_body_gain must not be negative")
        if not 0 <= self.preview_harsh_soften <= 1:
            raise ValueError("preview_harsh_soften must lie within 0 ... 1")


def skyhook_currents(body_velocity_mps: np.ndarray, relative_velocity_mps: np.ndarray,
                     cfg: ControlConfig, damper: MRDamperParams,
                     sky_ns_per_m: float | None = None) -> np.ndarray:
    """(4,) corner body velocities and (4,) suspension velocities (extension positive) ->
    (4,) currents; ``sky_ns_per_m`` overrides the configured coefficient."""
    c_sky = cfg.skyhook_ns_per_m if sky_ns_per_m is None else sky_ns_per_m
    demand_n = -c_sky * np.asarray(body_velocity_mps, dtype=float)
    i = damper.current_for_force_a(relative_velocity_mps, demand_n)
    return np.clip(i, cfg.current_min_a, cfg.current_max_a)


def preview_level(db: float, cfg: ControlConfig) -> float:
    """A predicted energy (dB) as a level from 0 (at ``preview_on_db``) to 1 (at full)."""
    return float(np.clip((db - cfg.preview_on_db) / (cfg.preview_full_db - cfg.preview_on_db),
                         0.0, 1.0))


def scheduled_sky_ns_per_m(energy_db: np.ndarray, cfg: ControlConfig) -> float:
    """The schedule law's skyhook coefficient from the predicted heave spectrum."""
    body = preview_level(energy_db[HEAVE, BODY_BAND], cfg)
    harsh = preview_level(max(energy_db[HEAVE, MID_BAND], energy_db[HEAVE, WHEEL_HOP_BAND]),
                          cfg)
    return (cfg.skyhook_ns_per_m * (1.0 + cfg.preview_body_gain * body)
            * (1.0 - cfg.preview_harsh_soften * harsh))


def preview_currents(energy_db: np.ndarray, cfg: ControlConfig) -> np.ndarray:
    """(3, 4) predicted band energies (heave/pitch/roll x bands, dB) -> (4,) feed-forward
    currents (the floor law)."""
    share = max(preview_level(energy_db[m, band], cfg) for m in (HEAVE, PITCH, ROLL)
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
    if mode is DamperMode.PREVIEW and energy_db is not None:
        if cfg.preview_law == "schedule":
            return skyhook_currents(body_velocity_mps, relative_velocity_mps, cfg, damper,
                                    scheduled_sky_ns_per_m(energy_db, cfg))
        sky = skyhook_currents(body_velocity_mps, relative_velocity_mps, cfg, damper)
        return np.maximum(sky, preview_currents(energy_db, cfg))  # both within the limits
    return skyhook_currents(body_velocity_mps, relative_velocity_mps, cfg, damper)
