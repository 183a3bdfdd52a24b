"""Evaluation figures (``hil eval --plots DIR``), after the seed's Figures 4-6: prediction
against truth over a run, R per channel across the ablations and baselines, the energy
around one shock with each peak marked, and the distribution of phase leads."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hil.canbus.bus_facts import BANDS
from hil.model.evaluate import DrivePredictions
from hil.model.shock_timing import ORACLE, ShockTiming

MODE_NAMES = ("heave", "pitch", "roll")


def channel_name(channel: int) -> str:
    mode, band = divmod(channel, len(BANDS))
    return f"{MODE_NAMES[mode]} {BANDS[band].replace('_', '–', 1)}"


def _pyplot():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _style(name: str, i: int) -> dict:
    if name == "real-time baseline":
        return {"color": "C1", "ls": "--", "lw": 1.0}
    if name == "persistence":
        return {"color": "C2", "ls": ":", "lw": 1.0}
    return {"color": f"C{(i + 3) % 10}", "lw": 1.1}


def plot_prediction_run(drive: DrivePredictions, path: str | Path, title: str,
                        channels: Sequence[int] = (0, 1, 4)) -> Path:
    """Figure 4: the next-0.5 s energy of each channel, truth against every predictor."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(channels), 1, figsize=(11, 2.6 * len(channels)), sharex=True,
                             constrained_layout=True)
    for ax, ch in zip(np.atleast_1d(axes), channels, strict=True):
        ax.plot(drive.time_s, drive.target[:, ch], color="k", lw=1.6, label="truth (next 0.5 s)")
        for i, (name, p) in enumerate(drive.predictions.items()):
            ax.plot(drive.time_s, p[:, ch], label=name, **_style(name, i))
        for e in drive.events:
            if e.axle != "rear":
                ax.axvline(e.time_s, color="0.85", lw=0.8, zorder=0)
        ax.set_ylabel(f"{channel_name(ch)}\nlog(1+E)")
    np.atleast_1d(axes)[0].legend(fontsize=8, ncol=3, loc="upper right")
    np.atleast_1d(axes)[-1].set_xlabel("time [s]  (grey: obstacle reached by the front axle)")
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_r_per_channel(tables: dict[str, dict[str, np.ndarray]], path: str | Path) -> Path:
    """Figure 5: Pearson R per channel, one line per predictor, one panel per track."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(tables), figsize=(6.5 * len(tables), 4.2), sharey=True,
                             constrained_layout=True, squeeze=False)
    for ax, (track, table) in zip(axes[0], tables.items(), strict=True):
        x = np.arange(12)
        for i, (name, r) in enumerate(table.items()):
            ax.plot(x, r, marker="o", ms=3.5, label=f"{name} ({np.nanmean(r):.2f})",
                    **_style(name, i))
        ax.set_xticks(x, [channel_name(c) for c in range(12)], rotation=60, fontsize=8)
        ax.axhline(0, color="0.7", lw=0.8)
        ax.set_title(f"{track}: Pearson R (mean over conditions)")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("Pearson R")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_shock(drive: DrivePredictions, timing: ShockTiming, path: str | Path, title: str,
               span_s: tuple[float, float] = (-1.5, 2.5)) -> Path:
    """Figure 6: energy around one shock; the realised peak and each predictor's peak."""
    plt = _pyplot()
    ch = timing.channel
    t0 = timing.shock.start_s
    sel = (drive.time_s >= t0 + span_s[0]) & (drive.time_s <= t0 + span_s[1])
    t = drive.time_s[sel] - t0
    fig, ax = plt.subplots(figsize=(10, 4.5), constrained_layout=True)
    ax.plot(t, drive.realised[sel, ch], color="0.4", lw=2.2, alpha=0.6,
            label="realised (instantaneous)")
    ax.plot(t, drive.target[sel, ch], color="k", lw=1.2, label="oracle: truth of next 0.5 s")
    peak = timing.realised_peak_s - t0
    ax.axvline(peak, color="0.4", lw=1.0)
    for i, (name, p) in enumerate(drive.predictions.items()):
        style = _style(name, i)
        lead = timing.lead_s.get(name, np.nan)
        lead_text = f"lead {1000 * lead:+.0f} ms" if np.isfinite(lead) else "no peak"
        ax.plot(t, p[sel, ch], label=f"{name} ({lead_text})", **style)
        if np.isfinite(lead):
            ax.axvline(peak - lead, color=style["color"], lw=0.8, ls=style.get("ls", "-"))
    ax.axvspan(0, timing.shock.end_s - t0, color="0.93", zorder=0, label="tyres on the obstacle")
    ax.set_xlabel("time from first contact [s]")
    ax.set_ylabel(f"{channel_name(ch)}  log(1+E)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_lead_distribution(timings_by_channel: dict[int, list[ShockTiming]], path: str | Path,
                           title: str) -> Path:
    """Box plot of the lead per predictor, one panel per channel."""
    plt = _pyplot()
    chans = list(timings_by_channel)
    fig, axes = plt.subplots(1, len(chans), figsize=(4.2 * len(chans), 4.4), sharey=True,
                             constrained_layout=True, squeeze=False)
    for ax, ch in zip(axes[0], chans, strict=True):
        timings = timings_by_channel[ch]
        names = [n for n in timings[0].lead_s if n != ORACLE] + [ORACLE] if timings else []
        labels, data = [], []
        for axle in sorted({tm.shock.axle for tm in timings}):
            for n in names:
                labels.append(f"{n} ({axle})")
                data.append([1000 * tm.lead_s[n] for tm in timings
                             if tm.shock.axle == axle and np.isfinite(tm.lead_s[n])])
        if data:
            ax.boxplot(data, tick_labels=labels)
        ax.tick_params(axis="x", rotation=60, labelsize=7)
        ax.axhline(0, color="0.6", lw=0.8)
        ax.axhspan(100, 200, color="C2", alpha=0.12)
        ax.set_title(f"{channel_name(ch)} ({len(timings)} shocks)", fontsize=9)
    axes[0][0].set_ylabel("lead of the predicted peak [ms] (green: 100–200 ms)")
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
