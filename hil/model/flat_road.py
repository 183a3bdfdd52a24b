"""The silent baseline: what each predictor says on flat road, where nothing is coming.

A row is on flat road when the track's road has no random profile (smooth) and no
obstacle is touched from ``settle_s`` before it to ``clear_s`` after its 0.5 s horizon
ends, so neither the truth's past motion nor its next 0.5 s holds a shock.

A false trigger is a prediction above the trigger level while the truth is below it:
the ECU would stiffen the dampers for nothing. The levels are per band and absolute:
heave 0.1 m²/s⁴ (an RMS of 0.32 m/s², ISO 2631-1's "not uncomfortable" limit) and
pitch and roll (1 deg/s)².
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hil.model.evaluate import ConditionResult, DrivePredictions
from hil.model.features import from_model_space, to_model_space
from hil.units import DEG_PER_RAD

HORIZON_S = 0.5
#: Trigger level per mode in SI units² (heave m²/s⁴, pitch and roll rad²/s²), every band.
TRIGGER_LEVEL_SI = np.array([0.1, 1.0 / DEG_PER_RAD**2, 1.0 / DEG_PER_RAD**2])


def trigger_levels() -> np.ndarray:
    """(12,) trigger levels in the model's output space."""
    return to_model_space(np.repeat(TRIGGER_LEVEL_SI[:, None], 4, axis=1)).reshape(12)


def flat_rows(drive: DrivePredictions, settle_s: float = 3.0, clear_s: float = 0.5
              ) -> np.ndarray:
    """(R,) bool: rows with no obstacle contact in [t - settle_s, t + 0.5 s + clear_s]."""
    times = np.array(sorted(e.time_s for e in drive.events))
    t = drive.time_s
    if len(times) == 0:
        return np.ones(len(t), bool)
    # The first event at or after t - settle_s must come after t + horizon + clear.
    nxt = np.searchsorted(times, t - settle_s, side="left")
    upcoming = np.where(nxt < len(times), times[np.minimum(nxt, len(times) - 1)], np.inf)
    return upcoming > t + HORIZON_S + clear_s


@dataclass
class FlatRoadStats:
    rows: int
    mean_energy: dict[str, np.ndarray]  # predictor -> (12,) mean predicted E on flat, SI
    truth_mean_energy: np.ndarray  # (12,) SI
    false_trigger_rate: dict[str, np.ndarray]  # predictor -> (12,) share of flat rows
    any_false_trigger_rate: dict[str, float]  # share of flat rows with any channel falsely up


def flat_road_stats(results: Sequence[ConditionResult]) -> FlatRoadStats | None:
    """Pool the flat rows of every smooth-road condition; None when there are none."""
    levels = trigger_levels()
    preds: dict[str, list[np.ndarray]] = {}
    truths = []
    for res in results:
        if not res.smooth_road:
            continue
        flat = flat_rows(res.drive)
        truths.append(res.drive.target[flat])
        for name, p in res.drive.predictions.items():
            preds.setdefault(name, []).append(p[flat])
    if not truths or sum(len(t) for t in truths) == 0:
        return None
    truth = np.concatenate(truths)
    quiet = truth < levels
    si = {n: from_model_space(np.concatenate(p).reshape(-1, 3, 4)).reshape(-1, 12)
          for n, p in preds.items()}
    ft, any_ft = {}, {}
    for name, p in preds.items():
        up = (np.concatenate(p) > levels) & quiet
        ft[name] = up.mean(axis=0)
        any_ft[name] = float(up.any(axis=1).mean())
    return FlatRoadStats(
        rows=len(truth),
        mean_energy={n: v.mean(axis=0) for n, v in si.items()},
        truth_mean_energy=from_model_space(truth.reshape(-1, 3, 4)).reshape(-1, 12).mean(0),
        false_trigger_rate=ft,
        any_false_trigger_rate=any_ft,
    )
