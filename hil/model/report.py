"""What ``hil eval`` prints and writes: the seed's tables (Pearson R per channel, phase
lead, silent baseline) from evaluated drives, as JSON-ready dicts and Markdown."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hil.model.ceiling import CEILING
from hil.model.evaluate import ConditionResult, DrivePredictions, pearson_by_condition
from hil.model.flat_road import TRIGGER_LEVEL_SI, flat_road_stats
from hil.model.plots import channel_name
from hil.model.scores import FLOOR_SI, fraction_of_ceiling, model_space_to_si, scores_si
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
    report["scores"] = stated_scores(results)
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


SPACES = {"log_floor": "log(E + floor), floor = the IMU noise's band power",
          "linear": "linear E (SI units²)"}


def condition_scores(res: ConditionResult) -> dict[str, dict[str, np.ndarray]]:
    """space -> predictor -> R (12,) of one condition. With a ceiling, every predictor is
    scored on the ceiling's rows only, so the fractions compare like with like."""
    drive = res.drive
    at = drive.ceiling_at if len(drive.ceiling_at) else np.arange(len(drive.rows))
    truth = model_space_to_si(drive.target[at])
    preds = {name: model_space_to_si(p[at]) for name, p in drive.predictions.items()}
    if len(drive.ceiling_at):
        preds[CEILING] = drive.ceiling_si
    out: dict[str, dict[str, np.ndarray]] = {space: {} for space in SPACES}
    for name, pred in preds.items():
        for space, r in scores_si(pred, truth).items():
            out[space][name] = r
    return out


def stated_scores(results: Sequence[ConditionResult]) -> dict[str, Any]:
    """R in both spaces per channel (mean over conditions), each predictor's channel mean,
    the same by speed, and each one's fraction of the causal ceiling."""
    per = [condition_scores(res) for res in results]
    speeds = [res.condition.speed_kmh for res in results]
    out: dict[str, Any] = {
        "floor_si": FLOOR_SI.tolist(),
        "floor_source": "band power of the IMU's white noise (hil.sim.sensors.SensorConfig: "
        "0.05 m/s², 0.15 deg/s per sample at 500 Hz, plus LSB²/12): variance x band width "
        "/ (fs/2), bands clipped to 0.5-20 Hz",
        "rows": "the causal ceiling's rows (every stride_s) where it was computed, else "
        "every evaluated row",
        "ceiling": CEILING if any(CEILING in p["linear"] for p in per) else None,
    }
    for space, label in SPACES.items():
        names = list(dict.fromkeys(n for p in per for n in p[space]))
        by_cond = {n: np.array([p[space].get(n, np.full(12, np.nan)) for p in per])
                   for n in names}
        cond_mean = {n: _row_nanmean(v) for n, v in by_cond.items()}  # (conditions,)
        mean_r = {n: _nanmean(v) for n, v in cond_mean.items()}
        by_speed = {n: {f"{v:g}": _nanmean(cond_mean[n][[s == v for s in speeds]])
                        for v in dict.fromkeys(speeds)} for n in names}
        ceiling = mean_r.get(CEILING, float("nan"))
        entry: dict[str, Any] = {
            "space": label,
            "pearson_r": {n: _nanmean_columns(v).tolist() for n, v in by_cond.items()},
            "mean_r": mean_r,
            "by_speed": by_speed,
            "fraction_of_ceiling": {n: fraction_of_ceiling(m, ceiling)
                                    for n, m in mean_r.items()},
            "fraction_of_ceiling_by_speed": {
                n: {v: fraction_of_ceiling(r, by_speed.get(CEILING, {}).get(v, float("nan")))
                    for v, r in by_speed[n].items()} for n in names},
            "pearson_r_by_condition": {n: v.tolist() for n, v in by_cond.items()},
        }
        out[space] = entry
    return out


def _row_nanmean(values: np.ndarray) -> np.ndarray:
    count = np.isfinite(values).sum(axis=1)
    return np.where(count > 0, np.nansum(values, axis=1) / np.maximum(count, 1), np.nan)


def _nanmean(values: np.ndarray) -> float:
    values = np.asarray(values, dtype=float)
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else float("nan")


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


def scores_table(space: dict[str, Any]) -> str:
    """R per channel in one stated space, each predictor's mean and fraction of the
    ceiling."""
    head = " | ".join(channel_name(c) for c in range(12))
    lines = [f"| predictor | {head} | mean | of ceiling |", "|---" * 15 + "|"]
    for name, r in space["pearson_r"].items():
        cells = " | ".join("—" if np.isnan(x) else f"{x:.3f}" for x in r)
        lines.append(f"| {name} | {cells} | {_cell(space['mean_r'][name])} | "
                     f"{_pct(space['fraction_of_ceiling'][name])} |")
    return "\n".join(lines)


def speed_table(space: dict[str, Any]) -> str:
    """Mean R by speed in one stated space, with each fraction of the ceiling."""
    speeds = list(next(iter(space["by_speed"].values()), {}))
    lines = ["| predictor | " + " | ".join(f"{v} km/h" for v in speeds) + " | all |",
             "|---" * (len(speeds) + 2) + "|"]
    for name, by in space["by_speed"].items():
        frac = space["fraction_of_ceiling_by_speed"][name]
        cells = " | ".join(f"{_cell(by[v])} ({_pct(frac[v])})" for v in speeds)
        lines.append(f"| {name} | {cells} | {_cell(space['mean_r'][name])} "
                     f"({_pct(space['fraction_of_ceiling'][name])}) |")
    return "\n".join(lines)


def _cell(x: float) -> str:
    return "—" if not np.isfinite(x) else f"{x:.3f}"


def _pct(x: float) -> str:
    return "—" if not np.isfinite(x) else f"{100 * x:.0f} %"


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
