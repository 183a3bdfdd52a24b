"""A one-page picture of a simulated run: road, body response, wheel speeds, tyre loads."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.drive import WHEELS, DriveRecord
from hil.units import GRAVITY_MPS2, KMH_PER_MPS


def plot_run(record: DriveRecord, path: str | Path, title: str | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = record.time_s
    fig, axes = plt.subplots(4, 1, figsize=(11, 9.5), sharex=True, constrained_layout=True)
    road = record.extras.get("road_height_m")
    if road is not None:
        for i, wheel in enumerate(WHEELS):
            axes[0].plot(t, road[:, i] * 100, lw=0.7, label=wheel)
        axes[0].set_ylabel("road under wheel [cm]")
        axes[0].legend(ncol=4, fontsize=8, loc="upper right")
    axes[1].plot(t, record.imu_accel_mps2[:, 2] - GRAVITY_MPS2, lw=0.5, color="0.6",
                 label="IMU z − g (noisy, at mount)")
    axes[1].plot(t, record.heave_accel_mps2, lw=0.7, color="C3", label="heave at CoM (truth)")
    axes[1].set_ylabel("vertical accel [m/s²]")
    axes[1].legend(fontsize=8, loc="upper right")
    ax_rate = axes[2]
    ax_rate.plot(t, np.degrees(record.pitch_rate_radps), lw=0.7, label="pitch rate")
    ax_rate.plot(t, np.degrees(record.roll_rate_radps), lw=0.7, label="roll rate")
    ax_rate.set_ylabel("body rate [deg/s]")
    ax_rate.legend(fontsize=8, loc="upper right")
    for i, wheel in enumerate(WHEELS):
        axes[3].plot(t, record.wheel_speed_mps[:, i] * KMH_PER_MPS, lw=0.6, label=wheel)
    axes[3].plot(t, record.vehicle_speed_mps * KMH_PER_MPS, lw=1.0, color="k", ls="--",
                 label="vehicle")
    axes[3].set_ylabel("wheel speed [km/h]")
    axes[3].set_xlabel("time [s]")
    axes[3].legend(ncol=5, fontsize=8, loc="upper right")
    for ev in record.events:
        if ev.axle == "front":
            for ax in axes:
                ax.axvline(ev.time_s, color="0.85", lw=0.6, zorder=0)
    fig.suptitle(title or record.meta.get("scenario", {}).get("description", "drive"))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
