"""Build a training set: simulate every planned run, compute its targets, balance, store.

Layout of a dataset directory (all ``.npy``, memory-mappable; T = all samples of all runs):

- ``signals.npy``   float32 (T, 10): the bus inputs, IMU accel xyz [m/s², gravity
  included], IMU rate xyz [rad/s], wheel speeds FL FR RL RR [m/s]
- ``truth.npy``     float32 (T, 3): heave accel, pitch rate, roll rate of the body (truth)
- ``targets.npy``   float32 (T, 3, 4): future 0.5 s band energy, SI units² (docs/energy.md)
- ``valid.npy``     bool (T,): the target's window is complete and outside the CWT's edge zone
- ``transient.npy`` bool (T,): the sample belongs to a transient segment
- ``run_offsets.npy`` int64 (R+1,): run r owns rows ``run_offsets[r]:run_offsets[r+1]``
- ``train_index.npy``, ``val_index.npy`` int64: the kept (balanced) sample rows per split
- ``manifest.json``: the plan, every run's scenario and figures, counts, build time
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.dataset.plan import DatasetPlan, RunSpec, plan_runs
from hil.errors import HilError
from hil.fanout import Failure, FanoutOptions, ResultStore, Task, fan_out
from hil.spectral.bands import energy_to_db
from hil.spectral.targets import future_band_energy

FORMAT_VERSION = 1
SIGNAL_COLUMNS = (
    "imu_accel_x_mps2", "imu_accel_y_mps2", "imu_accel_z_mps2",
    "imu_rate_x_radps", "imu_rate_y_radps", "imu_rate_z_radps",
    "wheel_speed_fl_mps", "wheel_speed_fr_mps", "wheel_speed_rl_mps", "wheel_speed_rr_mps",
)
TRUTH_COLUMNS = ("heave_accel_mps2", "pitch_rate_radps", "roll_rate_radps")


@dataclass
class RunResult:
    spec_index: int
    signals: np.ndarray
    truth: np.ndarray
    targets: np.ndarray
    valid: np.ndarray
    transient: np.ndarray
    kept: np.ndarray
    summary: dict


def transient_mask(
    time_s: np.ndarray,
    event_times_s: list[float],
    targets: np.ndarray,
    valid: np.ndarray,
    window_s: tuple[float, float],
    excess_db: float,
) -> np.ndarray:
    """Samples near an obstacle crossing, or with any channel well above its run median."""
    mask = np.zeros(len(time_s), dtype=bool)
    before, after = window_s
    for t_event in event_times_s:
        # The event lies within [t + before, t + after] of sample t.
        mask |= (time_s >= t_event - after) & (time_s <= t_event - before)
    if valid.any():
        db = energy_to_db(np.where(valid[:, None, None], targets, np.nan))
        median = np.nanmedian(db[valid], axis=0)
        loud = np.any(db - median > excess_db, axis=(1, 2))
        mask |= loud & valid
    return mask


class BuildFailed(HilError):
    """Some planned runs failed (twice): no dataset; the finished runs stay in the store."""

    def __init__(self, failures: Sequence[Failure], runs: int, store: Path | None) -> None:
        self.failures = list(failures)
        self.store = store
        self.finished = runs - len(self.failures)
        super().__init__(f"{len(self.failures)} of {runs} runs failed, no dataset written: "
                         + "; ".join(str(f) for f in self.failures))


def simulate_run(spec: RunSpec, plan: DatasetPlan) -> RunResult:
    """One run, start to finish (a :mod:`hil.fanout` task: here or on a Ray worker)."""
    from hil.sim.run import simulate

    record = simulate(spec.scenario)
    target = future_band_energy(record.modes(), sample_rate_hz=record.sample_rate_hz)
    valid = target.valid
    transient = transient_mask(
        record.time_s, [e.time_s for e in record.events], target.energy, valid,
        plan.transient_window_s, plan.transient_excess_db,
    )
    rng = np.random.default_rng([spec.scenario.seed, 0xBA1])
    from hil.dataset.plan import QUIET

    steady = plan.quiet_steady_keep if spec.category == QUIET else plan.steady_keep
    kept = valid & (transient | (rng.random(record.n_samples) < steady))
    signals = np.column_stack(
        [record.imu_accel_mps2, record.imu_rate_radps, record.wheel_speed_mps]
    ).astype(np.float32)
    truth = record.modes().T.astype(np.float32)
    lo, hi = spec.scenario.speed.range_kmh()
    summary = {
        "index": spec.index,
        "name": spec.scenario.name,
        "category": spec.category,
        "split": spec.split,
        "seed": spec.scenario.seed,
        "road_class": spec.scenario.road_class,
        "speed_kmh": [lo, hi],
        "speed_profile": [list(p) for p in spec.scenario.speed.points],
        "total_mass_kg": spec.scenario.total_mass_kg,
        "obstacles": [ob.__dict__ for ob in spec.scenario.obstacles],
        "samples": record.n_samples,
        "valid": int(valid.sum()),
        "transient": int((transient & valid).sum()),
        "kept": int(kept.sum()),
        "heave_rms_mps2": round(float(np.std(record.heave_accel_mps2)), 4),
    }
    return RunResult(spec.index, signals, truth, target.energy, valid, transient & valid,
                     kept, summary)


def build_dataset(
    out_dir: str | Path,
    plan: DatasetPlan,
    *,
    options: FanoutOptions | None = None,
    force: bool = False,
    progress: Callable[[dict, bool], None] | None = None,
) -> dict:
    """Build the dataset into ``out_dir``; returns the manifest. Atomic: a failed or
    interrupted build leaves no half-written dataset at ``out_dir``.

    The runs fan out where ``options`` say (default: one after another in this process);
    each finished run is written into the arrays as it arrives, and ``progress`` gets its
    summary and whether it came from ``options.store``. With a store, a build that
    stopped resumes from the runs it kept, and the store's files go once the dataset is
    built. The dataset is the same byte for byte whichever way the runs ran."""
    out = Path(out_dir)
    check_out_dir(out, force)
    specs = plan_runs(plan)
    n_per_run = [round(s.scenario.run_duration_s() * s.scenario.sample_rate_hz) for s in specs]
    offsets = np.concatenate([[0], np.cumsum(n_per_run)]).astype(np.int64)
    total = int(offsets[-1])

    tmp = out.with_name(out.name + ".building")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    start = time.perf_counter()
    try:
        arrays = {
            "signals": _open(tmp / "signals.npy", np.float32, (total, len(SIGNAL_COLUMNS))),
            "truth": _open(tmp / "truth.npy", np.float32, (total, len(TRUTH_COLUMNS))),
            "targets": _open(tmp / "targets.npy", np.float32, (total, 3, 4)),
            "valid": _open(tmp / "valid.npy", np.bool_, (total,)),
            "transient": _open(tmp / "transient.npy", np.bool_, (total,)),
        }
        kept_rows: dict[str, list[np.ndarray]] = {"train": [], "val": []}
        summaries: list[dict] = []

        def arrived(_: int, result: RunResult, resumed: bool) -> None:
            a, b = offsets[result.spec_index], offsets[result.spec_index + 1]
            if b - a != len(result.valid):
                raise RuntimeError(f"run {result.spec_index}: {len(result.valid)} samples, "
                                   f"planned {b - a}")
            arrays["signals"][a:b] = result.signals
            arrays["truth"][a:b] = result.truth
            arrays["targets"][a:b] = result.targets
            arrays["valid"][a:b] = result.valid
            arrays["transient"][a:b] = result.transient
            split = specs[result.spec_index].split
            kept_rows[split].append(np.nonzero(result.kept)[0].astype(np.int64) + a)
            summaries.append(result.summary)
            if progress is not None:
                progress(result.summary, resumed)

        tasks = run_tasks(specs, plan)
        options = options or FanoutOptions()
        # The runs go into the arrays as they come: none is held after that.
        outcome = fan_out(tasks, options, arrived, keep=False)
        if outcome.failures:
            raise BuildFailed(outcome.failures, len(tasks), options.store)
        for arr in arrays.values():
            arr.flush()
        for split, rows in kept_rows.items():
            np.save(tmp / f"{split}_index.npy", np.sort(np.concatenate(rows)))
        np.save(tmp / "run_offsets.npy", offsets)
        manifest = _manifest(plan, summaries, offsets, kept_rows, arrays,
                             time.perf_counter() - start, tmp, specs[0].scenario.sample_rate_hz)
        arrays.clear()  # the memory maps closed before the rename
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if options.store is not None:
        ResultStore(options.store).discard([t.key() for t in tasks])
    return manifest


def check_out_dir(out: Path, force: bool) -> None:
    """The one-line refusal to build over a dataset (or anything) already at ``out``."""
    if out.exists() and any(out.iterdir()) and not force:
        raise HilError(f"{out}: exists and is not empty (use --force to replace it)")


def run_tasks(specs: Sequence[RunSpec], plan: DatasetPlan) -> list[Task]:
    """One :class:`hil.fanout.Task` per planned run."""
    return [Task(spec.scenario.name, simulate_run, (spec, plan), identity=repr((spec, plan)))
            for spec in specs]


def _open(path: Path, dtype: type, shape: tuple[int, ...]) -> np.memmap:
    return np.lib.format.open_memmap(path, mode="w+", dtype=dtype, shape=shape)


def _manifest(plan, summaries, offsets, kept_rows, arrays, build_s, folder,  # type: ignore[no-untyped-def]
              sample_rate_hz) -> dict:
    summaries = sorted(summaries, key=lambda s: s["index"])
    valid = np.asarray(arrays["valid"])
    transient = np.asarray(arrays["transient"])
    counts = {}
    for split, rows in kept_rows.items():
        rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        counts[split] = {
            "runs": sum(1 for s in summaries if s["split"] == split),
            "samples": len(rows),
            "transient": int(transient[rows].sum()),
        }
    kept = counts["train"]["samples"] + counts["val"]["samples"]
    kept_transient = counts["train"]["transient"] + counts["val"]["transient"]
    size = sum(p.stat().st_size for p in folder.iterdir())
    return {
        "format_version": FORMAT_VERSION,
        "plan": plan.as_dict(),
        "sample_rate_hz": sample_rate_hz,
        "signal_columns": list(SIGNAL_COLUMNS),
        "truth_columns": list(TRUTH_COLUMNS),
        "targets": "future 0.5 s mean band power, (mode heave/pitch/roll, band 0-3/3-8/8-15/"
        "15-20 Hz), SI units squared; definition in docs/energy.md",
        "rows": int(offsets[-1]),
        "valid_rows": int(valid.sum()),
        "transient_rows": int(transient.sum()),
        "kept_samples": kept,
        "kept_transient_share": round(kept_transient / max(kept, 1), 4),
        "splits": counts,
        "build_time_s": round(build_s, 1),
        "size_bytes": size,
        "runs": summaries,
    }
