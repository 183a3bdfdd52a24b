"""Magnetorheological (MR) damper model: coil current to damper force, four corners.

The model (see ``docs/damper.md``) is a current-dependent Bingham plastic with the sign
function smoothed by ``tanh`` (the shape of the hyperbolic-tangent MR models of Kwok et al.
and Guo et al., without their hysteresis term), driven by an effective current that lags the
commanded one::

    i_eff' = (i_cmd(t - delay) - i_eff) / lag            first-order field lag, pure delay
    c(i)   = c0 + c1 · i                                  viscous part, grows with current
    Fy(i)  = Fy0 + Fy_max · (1 - exp(-i / i_sat))         yield force, saturating
    F      = -(c(i) · v + Fy(i) · tanh(v / v0))           force on the body

Sign convention, the plant's (:mod:`hil.sim.vehicle`): ``v`` is the suspension velocity,
extension positive (``RideModel.suspension_velocity_mps``), and ``F`` is the per-corner
force *extension positive on the body*: a positive force pushes the body up and the wheel
down, which is what ``RideModel.substep(..., external_force_n=F)`` applies (its generalised
force is ``deflection.T @ F``, the same as ``passive_damper_force_n``). A damper opposes
the relative velocity, so ``F · v <= 0`` always: it only dissipates.

The lag is integrated exactly for a command held between calls (``exp(-dt/lag)``), and a
transport delay, if set, is honoured exactly by splitting a step where a delayed command
takes effect. Pure numpy, no I/O.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from hil.errors import InputFileError

N_CORNERS = 4
#: The DBC's DamperCmd current signals span 0…8.188 A in 0.002 A steps.
DBC_CURRENT_MAX_A = 8.188


@dataclass(frozen=True)
class MRDamperParams:
    """One damper type, used on all four corners. Defaults: sized for the ``lcf_van``.

    At 0 A the damper is softer than the van's passive dampers (7000 / 9500 N·s/m front /
    rear, i.e. 3.5 / 4.75 kN at 0.5 m/s); at the 2 A maximum it is clearly firmer (about
    8.2 kN at 0.5 m/s). See ``docs/damper.md`` for where each value comes from.
    """

    current_min_a: float = 0.0
    current_max_a: float = 2.0
    #: First-order time constant of the coil current / magnetic field (63.2 % point).
    lag_s: float = 0.025
    #: Pure transport delay before a command starts to act (driver, bus); 0 = none.
    delay_s: float = 0.0
    #: Viscous coefficient with no field, and its growth per ampere.
    viscous_ns_per_m: float = 2000.0
    viscous_growth_ns_per_m_per_a: float = 1500.0
    #: Yield force: residual at 0 A plus a field part saturating with current.
    yield_zero_n: float = 200.0
    yield_max_n: float = 6000.0
    yield_saturation_a: float = 0.8
    #: Velocity scale of the tanh transition through zero velocity.
    smoothing_velocity_mps: float = 0.02

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InputFileError(f"damper: {f.name} = {value!r} is not a number")
            if not math.isfinite(value):
                raise InputFileError(f"damper: {f.name} = {value!r} must be finite")
            if value < 0:
                raise InputFileError(f"damper: {f.name} = {value!r} must not be negative")
        for key in ("viscous_ns_per_m", "yield_saturation_a", "smoothing_velocity_mps"):
            if getattr(self, key) == 0:
                raise InputFileError(f"damper: {key} = 0 must be positive")
        if self.current_max_a <= self.current_min_a:
            raise InputFileError(
                f"damper: current_max_a = {self.current_max_a!r} must exceed "
                f"current_min_a = {self.current_min_a!r}"
            )
        if self.current_max_a > DBC_CURRENT_MAX_A:
            raise InputFileError(
                f"damper: current_max_a = {self.current_max_a!r} exceeds the DBC range "
                f"(0…{DBC_CURRENT_MAX_A} A)"
            )

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any]) -> MRDamperParams:
        """From a dict or a parsed TOML table; missing keys take the defaults.

        Raises :class:`~hil.errors.InputFileError` (one line, naming the key) for unknown
        keys, non-numbers, and values out of range.
        """
        if not isinstance(table, Mapping):
            raise InputFileError(f"damper: expected a table, got {type(table).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(table) - known)
        if unknown:
            raise InputFileError(f"damper: unknown keys {', '.join(map(str, unknown))}")
        return cls(**{k: table[k] for k in table})

    # ---- static characteristic (no lag) -------------------------------------------------

    def viscous_at_ns_per_m(self, current_a: np.ndarray | float) -> np.ndarray:
        return self.viscous_ns_per_m + self.viscous_growth_ns_per_m_per_a * np.asarray(
            current_a, dtype=float
        )

    def yield_force_at_n(self, current_a: np.ndarray | float) -> np.ndarray:
        i = np.asarray(current_a, dtype=float)
        return self.yield_zero_n + self.yield_max_n * -np.expm1(-i / self.yield_saturation_a)

    def force_at_n(
        self, velocity_mps: np.ndarray | float, current_a: np.ndarray | float
    ) -> np.ndarray:
        """Damper force (extension positive on the body) at a suspension velocity (extension
        positive) and an effective coil current; broadcasts. The current is clamped to the
        limits first."""
        v = np.asarray(velocity_mps, dtype=float)
        i = np.clip(np.asarray(current_a, dtype=float), self.current_min_a, self.current_max_a)
        return -(
            self.viscous_at_ns_per_m(i) * v
            + self.yield_force_at_n(i) * np.tanh(v / self.smoothing_velocity_mps)
        )

    def force_range_n(self, velocity_mps: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """``(softest, firmest)``: the forces at the minimum and at the maximum current.

        Both have the sign of ``-velocity``; ``|softest| <= |firmest|``. Any force between
        them is reachable at that velocity (the force is monotonic in current); a force of
        the other sign is not (the damper is passive).
        """
        return (
            self.force_at_n(velocity_mps, self.current_min_a),
            self.force_at_n(velocity_mps, self.current_max_a),
        )

    def current_for_force_a(
        self, velocity_mps: np.ndarray | float, force_n: np.ndarray | float,
        tolerance_a: float = 1e-9,
    ) -> np.ndarray:
        """The steady-state current giving the force closest to ``force_n`` at a velocity;
        broadcasts.

        Saturates: a demand softer than the softest force, or of the sign no passive damper
        can give, yields ``current_min_a``; one firmer than the firmest ``current_max_a``; a
        velocity or force that is no number, ``current_max_a``. Solved per element in plain
        Python (a control cycle's four corners cost a few µs, where numpy's per-call
        overhead made a bisection cost half a millisecond).
        """
        v, f = np.broadcast_arrays(np.asarray(velocity_mps, dtype=float),
                                   np.asarray(force_n, dtype=float))
        out = np.empty(v.shape)
        flat = out.reshape(-1)
        for k, (vk, fk) in enumerate(zip(v.ravel().tolist(), f.ravel().tolist(), strict=True)):
            flat[k] = self._current_for(vk, fk, tolerance_a)
        return out

    def current_for_force_many_a(self, velocity_mps: np.ndarray, force_n: np.ndarray,
                                 iterations: int = 12) -> np.ndarray:
        """:meth:`current_for_force_a` for large arrays at once (a planner's thousands of
        corners): the same monotone Newton iteration from the softest current, a fixed
        number of vectorised steps instead of a per-element loop."""
        lo, hi = self.current_min_a, self.current_max_a
        v, f = np.broadcast_arrays(np.asarray(velocity_mps, float), np.asarray(force_n, float))
        speed, want = np.abs(v), np.abs(f)
        shape = np.tanh(speed / self.smoothing_velocity_mps)
        c0, g = self.viscous_ns_per_m, self.viscous_growth_ns_per_m_per_a
        y0, y_max, i_sat = self.yield_zero_n, self.yield_max_n, self.yield_saturation_a

        def excess(i: np.ndarray | float) -> np.ndarray:
            return ((c0 + g * i) * speed
                    + (y0 - y_max * np.expm1(-np.asarray(i) / i_sat)) * shape - want)

        i = np.full(v.shape, lo)
        with np.errstate(divide="ignore", invalid="ignore"):
            for _ in range(iterations):
                slope = g * speed + y_max / i_sat * np.exp(-i / i_sat) * shape
                i = np.minimum(i - excess(i) / slope, hi)
        i = np.where(np.isfinite(i), i, hi)
        reach = (v != 0) & (f != 0) & ((f > 0) != (v > 0)) & (excess(lo) < 0)
        out = np.where(reach, np.where(excess(hi) <= 0, hi, i), lo)
        return np.where(np.isfinite(v) & np.isfinite(f), out, hi)

    def current_for_force_a_scalar(self, velocity_mps: float, force_n: float,
                                   tolerance_a: float = 1e-9) -> float:
        """:meth:`current_for_force_a` for one velocity and force, as Python floats (a
        controller's per-corner loop, without numpy's per-call overhead)."""
        return self._current_for(float(velocity_mps), float(force_n), tolerance_a)

    def _current_for(self, velocity_mps: float, force_n: float, tolerance_a: float) -> float:
        """Newton's method on the force magnitude ``m(i) - want``, from the softest current.

        ``m(i) = (c0 + g·i)·|v| + (y0 + Y·(1 - exp(-i/is)))·tanh(|v|/vs)`` rises and is
        concave in ``i``, so every Newton step from a current below the root lands at or
        below it: the iterates rise monotonically onto the root, never overshoot the
        current range, and converge quadratically (5-6 steps to 1e-9 A).
        """
        lo, hi = self.current_min_a, self.current_max_a
        if not (math.isfinite(velocity_mps) and math.isfinite(force_n)):
            return hi
        if velocity_mps == 0.0 or force_n == 0.0 or (force_n > 0.0) == (velocity_mps > 0.0):
            return lo  # no demand, or one of the sign a passive damper cannot give
        want, speed = abs(force_n), abs(velocity_mps)
        shape = math.tanh(speed / self.smoothing_velocity_mps)
        c0, g = self.viscous_ns_per_m, self.viscous_growth_ns_per_m_per_a
        y0, y_max, i_sat = self.yield_zero_n, self.yield_max_n, self.yield_saturation_a

        def excess_n(i: float) -> float:
            return (c0 + g * i) * speed + (y0 - y_max * math.expm1(-i / i_sat)) * shape - want

        if excess_n(lo) >= 0.0:
            return lo
        if excess_n(hi) <= 0.0:
            return hi
        i = lo
        for _ in range(60):
            slope = g * speed + y_max / i_sat * math.exp(-i / i_sat) * shape
            step = -excess_n(i) / slope
            i = min(i + step, hi)
            if step < tolerance_a:
                break
        return i


class MRDamper:
    """Four MR dampers with their coil lag: ``command`` then ``step`` then ``force_n``.

    ``command`` sets the per-corner current set-point (clamped to the limits; each clamped
    corner value is counted in :attr:`clamp_count`). ``step(dt_s)`` advances the field
    lag exactly over ``dt_s`` for a set-point held over the step. ``force_n`` uses the
    current effective current.
    """

    def __init__(self, params: MRDamperParams | None = None) -> None:
        self.params = params if params is not None else MRDamperParams()
        p = self.params
        self.time_s = 0.0
        self._target = np.full(N_CORNERS, float(p.current_min_a))
        self._effective = self._target.copy()
        self._commanded = self._target.copy()
        #: Commands waiting for the transport delay: (time they take effect, currents).
        self._pending: deque[tuple[float, np.ndarray]] = deque()
        #: Per corner: how many commanded values were outside the limits and clamped.
        self.clamp_count = np.zeros(N_CORNERS, dtype=np.int64)

    @property
    def commanded_current_a(self) -> np.ndarray:
        """The last set-point, after clamping (not yet delayed or lagged)."""
        return self._commanded.copy()

    @property
    def effective_current_a(self) -> np.ndarray:
        """The current the field corresponds to now (lagged and delayed)."""
        return self._effective.copy()

    def command(self, current_a: np.ndarray | float) -> np.ndarray:
        """Set the current set-point, one value for all corners or one per corner (4,).

        Returns the clamped set-point. Raises ``ValueError`` for a non-finite value or a
        wrong shape: those are bugs in the caller, not values to clamp.
        """
        p = self.params
        i = np.broadcast_to(np.asarray(current_a, dtype=float), (N_CORNERS,)).copy()
        if not np.all(np.isfinite(i)):
            raise ValueError(f"damper current set-point must be finite, got {i}")
        clamped = np.clip(i, p.current_min_a, p.current_max_a)
        self.clamp_count += clamped != i
        self._commanded = clamped
        if p.delay_s > 0:
            self._pending.append((self.time_s + p.delay_s, clamped.copy()))
        else:
            self._target = clamped.copy()
        return clamped.copy()

    def step(self, dt_s: float) -> np.ndarray:
        """Advance ``dt_s``; return the effective current at the end of the step."""
        if not dt_s >= 0:
            raise ValueError(f"dt_s must not be negative, got {dt_s}")
        end = self.time_s + dt_s
        # Delayed commands that fall due within the step switch the target part-way.
        while self._pending and self._pending[0][0] <= end:
            at, currents = self._pending.popleft()
            self._relax(at - self.time_s)
            self.time_s = max(self.time_s, at)
            self._target = currents
        self._relax(end - self.time_s)
        self.time_s = end
        return self._effective.copy()

    def _relax(self, dt_s: float) -> None:
        if dt_s <= 0:
            return
        lag = self.params.lag_s
        if lag == 0:
            self._effective = self._target.copy()
            return
        decay = math.exp(-dt_s / lag)
        self._effective = self._target + (self._effective - self._target) * decay

    def force_n(self, velocity_mps: np.ndarray) -> np.ndarray:
        """Per-corner force, extension positive on the body, at the suspension velocities
        (extension positive, (..., 4)); pass it to ``RideModel.substep`` as
        ``external_force_n``."""
        return self.params.force_at_n(velocity_mps, self._effective)

    def force_range_n(self, velocity_mps: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """``(softest, firmest)`` steady-state forces at the velocity; see
        :meth:`MRDamperParams.force_range_n`."""
        return self.params.force_range_n(velocity_mps)
