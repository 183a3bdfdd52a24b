"""Pictures of the closed loop: the comparison as bars, and one case's time history."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil.harness.loop.closed_loop import CONTROLLERS as ORDER
from hil.harness.loop.closed_loop import LoopResult


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_comparison(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Per track: Wk RMS, obstacle peak and tyre load per speed/load, one bar per
    controller and lag."""
    plt = _plt()
    tracks = sorted({r["track"] for r in rows})
    metrics = (("wk_rms_mps2", "Wk-weighted RMS [m/s²]"),
               ("obstacle_peak_mean_mps2", "mean obstacle peak [m/s²]"),
               ("tyre_load_rms_ratio", "tyre load RMS / static (worst corner)"))
    fig, axes = plt.subplots(len(metrics), len(tracks), figsize=(6.5 * len(tracks), 10),
                             squeeze=False, constrained_layout=True)
    for j, track in enumerate(tracks):
        mine = [r for r in rows if r["track"] == track]
        groups = sorted({(r["speed_kmh"], r["load"]) for r in mine})
        series = sorted({(r["controller"], r["lag_ms"] if r["controller"] != "passive"
                          else None) for r in mine},
                        key=lambda s: (ORDER.index(s[0]) if s[0] in ORDER else 9, s[1] or 0))
        width = 0.8 / max(1, len(series))
        for i, (key, label) in enumerate(metrics):
            ax = axes[i][j]
            for s, (controller, lag) in enumerate(series):
                values = []
                for speed, load in groups:
                    hit = [r[key] for r in mine if r["speed_kmh"] == speed and r["load"] == load
                           and r["controller"] == controller
                           and (lag is None or r["lag_ms"] == lag)]
                    values.append(hit[0] if hit else np.nan)
                name = controller if lag is None else f"{controller} {lag:g} ms"
                ax.bar(np.arange(len(groups)) + (s - (len(series) - 1) / 2) * width, values,
                       width, label=name)
            ax.set_xticks(np.arange(len(groups)),
                          [f"{speed:g} km/h\n{load}" for speed, load in groups], fontsize=8)
            ax.set_ylabel(label)
            if i == 0:
                ax.set_title(track)
                ax.legend(fontsize=7, ncol=2)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_timeline(results: Sequence[LoopResult], path: Path, window_s: tuple[float, float]
                  ) -> Path:
    """Heave acceleration, front-left current and ECU mode of several runs of one case over
    a time window (an obstacle, say)."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True, constrained_layout=True)
    t0, t1 = window_s
    for r in results:
        rec = r.record
        sel = (rec.time_s >= t0) & (rec.time_s <= t1)
        label = f"{r.case.controller} {r.case.damper.lag_s * 1e3:g} ms"
        axes[0].plot(rec.time_s[sel], rec.heave_accel_mps2[sel], lw=0.8, label=label)
        axes[1].plot(rec.time_s[sel], rec.extras["damper_current_a"][sel, 0], lw=0.8,
                     label=label)
        if r.history:
            t = np.array([h.time_s for h in r.history])
            mode = np.array([int(h.mode) for h in r.history])
            keep = (t >= t0) & (t <= t1)
            axes[2].step(t[keep], mode[keep], where="post", lw=0.8, label=label)
    for ev in results[0].record.events:
        if t0 <= ev.time_s <= t1:
            for ax in axes:
                ax.axvline(ev.time_s, color="0.8", lw=0.6, zorder=0)
    axes[0].set_ylabel("heave accel at CoM [m/s²]")
    axes[1].set_ylabel("FL coil current (effective) [A]")
    axes[2].set_ylabel("ECU mode")
    axes[2].set_yticks(range(5), ["passive", "skyhook", "preview", "fail-safe", "hard fault"])
    axes[2].set_xlabel("time on track [s]")
    axes[0].legend(fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
