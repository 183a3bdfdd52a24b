"""The event law's level: how far a predicted band stands above the road's running level.

A prediction in absolute dB cannot tell a uniformly rough road from an obstacle coming: on
a class D road the predicted heave energy never falls quiet. What a preview can add is the
*change*: each (mode, band) energy is compared with its own running level (an exponential
mean in dB over ``event_baseline_s``), so pitch and roll, 20-40 dB below heave, count as
much as heave does, and a rough road reads as nothing new. The largest excess over all
modes and bands maps linearly from ``event_on_db`` (0) to ``event_full_db`` (1); the level
is held for ``event_hold_s`` after the excess has gone (the rear axle meets what the front
one met a wheelbase later). Time comes in; no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from sim_ecu.control import ControlConfig


class EventLevel:
    def __init__(self, cfg: ControlConfig) -> None:
        self.cfg = cfg
        self.baseline_db: np.ndarray | None = None
        self._last_s: float | None = None
        self._held = 0.0
        self._held_s = -math.inf

    def update(self, now_s: float, energy_db: np.ndarray) -> float:
        """One valid prediction ((3, 4) dB) at ``now_s`` -> the level (0 ... 1)."""
        cfg = self.cfg
        e = np.asarray(energy_db, dtype=float)
        if self.baseline_db is None or self._last_s is None:
            self.baseline_db = e.copy()
        else:
            dt = max(now_s - self._last_s, 0.0)
            alpha = 1.0 - math.exp(-dt / cfg.event_baseline_s)
            self.baseline_db += alpha * (e - self.baseline_db)
        self._last_s = now_s
        excess = float(np.max(e - self.baseline_db))
        level = min(max((excess - cfg.event_on_db) / (cfg.event_full_db - cfg.event_on_db),
                        0.0), 1.0)
        if level >= self._held or now_s - self._held_s > cfg.event_hold_s:
            self._held, self._held_s = level, now_s
        return max(level, self._held)
