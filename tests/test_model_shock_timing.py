"""Phase lead (hil.model.shock_timing) on drives whose peak times are known exactly."""

from __future__ import annotations

import numpy as np
import pytest

from hil.drive import DriveEvent
from hil.model.evaluate import DrivePredictions
from hil.model.shock_timing import ORACLE, lead_summary, shock_timings, shock_windows

FS = 100.0


def bumps(t: np.ndarray, centres: list[float], width_s: float = 0.05) -> np.ndarray:
    return sum(np.exp(-0.5 * ((t - c) / width_s) ** 2) for c in centres)


def drive(**predictions: np.ndarray) -> DrivePredictions:
    t = np.arange(0, 10, 1 / FS)
    realised = np.zeros((len(t), 12), np.float32)
    realised[:, 1] = bumps(t, [3.05, 3.65])  # front hit at 3.0 s, rear hit at 3.6 s
    target = np.zeros_like(realised)
    target[:, 1] = bumps(t, [2.80, 3.40])  # a perfect forecaster leads by 0.25 s
    preds = {}
    for name, series in predictions.items():
        p = np.zeros_like(realised)
        p[:, 1] = series(t)
        preds[name] = p
    events = [DriveEvent(3.0, "bump", "both", axle="front"),
              DriveEvent(3.6, "bump", "both", axle="rear")]
    return DrivePredictions(rows=np.arange(len(t)), target=target, predictions=preds,
                            time_s=t, realised=realised, events=events)


def test_leads_and_lags_are_timed_per_axle_hit() -> None:
    d = drive(forecaster=lambda t: bumps(t, [2.95, 3.45]),  # 0.1 s and 0.2 s early
              lagger=lambda t: bumps(t, [3.25, 3.85]))  # 0.2 s late at both
    timings = shock_timings(d, channel=1)
    assert [tm.shock.axle for tm in timings] == ["front", "rear"]
    front, rear = timings
    assert front.realised_peak_s == pytest.approx(3.05) and rear.realised_peak_s == (
        pytest.approx(3.65))
    assert front.lead_s["forecaster"] == pytest.approx(0.10, abs=1e-9)
    assert rear.lead_s["forecaster"] == pytest.approx(0.20, abs=1e-9)
    assert front.lead_s["lagger"] == pytest.approx(-0.20, abs=1e-9)
    assert rear.lead_s["lagger"] == pytest.approx(-0.20, abs=1e-9)
    assert front.lead_s[ORACLE] == pytest.approx(0.25, abs=1e-9)
    summary = lead_summary(timings)
    assert summary["rear"]["forecaster"]["median_s"] == pytest.approx(0.2)
    assert summary["front"]["lagger"]["shocks"] == 1


def test_a_series_without_a_peak_in_the_span_is_counted_not_timed() -> None:
    # Falls through both spans: the tail of something earlier, not a reaction to the hit.
    d = drive(decay=lambda t: np.exp(-(t - 2.0)))
    timings = shock_timings(d, channel=1)
    assert all(np.isnan(tm.lead_s["decay"]) for tm in timings)
    summary = lead_summary(timings)
    assert summary["front"]["decay"]["shocks"] == 0
    assert summary["front"]["decay"]["no_peak"] == 1


def test_staggered_left_and_right_contacts_are_one_hit_per_axle() -> None:
    events = [DriveEvent(5.0, "bump", "left", axle="front"),
              DriveEvent(5.1, "bump", "right", axle="front"),
              DriveEvent(5.6, "bump", "left", axle="rear"),
              DriveEvent(5.7, "bump", "right", axle="rear"),
              DriveEvent(9.0, "speed_bump", "both", duration_s=0.8, axle="unknown")]
    hits = shock_windows(events)
    assert [(h.axle, h.start_s, h.end_s) for h in hits] == [
        ("front", 5.0, 5.1), ("rear", 5.6, 5.7), ("unknown", 9.0, 9.8)]


def test_hits_too_close_to_the_record_ends_are_skipped() -> None:
    d = drive(forecaster=lambda t: bumps(t, [2.95, 3.45]))
    d.events.insert(0, DriveEvent(0.1, "bump", "both", axle="front"))
    assert [tm.shock.start_s for tm in shock_timings(d, channel=1)] == [3.0, 3.6]


def test_a_ripple_on_a_series_that_only_rises_is_not_its_peak() -> None:
    # Quiet with a tiny ripple before contact, then rising to the end of the front span.
    def riser(t: np.ndarray) -> np.ndarray:
        return 1e-3 * bumps(t, [2.7]) + np.clip(t - 3.0, 0, None) * 5.0

    timings = shock_timings(drive(riser=riser), channel=1)
    front = next(tm for tm in timings if tm.shock.axle == "front")
    assert np.isnan(front.lead_s["riser"])
