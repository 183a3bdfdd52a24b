"""The closed-loop comparison: passive, skyhook and preview over tracks, speeds, loads and
actuator lags; a table, its JSON and plots.

Passive runs once per track, speed and load (a fixed current does not care about the coil's
lag); skyhook and preview run at every lag. Each row's change is against skyhook at the same
track, speed, load and lag (passive's against skyhook at the first lag).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.fanout import FanoutOptions, Outcome, Task, fan_out
from hil.harness.loop.closed_loop import LoopCase, LoopResult, run_case
from hil.harness.loop.mpc import MPC_CONTROLLERS, NON_CAUSAL
from hil.jsonsafe import json_safe
from hil.sim.mr_damper import MRDamperParams
from hil.sim.scenario import load_scenario

#: The columns of the table, with their headings and formats.
COLUMNS = (
    ("wk_rms_mps2", "Wk RMS m/s²", "{:.3f}"),
    ("vdv_mps175", "VDV m/s^1.75", "{:.2f}"),
    ("obstacle_peak_mean_mps2", "obstacle peak m/s²", "{:.2f}"),
    ("tyre_load_rms_ratio", "tyre load RMS (worst)", "{:.3f}"),
    ("travel_peak_m", "travel peak mm", "{:.0f}"),
    ("travel_limit_hits", "stop hits", "{:d}"),
)


@dataclass(frozen=True)
class Matrix:
    tracks: tuple[str, ...] = ("track_a", "track_b")
    speeds_kmh: tuple[float, ...] = (30.0, 60.0)
    loads_kg: tuple[float, ...] = (3500.0, 5500.0)
    lags_ms: tuple[float, ...] = (20.0, 40.0)
    controllers: tuple[str, ...] = ("passive", "skyhook", "preview")
    delay_ms: float = 0.0
    duration_s: float | None = None
    seed: int | None = None

    def cases(self, damper: MRDamperParams | None = None) -> list[LoopCase]:
        base = damper or MRDamperParams()
        out = []
        for track in self.tracks:
            for speed in self.speeds_kmh:
                for load in self.loads_kg:
                    scenario = load_scenario(track).with_overrides(
                        speed_kmh=speed, total_mass_kg=load, duration_s=self.duration_s,
                        seed=self.seed)
                    for controller in self.controllers:
                        lags = self.lags_ms[:1] if controller == "passive" else self.lags_ms
                        for lag in lags:
                            d = dataclasses.replace(base, lag_s=lag * 1e-3,
                                                    delay_s=self.delay_ms * 1e-3)
                            out.append(LoopCase(scenario, controller, d))
        return out


def run_matrix(cases: Sequence[LoopCase], options: FanoutOptions | None = None, *,
               on_result: Callable[[LoopResult], None] | None = None,
               **run_kwargs: Any) -> Outcome:
    """Run every case where ``options`` say (this process, a local Ray, a cluster); the
    results in case order (None where a case failed twice).

    An ``oracle`` case whose skyhook case (same scenario and dampers) is in the matrix runs
    after it and takes that run as its future, instead of running it again."""
    sky = {_reference_key(c): i for i, c in enumerate(cases)
           if c.controller == "skyhook" and not c.faults}
    tasks = []
    for case in cases:
        j = sky.get(_reference_key(case)) if case.controller == "oracle" else None
        tasks.append(Task(case.label, run_loop_case, (case, run_kwargs),
                          identity=repr((case, sorted(run_kwargs.items()))), needs=j))

    def finished(i: int, value: Any, resumed: bool) -> None:
        if on_result is not None:
            on_result(value)

    return fan_out(tasks, options or FanoutOptions(), finished)


def _reference_key(case: LoopCase) -> tuple[Any, ...]:
    return case.scenario, case.damper


_WORKER_RUNNER = None


def _runner() -> Any:
    from service.config import DaemonConfig
    from service.daemon import open_runner

    return open_runner(DaemonConfig())


def cached_runner() -> Any:
    """The daemon's model runner, loaded once per process (each Ray worker keeps its own)."""
    global _WORKER_RUNNER
    if _WORKER_RUNNER is None:
        _WORKER_RUNNER = _runner()
    return _WORKER_RUNNER


def run_loop_case(case: LoopCase, kwargs: dict[str, Any],
                  reference: LoopResult | None = None) -> LoopResult:
    """One case, wherever it runs; the ECU's cycle history is kept only where the mode
    changed (all the timeline plot draws)."""
    runner = cached_runner() if case.controller == "preview" else None
    result = run_case(case, runner=runner, reference=None if reference is None
                      else reference.record, **kwargs)
    result.history = mode_changes(result.history)
    return result


def mode_changes(history: Sequence[Any]) -> list[Any]:
    """The first and last cycle, and each cycle whose mode differs from the one before."""
    return [h for k, h in enumerate(history)
            if k in (0, len(history) - 1) or h.mode != history[k - 1].mode]


# ------------------------------------------------------------------ report
def group_key(row: dict[str, Any]) -> tuple[Any, ...]:
    return row["track"], row["speed_kmh"], row["load"]


def rows_with_change(results: Iterable[LoopResult]) -> list[dict[str, Any]]:
    """Each result's row, plus ``wk_change_pct``/``peak_change_pct``/``tyre_change_pct``
    against skyhook at the same track, speed, load and lag."""
    rows = [r.row() for r in results]
    sky = {(group_key(r), r["lag_ms"]): r for r in rows if r["controller"] == "skyhook"}
    first_lag = {group_key(r): r["lag_ms"] for r in reversed(rows)
                 if r["controller"] == "skyhook"}
    for row in rows:
        lag = row["lag_ms"] if row["controller"] != "passive" else first_lag.get(group_key(row))
        base = sky.get((group_key(row), lag))
        for key, name in (("wk_rms_mps2", "wk"), ("obstacle_peak_mean_mps2", "peak"),
                          ("tyre_load_rms_ratio", "tyre")):
            row[f"{name}_change_pct"] = (_pct(row[key], base[key]) if base is not None
                                         and row["controller"] != "skyhook" else None)
    return rows


def _pct(value: float, base: float) -> float | None:
    if not (math.isfinite(value) and math.isfinite(base)) or base == 0:
        return None
    return 100.0 * (value - base) / base


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    head = ["track", "km/h", "load", "controller", "lag ms"] + [h for _, h, _ in COLUMNS] + [
        "Wk vs skyhook", "peak vs skyhook", "tyre vs skyhook"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        name = r["controller"]
        cells = [r["track"], f"{r['speed_kmh']:g}", r["load"],
                 f"{name} ({NON_CAUSAL})" if name in MPC_CONTROLLERS else name,
                 "–" if r["controller"] == "passive" else f"{r['lag_ms']:g}"]
        for key, _, fmt in COLUMNS:
            value = r[key]
            if key == "travel_peak_m":
                value = value * 1e3
            cells.append("–" if value is None or (isinstance(value, float)
                                                   and not math.isfinite(value))
                         else fmt.format(value))
        for key in ("wk_change_pct", "peak_change_pct", "tyre_change_pct"):
            v = r.get(key)
            cells.append("" if v is None else f"{v:+.1f} %")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary_lines(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Per track, lag and predictor: how preview did against skyhook, over the speeds and
    loads."""
    out = []
    tracks = sorted({r["track"] for r in rows})
    who_all = ("preview", "oracle", *MPC_CONTROLLERS)
    lags = sorted({r["lag_ms"] for r in rows if r["controller"] in who_all})
    for track, lag, who in itertools.product(tracks, lags, who_all):
        pv = [r for r in rows if r["track"] == track and r["controller"] == who
              and r["lag_ms"] == lag and r["wk_change_pct"] is not None]
        if not pv:
            continue
        wk = [r["wk_change_pct"] for r in pv]
        peak = [r["peak_change_pct"] for r in pv if r["peak_change_pct"] is not None]
        tyre = [r["tyre_change_pct"] for r in pv if r["tyre_change_pct"] is not None]
        label = f"{who} ({NON_CAUSAL})" if who in MPC_CONTROLLERS else who
        out.append(
            f"{track}, lag {lag:g} ms: {label} vs skyhook Wk RMS {min(wk):+.1f} to "
            f"{max(wk):+.1f} % (mean {sum(wk) / len(wk):+.1f} %), obstacle peak "
            + (f"{min(peak):+.1f} to {max(peak):+.1f} %" if peak else "–")
            + ", tyre load " + (f"{min(tyre):+.1f} to {max(tyre):+.1f} %" if tyre else "–")
            + f" over {len(pv)} speed/load cases")
    return out


def save(results: Sequence[LoopResult], out_dir: Path, command: str) -> dict[str, Path]:
    """comparison.md, comparison.json and the plots under ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = rows_with_change(results)
    table = markdown_table(rows)
    summary = summary_lines(rows)
    md = out_dir / "comparison.md"
    md.write_text(f"Made by `{command}`\n\n" + table + "\n\n" + "\n".join(
        f"- {s}" for s in summary) + "\n", encoding="utf-8")
    js = out_dir / "comparison.json"
    js.write_text(json.dumps(json_safe({"command": command, "rows": rows, "summary": summary,
                                        "ecu": [r.ecu for r in results]}), indent=1) + "\n",
                  encoding="utf-8")
    paths = {"table": md, "json": js}
    from hil.harness.loop.plots import plot_comparison, plot_timeline

    paths["plot"] = plot_comparison(rows, out_dir / "comparison.png")
    for track in dict.fromkeys(r.case.scenario.name for r in results):
        # The track's first speed, load and lag: every controller around its first obstacle.
        first = next(r for r in results if r.case.scenario.name == track)
        lag = next((r.case.damper.lag_s for r in results if r.case.scenario.name == track
                    and r.case.controller != "passive"), first.case.damper.lag_s)
        same = [r for r in results if r.case.scenario == first.case.scenario
                and (r.case.controller == "passive" or r.case.damper.lag_s == lag)]
        events = [e.time_s for e in first.record.events if e.axle == "front"]
        if events and len(same) > 1:
            t0 = max(0.0, events[0] - 0.5)
            paths[f"timeline {track}"] = plot_timeline(same, out_dir / f"timeline-{track}.png",
                                                       (t0, t0 + 3.0))
    return paths
