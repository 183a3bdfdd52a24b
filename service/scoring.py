"""Online scoring: every prediction checked against what then happened.

Half a second after a prediction its horizon has passed, and the stream itself says how much
vibration energy it held: the band power of the daemon's own causal CWT over those samples,
averaged and put in the model's output space, ``log(1 + E)`` — the quantity the persistence
baseline uses offline (hil.model.evaluate.causal_band_energy), shifted to the future. A
column of the causal CWT is centred ``lookahead`` (40 ms) before its newest sample, so the
prediction made at sample k is scored on the columns k + d + 1 ... k + d + H (H = 0.5 s):
it matures when sample k + d + H has arrived.

This is the stream's own truth, from the IMU, not the simulator's body truth the model was
trained and evaluated on (docs/model.md): its absolute R is not the offline table's, but a
fall in it is the drift a bench engineer needs to see. A window restart (an IMU gap) drops
the predictions still waiting, since the samples between were never seen.

The cycle thread only feeds it, after the frames are sent (:meth:`push_band_power`,
:meth:`add_prediction`, :meth:`mature`); the scores are computed on request by the reader
(:meth:`score`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.canbus.bus_facts import BANDS
from hil.drive import MODES
from hil.model.features import FeatureConfig

HORIZON_S = 0.5
CHANNELS = tuple(f"{m}_{b}" for m in MODES for b in BANDS)


@dataclass(frozen=True)
class ScoreConfig:
    window_s: float = 60.0  # the running scores cover this much of the past
    drift_min_r: float = 0.3  # mean R over the channels below this: a drift warning
    min_pairs: int = 200  # fewer scored predictions in the window: no verdict yet


class OnlineScorer:
    def __init__(self, features: FeatureConfig, cycle_s: float,
                 config: ScoreConfig | None = None) -> None:
        self.config = config or ScoreConfig()
        fs = features.sample_rate_hz
        self.horizon = round(HORIZON_S * fs)
        self.delay = round(features.lookahead_s * fs)
        self._cap = 4 * (self.horizon + self.delay) + 64
        self._csum = np.zeros((self._cap, 12))  # cumulative band power, by sample % cap
        self._newest = -1  # absolute index of the newest sample in _csum
        self._first = 0  # the oldest index whose cumulative sum is known (after a reset)
        self._maxlen = max(16, round(self.config.window_s / cycle_s))
        #: Per predictor ("active", "shadow"): predictions waiting, and the scored pairs.
        self._pending: dict[str, deque[tuple[int, float, np.ndarray]]] = {}
        self._pairs: dict[str, deque[tuple[float, np.ndarray, np.ndarray]]] = {}
        self.scored: dict[str, int] = {}
        self.dropped: dict[str, int] = {}

    @property
    def pairs(self) -> deque[tuple[float, np.ndarray, np.ndarray]]:
        """The active model's scored pairs (time, prediction, realised)."""
        return self._pairs.setdefault("active", deque(maxlen=self._maxlen))

    def forget(self, label: str) -> None:
        """Drop a predictor's history (a new shadow model starts from nothing)."""
        for table in (self._pending, self._pairs, self.scored, self.dropped):
            table.pop(label, None)

    def reset(self) -> None:
        for label, pending in self._pending.items():
            self.dropped[label] = self.dropped.get(label, 0) + len(pending)
            pending.clear()
        self._newest = -1

    def push_band_power(self, newest_index: int, band_power: np.ndarray) -> None:
        """The newest samples' band power ((n, 3, 4), oldest first); the newest one has
        absolute index ``newest_index``."""
        n = len(band_power)
        flat = band_power.reshape(n, 12)
        first = newest_index - n + 1
        if self._newest < 0 or first != self._newest + 1:  # a start or a gap: begin again
            self.reset()
            self._first = first
            base = np.zeros(12)
        else:
            base = self._csum[self._newest % self._cap]
        sums = base + np.cumsum(flat, axis=0)
        self._csum[np.arange(first, newest_index + 1) % self._cap] = sums
        self._newest = newest_index

    def add_prediction(self, sample_index: int, t_s: float, y_model: np.ndarray,
                       label: str = "active") -> None:
        self._pending.setdefault(label, deque()).append(
            (sample_index, t_s, np.array(y_model, dtype=np.float64)))

    def waiting(self, label: str = "active") -> int:
        """Predictions whose horizon has not yet arrived."""
        return len(self._pending.get(label, ()))

    def mature(self) -> None:
        for label, pending in self._pending.items():
            pairs = self._pairs.setdefault(label, deque(maxlen=self._maxlen))
            while pending:
                k, t_s, y = pending[0]
                lo, hi = k + self.delay, k + self.delay + self.horizon
                if hi > self._newest:
                    break
                pending.popleft()
                if lo < self._first or self._newest - lo >= self._cap:
                    self.dropped[label] = self.dropped.get(label, 0) + 1
                    continue
                mean = (self._csum[hi % self._cap] - self._csum[lo % self._cap]) / self.horizon
                pairs.append((t_s, y, np.log1p(np.maximum(mean, 0.0))))
                self.scored[label] = self.scored.get(label, 0) + 1

    def score(self, now_s: float, label: str = "active") -> dict[str, Any]:
        """Per channel over the window: mean absolute error and Pearson R (model space), the
        count, and the drift verdict."""
        pairs = [p for p in list(self._pairs.get(label, ()))
                 if now_s - p[0] <= self.config.window_s]
        n = len(pairs)
        out: dict[str, Any] = {"window_s": self.config.window_s, "pairs": n,
                               "scored_total": self.scored.get(label, 0),
                               "dropped_total": self.dropped.get(label, 0),
                               "drift_min_r": self.config.drift_min_r}
        if n < 2:
            return {**out, "mae": None, "pearson_r": None, "mean_r": None, "drift": None}
        y = np.array([p[1] for p in pairs])
        r = np.array([p[2] for p in pairs])
        mae = np.mean(np.abs(y - r), axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            yc, rc = y - y.mean(0), r - r.mean(0)
            corr = (yc * rc).sum(0) / np.sqrt((yc ** 2).sum(0) * (rc ** 2).sum(0))
        finite = corr[np.isfinite(corr)]
        mean_r = float(finite.mean()) if finite.size else math.nan
        drift = (None if n < self.config.min_pairs or not finite.size
                 else bool(mean_r < self.config.drift_min_r))
        return {**out, "mae": dict(zip(CHANNELS, mae.tolist(), strict=True)),
                "pearson_r": dict(zip(CHANNELS, corr.tolist(), strict=True)),
                "mean_r": mean_r, "drift": drift}
