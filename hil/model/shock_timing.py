"""Phase lead around shocks (seed section 4.2): when does each predictor's energy peak,
relative to the peak of the energy the body then really carries?

A vehicle meets an obstacle twice: front axle, then rear axle ``wheelbase / speed``
later (0.6 s at 30 km/h for the van). Each axle's hit is timed on its own, since the
two give two peaks and comparing a predictor's front-axle peak with the body's
rear-axle peak would measure the wheelbase, not a forecast. A hit's events (the left
and right of a staggered obstacle) less than ``merge_s`` apart are one hit; a PVS
speed-bump label is one hit from its start to its end.

Each hit owns the time from halfway after the previous hit to halfway before the next
one, cut to ``lookback_s`` before its first contact and ``settle_s`` after its last.
(Halfway, because the truth's centred wavelet spreads a hit's energy a little before
it: the rear hit's flank would otherwise outrank the front hit's peak.) Inside that
span the realised peak is the highest local maximum of the truth's instantaneous band
power and a predictor's peak is its own highest local maximum. A series whose highest
local maximum does not reach halfway from the span's minimum to its maximum (one that
only rises or falls across the span, like the tail of the previous hit, with at most a
ripple on top) has no peak there and is counted as such, not timed at a ripple or at
the span's edge. Lead = realised peak time - predicted peak time:
positive means the prediction peaked first (a forecast), negative that it lagged.

Leads are summarised per axle: from the cab's IMU no causal predictor can see a
front-axle hit coming, while the rear-axle hit follows one the IMU has already felt.

The perfect forecaster of the next-0.5 s mean energy, the target itself, is reported
as "oracle": its lead is what a perfect model would show on that hit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hil.drive import DriveEvent
from hil.model.evaluate import DrivePredictions

ORACLE = "oracle"


@dataclass(frozen=True)
class ShockWindow:
    start_s: float  # first contact of this hit
    end_s: float  # last contact of this hit (label end for PVS)
    kind: str
    axle: str  # "front", "rear", or "unknown" (PVS labels)


@dataclass
class ShockTiming:
    shock: ShockWindow
    channel: int
    realised_peak_s: float
    lead_s: dict[str, float] = field(default_factory=dict)  # predictor -> lead


def shock_windows(events: Sequence[DriveEvent], merge_s: float = 0.3) -> list[ShockWindow]:
    """One window per axle hit: same-axle events less than ``merge_s`` apart merge."""
    hits: list[list[DriveEvent]] = []
    for e in sorted(events, key=lambda e: e.time_s):
        same = [h for h in hits if h[0].axle == e.axle and e.time_s - _end(h) < merge_s]
        if same:
            same[-1].append(e)
        else:
            hits.append([e])
    return sorted((ShockWindow(h[0].time_s, _end(h), h[0].kind, h[0].axle) for h in hits),
                  key=lambda w: w.start_s)


def _end(group: list[DriveEvent]) -> float:
    return max(e.time_s + e.duration_s for e in group)


def shock_timings(drive: DrivePredictions, channel: int, *, lookback_s: float = 0.5,
                  settle_s: float = 1.0, merge_s: float = 0.3) -> list[ShockTiming]:
    """Lead of every predictor (and the oracle) at every hit of a drive, on one of the
    12 channels. Hits whose span leaves the evaluated rows are skipped."""
    t = drive.time_s
    out: list[ShockTiming] = []
    if len(t) < 2:
        return out
    series = {ORACLE: drive.target[:, channel],
              **{name: p[:, channel] for name, p in drive.predictions.items()}}
    hits = shock_windows(drive.events, merge_s=merge_s)
    for i, hit in enumerate(hits):
        lo, hi = hit.start_s - lookback_s, hit.end_s + settle_s
        if i > 0:
            lo = max(lo, 0.5 * (hits[i - 1].end_s + hit.start_s))
        if i + 1 < len(hits):
            hi = min(hi, 0.5 * (hit.end_s + hits[i + 1].start_s))
        if lo < t[0] or hi > t[-1]:
            continue
        span = (t >= lo) & (t < hi)
        if not span.any():
            continue
        ts = t[span]
        peak = _peak_time(ts, drive.realised[span, channel])
        if np.isnan(peak):
            continue
        timing = ShockTiming(hit, channel, peak)
        for name, y in series.items():
            timing.lead_s[name] = peak - _peak_time(ts, y[span])
        out.append(timing)
    return out


def _peak_time(t: np.ndarray, y: np.ndarray, prominence: float = 0.5) -> float:
    """Time of the highest interior local maximum of y; NaN if y has none that reaches
    ``prominence`` of the way from the span's minimum to its maximum (a ripple on a
    quiet series, or a series that only rises to the span's end, has no peak)."""
    if len(y) < 3:
        return float("nan")
    inner = (y[1:-1] >= y[:-2]) & (y[1:-1] > y[2:])
    if not inner.any():
        return float("nan")
    idx = np.flatnonzero(inner) + 1
    best = idx[np.argmax(y[idx])]
    lo, hi = float(y.min()), float(y.max())
    if y[best] < lo + prominence * (hi - lo):
        return float("nan")
    return float(t[best])


def lead_summary(timings: Sequence[ShockTiming]) -> dict[str, dict[str, dict[str, float]]]:
    """Per axle, per predictor: median, quartiles and count of the leads [s]."""
    summary: dict[str, dict[str, dict[str, float]]] = {}
    for axle in sorted({tm.shock.axle for tm in timings}):
        mine = [tm for tm in timings if tm.shock.axle == axle]
        names = list(dict.fromkeys(n for tm in mine for n in tm.lead_s))
        summary[axle] = {}
        for name in names:
            leads = np.array([tm.lead_s[name] for tm in mine if name in tm.lead_s])
            timed = leads[np.isfinite(leads)]
            q1, med, q3 = np.percentile(timed, [25, 50, 75]) if len(timed) else [np.nan] * 3
            summary[axle][name] = {"median_s": float(med), "q1_s": float(q1),
                                   "q3_s": float(q3), "shocks": len(timed),
                                   "no_peak": int(len(leads) - len(timed))}
    return summary
