"""Wheelbase preview: the rear axle meets, ``L/v`` later, the road the front axle met.

The ECU knows its wheelbase ``L`` (the vehicle's corner positions), the speed ``v`` (the
wheel-speed frames) and each corner's suspension travel (SuspensionTravel, every 5 ms). What
the front corners met — how close to a stop they came and how fast — is therefore a preview
of the rear corners' next ``L/v`` (0.72 s at 25 km/h, 0.36 s at 50 km/h), timed to the
travel sensors' 5 ms, on the same side of the vehicle. On the development roads the rear
corners' stop contacts carry most of the Wk-weighted energy (docs/ecu.md), and a stop guard
acting on the rear's own travel is a coil lag late; one acting on the front's travel a
wheelbase earlier is not.

:class:`AxlePreview` keeps the front corners' recent travel and its rate; ``rear_view(now)``
gives, for each rear corner, the state its front corner had at ``now − L/v + lead``: what
the rear corner will meet ``lead`` seconds from now. Time and inputs come in; no I/O.
"""

from __future__ import annotations

from collections import deque

import numpy as np

FRONT = (0, 1)  # FL, FR
REAR = (2, 3)  # RL, RR: each behind the front corner of its side
#: Below this speed the delay L/v is longer than the history and nothing is previewed.
MIN_SPEED_MPS = 1.0


class AxlePreview:
    def __init__(self, wheelbase_m: float, history_s: float = 4.0) -> None:
        if not wheelbase_m > 0:
            raise ValueError("wheelbase_m must be positive")
        self.wheelbase_m = wheelbase_m
        self.history_s = history_s
        self._t: deque[float] = deque()
        self._travel: deque[np.ndarray] = deque()
        self._rate: deque[np.ndarray] = deque()
        self.speed_mps: float | None = None

    def push(self, now_s: float, travel_m: np.ndarray, rate_mps: np.ndarray,
             speed_mps: float | None) -> None:
        """One cycle's front travel (4,) and its rate (4,) (extension positive), and the
        vehicle's speed (None: not known this cycle, the last one is kept)."""
        if speed_mps is not None and np.isfinite(speed_mps):
            self.speed_mps = float(speed_mps)
        if self._t and now_s <= self._t[-1]:
            return
        self._t.append(now_s)
        self._travel.append(np.asarray(travel_m, dtype=float)[list(FRONT)].copy())
        self._rate.append(np.asarray(rate_mps, dtype=float)[list(FRONT)].copy())
        while self._t and now_s - self._t[0] > self.history_s:
            self._t.popleft()
            self._travel.popleft()
            self._rate.popleft()

    def delay_s(self) -> float | None:
        """``L/v``: how long after the front corner the rear one meets the same road."""
        v = self.speed_mps
        if v is None or not v >= MIN_SPEED_MPS:
            return None
        return self.wheelbase_m / v

    def rear_view(self, now_s: float, lead_s: float, window_s: float = 0.0
                  ) -> tuple[np.ndarray, np.ndarray] | None:
        """The front corners' travel (2,) and rate (2,) at ``now − L/v + lead`` — what the
        rear corners meet ``lead`` from now — or None where unknown (no speed, no history
        that old). With ``window_s`` > 0 the state nearest its stop in the window ending
        then (the travel frames are 5 ms apart; a window keeps a short peak)."""
        delay = self.delay_s()
        if delay is None or not self._t:
            return None
        t_query = now_s - delay + lead_s
        if t_query < self._t[0] or t_query > self._t[-1] + 1e-9:
            return None
        times = np.fromiter(self._t, float, len(self._t))
        hi = int(np.searchsorted(times, t_query + 1e-9, side="right")) - 1
        lo = int(np.searchsorted(times, t_query - window_s, side="left"))
        lo = min(max(lo, 0), hi)
        travel = np.array([self._travel[k] for k in range(lo, hi + 1)])
        rate = np.array([self._rate[k] for k in range(lo, hi + 1)])
        # per corner, the sample closest to either stop (largest |travel|)
        pick = np.argmax(np.abs(np.nan_to_num(travel)), axis=0)
        cols = np.arange(travel.shape[1])
        return travel[pick, cols], rate[pick, cols]
