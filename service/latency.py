"""The daemon's per-stage latency histograms (:class:`hil.histogram.LatencyHistogram`)."""

from __future__ import annotations

import math
from collections.abc import Mapping

from hil.histogram import LatencyHistogram

STAGES = ("input_age", "feature", "inference", "encode", "send", "end_to_end")
STAGE_HELP = {
    "input_age": "receive -> ready: newest input frame's kernel receive time to cycle start",
    "feature": "alignment, incremental CWT and the map normalisation",
    "inference": "the model",
    "encode": "prediction and status frames through the codec",
    "send": "the bus writes",
    "end_to_end": "newest input frame's kernel receive time to the last frame sent",
}


class StageLatencies:
    """One histogram per stage of the cycle (:data:`STAGES`)."""

    def __init__(self) -> None:
        self.stages = {name: LatencyHistogram() for name in STAGES}

    def record(self, **seconds: float) -> None:
        for name, value in seconds.items():
            self.stages[name].record(value)

    def table(self) -> str:
        return stage_table(self.as_dict())

    def as_dict(self) -> dict[str, dict[str, float]]:
        return {name: hist.summary() for name, hist in self.stages.items()}


class RecentLatencies:
    """The stage histograms of the last ``window_s``, from buckets of ``bucket_s``: a ring of
    buckets allocated once, the oldest emptied in place and reused when the current one is
    full of time, so "the last minute" costs seven small histograms per stage however long
    the run, and the cycle that rolls a bucket over allocates nothing."""

    def __init__(self, window_s: float = 60.0, bucket_s: float = 10.0) -> None:
        self.window_s, self.bucket_s = window_s, bucket_s
        n = math.ceil(window_s / bucket_s) + 1
        self._buckets = [StageLatencies() for _ in range(n)]
        self._starts: list[float | None] = [None] * n
        self._current = -1

    def record(self, now_s: float, **seconds: float) -> None:
        start = self._starts[self._current] if self._current >= 0 else None
        if start is None or now_s - start >= self.bucket_s:
            self._current = (self._current + 1) % len(self._buckets)
            for hist in self._buckets[self._current].stages.values():
                hist.reset()
            self._starts[self._current] = now_s
        self._buckets[self._current].record(**seconds)

    def merged(self, now_s: float) -> StageLatencies:
        """The stages over the buckets that began within the window before ``now_s``."""
        out = StageLatencies()
        for start_s, bucket in zip(list(self._starts), self._buckets, strict=True):
            if start_s is not None and now_s - start_s <= self.window_s:
                for name, hist in bucket.stages.items():
                    out.stages[name].add(hist)
        return out


def stage_table(summaries: Mapping[str, Mapping[str, float | None]]) -> str:
    """The per-stage table (ms) from :meth:`StageLatencies.as_dict` (or its JSON, where
    NaN became null)."""
    lines = [f"{'stage':<11} {'count':>8} {'p50':>9} {'p90':>9} {'p99':>9} {'p99.9':>9} "
             f"{'max':>9}   (ms)"]
    for name, s in summaries.items():
        cells = " ".join("      nan" if s[k] is None else f"{s[k] * 1e3:9.3f}"
                         for k in ("p50_s", "p90_s", "p99_s", "p999_s", "max_s"))
        lines.append(f"{name:<11} {s['count']:>8} {cells}")
    return "\n".join(lines)
