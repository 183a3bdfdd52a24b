"""Speed along a run: piecewise linear in time, so distance is exactly quadratic."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from hil.units import KMH_PER_MPS


@dataclass(frozen=True)
class SpeedProfile:
    """Breakpoints ``(time_s, speed_kmh)``; constant beyond the last one."""

    points: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        if not self.points:
            raise ValueError("speed profile needs at least one point")
        times = [t for t, _ in self.points]
        if times[0] != 0.0:
            raise ValueError(f"speed profile must start at time 0 s, not {times[0]:g} s")
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ValueError("speed profile times must increase strictly")
        for t, v in self.points:
            if not 0.0 < v <= 250.0:
                raise ValueError(f"speed {v:g} km/h at {t:g} s is outside (0, 250] km/h")

    @classmethod
    def constant(cls, speed_kmh: float) -> SpeedProfile:
        return cls(((0.0, float(speed_kmh)),))

    def speed_mps(self, t_s: np.ndarray) -> np.ndarray:
        times = np.array([t for t, _ in self.points])
        speeds = np.array([v for _, v in self.points]) / KMH_PER_MPS
        return np.interp(t_s, times, speeds)

    def accel_mps2(self, t_s: np.ndarray) -> np.ndarray:
        times = np.array([t for t, _ in self.points] + [np.inf])
        speeds = np.array([v for _, v in self.points]) / KMH_PER_MPS
        slopes = np.append(np.diff(speeds) / np.diff(times[:-1]), 0.0)
        idx = np.searchsorted(times, t_s, side="right") - 1
        return slopes[np.clip(idx, 0, len(slopes) - 1)]

    def distance_m(self, t_s: np.ndarray) -> np.ndarray:
        """Distance travelled since t = 0 (exact: the integral of a piecewise-linear speed)."""
        times = np.array([t for t, _ in self.points])
        speeds = np.array([v for _, v in self.points]) / KMH_PER_MPS
        seg = np.diff(times) * (speeds[:-1] + speeds[1:]) / 2
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        t = np.asarray(t_s, dtype=float)
        idx = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1)
        dt = t - times[idx]
        v0 = speeds[idx]
        slope = self.accel_mps2(t)
        return cum[idx] + v0 * dt + 0.5 * slope * dt**2

    def time_at_distance_s(self, distance_m: float, horizon_s: float) -> float | None:
        """First time the distance is reached, if within ``horizon_s`` (else None)."""
        if distance_m < 0:
            return None
        times = [t for t, _ in self.points]
        speeds = [v / KMH_PER_MPS for _, v in self.points]
        travelled = 0.0
        for i, (t0, v0) in enumerate(zip(times, speeds, strict=True)):
            if i + 1 < len(times):
                dt, v1 = times[i + 1] - t0, speeds[i + 1]
                seg = dt * (v0 + v1) / 2
            else:
                dt, v1, seg = float("inf"), v0, float("inf")
            if travelled + seg >= distance_m:
                rest = distance_m - travelled
                slope = (v1 - v0) / dt if dt != float("inf") else 0.0
                # rest = v0·tau + slope·tau²/2: the root in [0, dt], in the form that stays
                # exact as the slope goes to zero.
                tau = 2 * rest / (v0 + math.sqrt(max(v0 * v0 + 2 * slope * rest, 0.0)))
                t = t0 + tau
                return t if t <= horizon_s else None
            travelled += seg
        return None

    def range_kmh(self) -> tuple[float, float]:
        speeds = [v for _, v in self.points]
        return min(speeds), max(speeds)
