"""What ``hil eval`` prints and writes: the seed's tables (Pearson R per channel, phase
lead, silent baseline) from evaluated drives, as JSON-ready dicts and Markdown."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hil.model.evaluate import ConditionResult, DrivePredictions, pearson_by_condition
from hil.model.flat_road import TRIGGER_LEVEL_SI, flat_road_stats
from hil.model.plots import channel_name
from hil.model.shock_timing import ORACLE, ShockTiming, lead_summary, shock_timings

#: Phase lead is measured on the heave bands (seed section 4.2 looks at 3-8 Hz).
LEAD_CHANNELS = (0, 1, 2, 3)


def track_report(results: Sequence[ConditionResult], lead_drives: Sequence[DrivePredictions],
                 lead_speed_kmh: float | None
                 ) -> tuple[dict[str, Any], dict[int, list[ShockTiming]]]:
    """The tables of one track's conditions, and the shock timings behind the leads,
    which come from ``lead_drives`` (driven at ``lead_speed_kmh``, None for a recording)."""
    r = pearson_by_condition(results)
    report: dict[str, Any] = {
        "conditions": [vars(res.condition) for res in results],
        "pearson_r": {n: _nanmean_columns(v).tolist() for n, v in r.items()},
        "pearson_r_by_condition": {n: v.tolist() for n, v in r.items()},
    }
    timings = lead_timings(lead_drives)
    report["phase_lead"] = {
        "speed_kmh": lead_speed_kmh,
        "by_channel": {channel_name(ch): lead_summary(t) for ch, t in timings.items()},
    }
    flat = flat_road_stats(results)
    report["flat_road"] = None if flat is None else {
        "rows": flat.rows,
        "trigger_level_si": TRIGGER_LEVEL_SI.tolist(),
        "truth_mean_energy_si": flat.truth_mean_energy.tolist(),
        "mean_energy_si": {n: v.tolist() for n, v in flat.mean_energy.items()},
        "false_trigger_rate": {n: v.tolist() for n, v in flat.false_trigger_rate.items()},
        "any_false_trigger_rate": flat.any_false_trigger_rate,
    }
    return report, timings


def _nanmean_columns(values: np.ndarray) -> np.ndarray:
    """Mean over conditions, ignoring NaN; a channel NaN everywhere stays NaN, quietly."""
    count = np.isfinite(values).sum(axis=0)
    total = np.nansum(values, axis=0)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def lead_timings(drives: Sequence[DrivePredictions]) -> dict[int, list[ShockTiming]]:
    return {ch: [tm for d in drives for tm in shock_timings(d, ch)] for ch in LEAD_CHANNELS}


def r_table(pearson_r: dict[str, list[float]]) -> str:
    head = " | ".join(channel_name(c) for c in range(12))
    lines = [f"| model | {head} | mean |", "|---" * 14 + "|"]
    for name, r in pearson_r.items():
        cells = " | ".join("—" if np.isnan(x) else f"{x:.3f}" for x in r)
        lines.append(f"| {name} | {cells} | {np.nanmean(r):.3f} |")
    return "\n".join(lines)


def lead_table(phase_lead: dict[str, Any]) -> str:
    by = phase_lead["by_channel"]
    chans = list(by)
    rows: list[tuple[str, str]] = []
    for axle in dict.fromkeys(a for c in chans for a in by[c]):
        names = dict.fromkeys(n for c in chans for n in by[c].get(axle, {}))
        ordered = [n for n in names if n != ORACLE] + ([ORACLE] if ORACLE in names else [])
        rows += [(axle, n) for n in ordered]
    lines = ["| hit | predictor | " + " | ".join(f"{c} median [q1, q3] ms" for c in chans)
             + " |", "|---" * (len(chans) + 2) + "|"]
    for axle, name in rows:
        cells = []
        for c in chans:
            s = by[c].get(axle, {}).get(name)
            missing = f", {s['no_peak']} without a peak" if s and s["no_peak"] else ""
            cells.append("—" if not s or not s["shocks"] else
                         f"{1000 * s['median_s']:+.0f} [{1000 * s['q1_s']:+.0f}, "
                         f"{1000 * s['q3_s']:+.0f}] (n={s['shocks']}{missing})")
        lines.append(f"| {axle} | {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def flat_table(flat: dict[str, Any] | None, channels: Sequence[int] = (0, 1, 2, 3, 4)) -> str:
    if flat is None:
        return "(no flat road known on this drive: a random road profile, or a recording)"
    head = " | ".join(f"{channel_name(c)} E / false-trigger" for c in channels)
    lines = [f"| predictor | {head} | any channel false-trigger |",
             "|---" * (len(channels) + 2) + "|"]
    truth = flat["truth_mean_energy_si"]
    lines.append("| truth | " + " | ".join(f"{truth[c]:.2e} / —" for c in channels) + " | — |")
    for name, e in flat["mean_energy_si"].items():
        ft = flat["false_trigger_rate"][name]
        cells = " | ".join(f"{e[c]:.2e} / {100 * ft[c]:.1f} %" for c in channels)
        lines.append(f"| {name} | {cells} | {100 * flat['any_false_trigger_rate'][name]:.1f} % |")
    return "\n".join(lines)
