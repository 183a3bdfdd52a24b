"""The ECU's control laws: a mode and its inputs in, four coil currents out. Pure functions.

* **Passive**: one fixed current on every corner.
* **Skyhook** (semi-active, on/off-quadrant; a skyhook-groundhook hybrid with
  ``groundhook_share`` > 0): the force a damper to the sky would give,
  ``F = -c_sky·v_body``, where the damper can give it. A damper only pushes against its own
  relative velocity ``v_rel`` (extension positive), so the demand is reachable when
  ``v_body·v_rel > 0``; the current is then the one whose steady-state force at ``v_rel`` is
  ``c_sky·|v_body|`` (the ECU's calibration of its dampers, ``MRDamperParams``, inverted),
  and ``current_min_a`` otherwise. ``v_body`` is the corner's vertical body velocity from
  the IMU (:mod:`sim_ecu.estimator`), ``v_rel`` the derivative of the corner's suspension
  travel (``SuspensionTravel``). The hybrid replaces ``v_body`` by
  ``(1 − s)·v_body − s·v_wheel`` (``v_wheel = v_body − v_rel``): the wheel's motion damped
  too, for road holding.
* **Stop guard** (skyhook and preview): a damper moving toward its bump or rebound stop with
  less than ``stop_guard_m`` of travel left is firmed in proportion, to the maximum current
  at the stop (``stop_guard_currents``); the clearances are the loaded vehicle's.
* **Preview**, one of four laws (``preview_law``). In ``floor`` and ``schedule`` a
  predicted energy (dB) becomes a level from 0 at ``preview_on_db`` to 1 at
  ``preview_full_db``.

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
  - ``event``: skyhook (coefficient ``event_sky_ns_per_m``) with the stop guard, where an
    *event* — a predicted band standing out of the road's own running level
    (:mod:`sim_ecu.events`) — sets a level from 0 to 1 that raises a current floor
    (``event_current_a``), softens the sky coefficient (``event_soften``) and widens the stop
    guard (``event_guard_m``). A rough road reads as nothing new; pitch and roll count as
    much as heave.
  - ``axle``: the event law, plus a wheelbase preview of the rear corners
    (:mod:`sim_ecu.axle`): each rear corner is given the travel and rate its front corner
    had ``L/v − axle_lead_s`` ago — what it will meet a coil lag from now — and from it a
    stop guard (linear, or the energy guard: the force that stops ``axle_mass_kg`` within
    the margin) and a pit hold (``axle_extend_a`` while the front wheel fell into a pit:
    held up, the rear wheel meets the far edge higher). The preview reads the travel
    sensors, not the prediction; it acts in Preview only, so every prediction fault still
    drops it to skyhook.
* **FailSafe**: ``failsafe_current_a`` on every corner; **HardFault**: 0 A.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, fields

import numpy as np

from hil.sim.mr_damper import MRDamperParams
from sim_ecu.modes import DamperMode

N_CORNERS = 4
HEAVE, PITCH, ROLL = 0, 1, 2
BODY_BAND, MID_BAND, WHEEL_HOP_BAND = 0, 1, 2  # 0-3, 3-8 and 8-15 Hz
PREVIEW_LAWS = ("floor", "schedule", "event", "axle")


@dataclass(frozen=True)
class ControlConfig:
    current_min_a: float = 0.0
    current_max_a: float = 2.0
    #: Passive: about the van's own passive dampers at 0.3 m/s (docs/ecu.md).
    passive_current_a: float = 0.25
    failsafe_current_a: float = 1.0
    #: Skyhook: the sky damper's coefficient. This and every default below marked "(sweep)"
    #: is the development-road sweep's choice (scripts/ecu_sweep.py, configs/ecu-sweep.json,
    #: docs/ecu.md); none is read from a test track.
    skyhook_ns_per_m: float = 10000.0
    #: Preview: "event" (the development sweep's), "axle" (event plus the rear corners'
    #: wheelbase preview), "floor" or "schedule"; see the module docstring.
    preview_law: str = "event"
    #: Predicted energy (dB) where the preview's level starts (0) and where it is full (1).
    preview_on_db: float = -10.0
    preview_full_db: float = 10.0
    #: floor: the current at full level (0.5 A: picked before the development roads existed,
    #: on Track A/B runs of seed 2; the floor law is no longer the default).
    preview_current_a: float = 0.5
    #: schedule: c_sky · (1 + body_gain · body level) · (1 − harsh_soften · harsh level).
    preview_body_gain: float = 1.0
    preview_harsh_soften: float = 0.5
    #: Skyhook's hybrid share: 0 is pure skyhook (the body's velocity), 1 pure groundhook
    #: (the wheel's); between, ``c_sky·((1 − s)·v_body − s·v_wheel)``.
    groundhook_share: float = 0.3  # (sweep)
    #: The stop guard: a damper whose travel moving toward a stop leaves less than this
    #: margin (m) is firmed, linearly to ``current_max_a`` at the stop; 0 = off. Applies to
    #: skyhook and preview alike.
    stop_guard_m: float = 0.05  # (sweep)
    #: event: the excess (dB) of a predicted band over its running level where the event
    #: level starts (0) and where it is full (1)...
    event_on_db: float = 3.0  # (sweep)
    event_full_db: float = 15.0  # (sweep)
    #: ... the time constant of that running level (s) ...
    event_baseline_s: float = 4.0
    #: ... how long the level is held after the excess has gone (s): the rear axle meets
    #: what the front one met a wheelbase later ...
    event_hold_s: float = 0.3
    #: ... the current floor at full level (A) ...
    event_current_a: float = 0.0  # (sweep: 0.5 A made the ride worse)
    #: ... skyhook's coefficient between events (N·s/m) ...
    event_sky_ns_per_m: float = 10000.0  # (sweep: the chosen skyhook's)
    #: ... how much of it an event at full level takes away (0 ... 1) ...
    event_soften: float = 0.0
    #: ... and how much further from the stops (m) the stop guard starts at full level.
    event_guard_m: float = 0.04  # (sweep)
    #: axle: the event law, plus a stop guard on each rear corner driven by the travel its
    #: front corner had a wheelbase earlier (``sim_ecu.axle``): its margin (m; 0 = off) ...
    axle_guard_m: float = 0.08  # (sweep)
    #: ... read this far ahead of the rear's own meeting time (s): the coil's lag ...
    axle_lead_s: float = 0.08  # (sweep: fixed from exploratory development runs)
    #: ... over a window this long (s) ending then, the state nearest a stop taken ...
    axle_window_s: float = 0.01
    #: ... or, with a mass (kg) > 0, the force that stops that mass at that rate within
    #: the margin left, ``m·v²/(2·margin)`` (the energy guard) in place of the linear one ...
    axle_mass_kg: float = 1200.0  # (sweep)
    #: ... the share of the rear corners' suspension rate that skyhook is given from the
    #: previewed one (0 = their own, measured; 1 = their front corner's, ``lead`` ahead: the
    #: rate the coil's current will meet when it has built up) ...
    axle_rate_share: float = 0.0
    #: ... whether the rear corners keep their own stop guard where a preview is (1) or
    #: leave it to the previewed one (0) ...
    axle_own_guard: float = 1.0
    #: ... a current (A) on a rear corner while its previewed rate extends faster than
    #: ``axle_extend_mps`` (a wheel dropping into a pit: held up, it meets the far edge
    #: higher) ...
    axle_extend_a: float = 2.0  # (sweep)
    axle_extend_mps: float = 0.8  # (sweep: fixed, as axle_lead_s)
    #: ... and its previewed travel is extended beyond this (m; below static: into a pit) ...
    axle_extend_m: float = 0.01  # (sweep: fixed, as axle_lead_s)
    #: ... a rear corner's current let go (``current_min_a``) while its front corner, read
    #: ``axle_release_lead_s`` ahead, extends faster than ``axle_extend_mps`` from a
    #: compression deeper than this (m; 0 = off): the wheel falling off a bump's top, where
    #: a coil still firm from the compression would pull the body down ...
    axle_release_m: float = 0.0
    axle_release_lead_s: float = 0.035
    #: ... only while the event level is above this (0 ... 1; a negative value: always):
    #: the prediction says an obstacle is coming, not the rough road's usual ...
    axle_gate_level: float = -1.0
    #: ... and each corner's own guard judged on the margin left this much later (s):
    #: ``margin − |v_rel|·guard_lead_s`` (0 = the plain guard).
    guard_lead_s: float = 0.0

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
        for name in ("groundhook_share", "event_soften", "axle_rate_share", "axle_own_guard"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must lie within 0 ... 1")
        for name in ("stop_guard_m", "event_hold_s", "event_sky_ns_per_m", "event_guard_m",
                     "axle_guard_m", "axle_lead_s", "axle_window_s", "guard_lead_s",
                     "axle_mass_kg", "axle_extend_a", "axle_extend_mps", "axle_release_m",
                     "axle_release_lead_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must not be negative")
        if self.event_baseline_s <= 0:
            raise ValueError("event_baseline_s must be positive")
        if self.event_full_db <= self.event_on_db:
            raise ValueError("event_full_db must be above event_on_db")
        if not self.current_min_a <= self.event_current_a <= self.current_max_a:
            raise ValueError("event_current_a must lie within the current limits")


def skyhook_currents(body_velocity_mps: np.ndarray, relative_velocity_mps: np.ndarray,
                     cfg: ControlConfig, damper: MRDamperParams,
                     sky_ns_per_m: float | None = None) -> np.ndarray:
    """(4,) corner body velocities and (4,) suspension velocities (extension positive) ->
    (4,) currents; ``sky_ns_per_m`` overrides the configured coefficient."""
    c_sky = cfg.skyhook_ns_per_m if sky_ns_per_m is None else sky_ns_per_m
    share = cfg.groundhook_share
    lo, hi = cfg.current_min_a, cfg.current_max_a
    out = []
    # Per corner in plain floats (numpy's per-call overhead on four values was most of the
    # cost); the same operations as the array form, so the same currents to the bit.
    for vb, vr in zip(np.asarray(body_velocity_mps, dtype=float).tolist(),
                      np.asarray(relative_velocity_mps, dtype=float).tolist(), strict=True):
        if share:  # the wheel's velocity is the body's less the suspension's
            vb = (1.0 - share) * vb - share * (vb - vr)
        i = damper.current_for_force_a_scalar(vr, -c_sky * vb)
        out.append(lo if i < lo else hi if i > hi else i)
    return np.array(out)


@dataclass(frozen=True)
class StopClearance:
    """The loaded vehicle's travel to its stops from the static ride height, per corner (m,
    positive): compression to the bump stop, extension to the rebound stop."""

    bump_m: tuple[float, float, float, float]
    rebound_m: tuple[float, float, float, float]


def stop_guard_currents(travel_m: np.ndarray, relative_velocity_mps: np.ndarray,
                        clearance: StopClearance, cfg: ControlConfig,
                        guard_m: float | None = None, lead_s: float = 0.0) -> np.ndarray:
    """(4,) travel from static (extension positive) and its rate -> (4,) the currents the
    stop guard asks for: a damper moving toward a stop with less than ``guard_m`` (default
    ``stop_guard_m``) left is firmed in proportion, to ``current_max_a`` at the stop. With
    ``lead_s`` the margin is the one left ``lead_s`` later at today's rate."""
    guard_m = cfg.stop_guard_m if guard_m is None else guard_m
    lo, span = cfg.current_min_a, cfg.current_max_a - cfg.current_min_a
    if guard_m <= 0:
        return np.full(N_CORNERS, lo)
    out = []
    # Per corner in plain floats, the array form's operations in its order (NaN included).
    for x, v, bump, rebound in zip(
            np.asarray(travel_m, dtype=float).tolist(),
            np.asarray(relative_velocity_mps, dtype=float).tolist(), clearance.bump_m,
            clearance.rebound_m, strict=True):
        if not math.isfinite(x):  # as np.nan_to_num: NaN 0, infinities the largest floats
            x = 0.0 if x != x else math.copysign(sys.float_info.max, x)
        margin = bump + x if v < 0 else rebound - x
        if lead_s:
            margin = margin - abs(v) * lead_s
        level = 1.0 - margin / guard_m
        level = 0.0 if level < 0.0 else 1.0 if level > 1.0 else level  # NaN stays NaN
        out.append(lo + level * float(v != 0) * span)
    return np.array(out)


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
                 energy_db: np.ndarray | None, *, event_level: float | None = None,
                 travel_m: np.ndarray | None = None,
                 clearance: StopClearance | None = None,
                 rear_view: tuple[np.ndarray, np.ndarray] | None = None,
                 release_view: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The four coil currents of one control cycle. ``event_level`` is the event law's
    level (:class:`sim_ecu.events.EventLevel`); the stop guard needs ``travel_m`` and the
    vehicle's ``clearance``; the axle law ``rear_view``, the front corners' travel and rate
    a wheelbase earlier (:meth:`sim_ecu.axle.AxlePreview.rear_view`)."""
    if mode is DamperMode.HARD_FAULT:
        return np.zeros(N_CORNERS)
    if mode is DamperMode.FAILSAFE:
        return np.full(N_CORNERS, cfg.failsafe_current_a)
    if mode is DamperMode.PASSIVE:
        return np.full(N_CORNERS, cfg.passive_current_a)
    v_body, v_rel = body_velocity_mps, relative_velocity_mps
    axle = (mode is DamperMode.PREVIEW and energy_db is not None
            and cfg.preview_law == "axle" and rear_view is not None
            and (event_level or 0.0) > cfg.axle_gate_level)
    v_law = v_rel
    if axle and cfg.axle_rate_share:
        assert rear_view is not None
        v_law = np.array(v_rel, dtype=float)
        v_law[2:] += cfg.axle_rate_share * (np.nan_to_num(rear_view[1]) - v_law[2:])
    if mode is DamperMode.PREVIEW and energy_db is not None:
        if cfg.preview_law == "schedule":
            out = skyhook_currents(v_body, v_rel, cfg, damper,
                                   scheduled_sky_ns_per_m(energy_db, cfg))
        elif cfg.preview_law in ("event", "axle"):
            level = 0.0 if event_level is None else event_level
            sky = skyhook_currents(v_body, v_law, cfg, damper, cfg.event_sky_ns_per_m
                                   * (1.0 - cfg.event_soften * level))
            out = np.maximum(sky, cfg.current_min_a
                             + level * (cfg.event_current_a - cfg.current_min_a))
        else:
            sky = skyhook_currents(v_body, v_rel, cfg, damper)
            out = np.maximum(sky, preview_currents(energy_db, cfg))  # both within the limits
    else:
        out = skyhook_currents(v_body, v_rel, cfg, damper)
    guard_m = cfg.stop_guard_m
    preview = mode is DamperMode.PREVIEW and energy_db is not None
    if preview and cfg.preview_law in ("event", "axle") and event_level:
        guard_m += event_level * cfg.event_guard_m
    lead_s = cfg.guard_lead_s if preview and cfg.preview_law == "axle" else 0.0
    if travel_m is not None and clearance is not None and guard_m > 0:
        own = stop_guard_currents(travel_m, v_rel, clearance, cfg, guard_m, lead_s)
        if axle and not cfg.axle_own_guard:
            own[2:] = cfg.current_min_a
        out = np.maximum(out, own)
    if axle and clearance is not None and cfg.axle_guard_m > 0:
        assert rear_view is not None
        out = np.maximum(out, axle_guard_currents(rear_view, clearance, cfg, damper))
    if axle and cfg.axle_extend_a > 0:
        assert rear_view is not None
        dropping = ((np.nan_to_num(rear_view[1]) > cfg.axle_extend_mps)
                    & (np.nan_to_num(rear_view[0]) > cfg.axle_extend_m))
        out[2:] = np.where(dropping, np.maximum(out[2:], cfg.axle_extend_a), out[2:])
    if axle and cfg.axle_release_m > 0 and release_view is not None:
        falling = ((np.nan_to_num(release_view[1]) > cfg.axle_extend_mps)
                   & (np.nan_to_num(release_view[0]) < -cfg.axle_release_m))
        out[2:] = np.where(falling, cfg.current_min_a, out[2:])
    return out


def axle_guard_currents(rear_view: tuple[np.ndarray, np.ndarray], clearance: StopClearance,
                        cfg: ControlConfig, damper: MRDamperParams) -> np.ndarray:
    """(4,) the currents the rear corners' guard asks for from what their front corners
    met a wheelbase earlier (the front corners: ``current_min_a``)."""
    travel = np.zeros(N_CORNERS)
    rate = np.zeros(N_CORNERS)
    travel[2:], rate[2:] = rear_view
    travel = np.nan_to_num(travel)
    if cfg.axle_mass_kg > 0:
        margin = np.where(rate < 0, np.asarray(clearance.bump_m) + travel,
                          np.asarray(clearance.rebound_m) - travel)
        near = margin < cfg.axle_guard_m
        force = cfg.axle_mass_kg * rate**2 / (2.0 * np.maximum(margin, 0.005))
        out = damper.current_for_force_a(rate, -np.sign(rate) * force * near)
        out = np.clip(out, cfg.current_min_a, cfg.current_max_a)
    else:
        out = stop_guard_currents(travel, rate, clearance, cfg, cfg.axle_guard_m)
    out[:2] = cfg.current_min_a
    return out
