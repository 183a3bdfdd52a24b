"""Duration histograms: fixed log-spaced bins from 1 µs to 10 s, so a long run costs no
memory and any percentile can be read at any time (to within a bin, 2.3 % wide); the
exact minimum, maximum and mean are kept beside them. The daemon's stage latencies and the
replay's send-time errors use it."""

from __future__ import annotations

import math

import numpy as np

BINS_PER_DECADE = 100
LOW_S, HIGH_S = 1e-6, 10.0


class LatencyHistogram:
    def __init__(self) -> None:
        n = round(math.log10(HIGH_S / LOW_S) * BINS_PER_DECADE)
        self.edges_s = LOW_S * 10 ** (np.arange(n + 1) / BINS_PER_DECADE)
        self.counts = np.zeros(n + 2, dtype=np.int64)  # + underflow and overflow bins
        self.count = 0
        self.total_s = 0.0
        self.min_s = math.inf
        self.max_s = 0.0

    def record(self, seconds: float) -> None:
        seconds = max(seconds, 0.0)
        self.counts[int(np.searchsorted(self.edges_s, seconds, side="right"))] += 1
        self.count += 1
        self.total_s += seconds
        self.min_s = min(self.min_s, seconds)
        self.max_s = max(self.max_s, seconds)

    @property
    def mean_s(self) -> float:
        return self.total_s / self.count if self.count else math.nan

    def percentile(self, q: float) -> float:
        """The q-th percentile (0..100): the geometric middle of the bin it falls in,
        clamped to the exact extremes."""
        if not self.count:
            return math.nan
        rank = max(1, math.ceil(q / 100 * self.count))
        b = int(np.searchsorted(np.cumsum(self.counts), rank))
        if b == 0:
            value = LOW_S
        elif b > len(self.edges_s) - 1:
            value = self.max_s
        else:
            value = math.sqrt(self.edges_s[b - 1] * self.edges_s[b])
        return min(max(value, self.min_s), self.max_s)

    def summary(self) -> dict[str, float]:
        return {"count": self.count, "min_s": self.min_s if self.count else math.nan,
                "p50_s": self.percentile(50), "p90_s": self.percentile(90),
                "p99_s": self.percentile(99), "p999_s": self.percentile(99.9),
                "max_s": self.max_s if self.count else math.nan, "mean_s": self.mean_s}

    def reset(self) -> None:
        """Empty, in place (no allocation)."""
        self.counts.fill(0)
        self.count = 0
        self.total_s = 0.0
        self.min_s = math.inf
        self.max_s = 0.0

    def add(self, other: LatencyHistogram) -> None:
        """Fold ``other``'s counts into this one (same bins)."""
        self.counts += other.counts
        self.count += other.count
        self.total_s += other.total_s
        self.min_s = min(self.min_s, other.min_s)
        self.max_s = max(self.max_s, other.max_s)

    def snapshot(self) -> LatencyHistogram:
        """A copy for a reader in another thread (the API beside the cycle): its count is
        its own bins' sum, so a record landing mid-copy cannot make the two disagree."""
        snap = LatencyHistogram.__new__(LatencyHistogram)
        snap.edges_s = self.edges_s
        snap.counts = self.counts.copy()
        snap.count = int(snap.counts.sum())
        snap.total_s, snap.min_s, snap.max_s = self.total_s, self.min_s, self.max_s
        return snap

    def nonzero_bins(self) -> list[tuple[float, float, int]]:
        """(low edge s, high edge s, count) of each bin with counts; the underflow bin
        spans 0..1 µs and the overflow bin 10 s..max."""
        edges = np.concatenate([[0.0], self.edges_s, [max(self.max_s, HIGH_S)]])
        return [(float(edges[i]), float(edges[i + 1]), int(c))
                for i, c in enumerate(self.counts) if c]
