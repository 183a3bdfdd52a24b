"""The ECU's control parameters searched with Ray Tune, on the development roads only.

Two stages, as in the grid sweep (:mod:`hil.harness.loop.sweep`), with a random search in
continuous ranges instead of a grid:

1. **skyhook**, the bar preview must beat: its coefficient, hybrid share and stop guard,
   scored against the shipped skyhook;
2. **preview**, the event law on top of stage 1's skyhook, fed by the ``oracle`` (the true
   future energies; the skyhook runs of stage 1's winner are its future) or by the model
   (``predictor="model"``), scored against that skyhook.

A trial is one set of parameters run over every development case. Its objective is the mean
Wk-RMS change (%) against the stage's reference, where the worst-corner tyre load may rise by
no more than 2 % and the stop hits may not rise; a trial that breaks a constraint scores 100
more than its Wk change, so any feasible trial beats it. Each stage's first trial is the
shipped defaults, so the search reports at least what they give. The test tracks and their
seeds are never run (:func:`check_development`).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.errors import HilError
from hil.harness.loop.closed_loop import LoopCase, LoopResult
from hil.harness.loop.sweep import TYRE_SLACK, dev_cases, ecu_config, score
from hil.jsonsafe import json_safe
from hil.sim.scenario import which_test_track
from sim_ecu.control import ControlConfig

INFEASIBLE_PENALTY_PCT = 100.0
STAGES = ("skyhook", "preview")
PREDICTORS = ("oracle", "model")

#: The ranges searched, per stage: (low, high) of a uniform draw.
SKYHOOK_SPACE = {"skyhook_ns_per_m": (3000.0, 20000.0),
                 "groundhook_share": (0.0, 0.7),
                 "stop_guard_m": (0.0, 0.08)}
PREVIEW_SPACE = {"event_on_db": (0.0, 9.0),
                 "event_span_db": (6.0, 20.0),  # event_full_db = event_on_db + this
                 "event_current_a": (0.0, 0.8),
                 "event_guard_m": (0.0, 0.1),
                 "event_soften": (0.0, 0.5),
                 "event_hold_s": (0.1, 0.6)}


def check_development(cases: Sequence[LoopCase]) -> None:
    """Refuse any case on a test track: by name, by seed, or by its road and obstacles."""
    for case in cases:
        if (track := which_test_track(case.scenario)) is not None:
            raise HilError(f"hil tune: {case.label} is test track {track} (or shares its "
                           "seed or road); tuning runs on development roads only")


def development_cases(duration_s: float | None = None) -> list[LoopCase]:
    cases = dev_cases()
    if duration_s is not None:
        cases = [dataclasses.replace(c, scenario=c.scenario.with_overrides(
            duration_s=duration_s)) for c in cases]
    check_development(cases)
    return cases


def defaults(stage: str) -> dict[str, float]:
    """The shipped values of a stage's searched parameters (a trial's config)."""
    c = ControlConfig()
    if stage == "skyhook":
        return {k: float(getattr(c, k)) for k in SKYHOOK_SPACE}
    point = {k: float(getattr(c, k)) for k in PREVIEW_SPACE if k != "event_span_db"}
    point["event_span_db"] = float(c.event_full_db - c.event_on_db)
    return point


def control_of(stage: str, config: dict[str, float], base: dict[str, Any]) -> dict[str, Any]:
    """The ``[ecu.control]`` overrides a trial's config stands for, on top of ``base``."""
    if stage == "skyhook":
        return {**base, **{k: float(config[k]) for k in SKYHOOK_SPACE}}
    out = {**base, "preview_law": "event",
           "event_sky_ns_per_m": float(base.get("skyhook_ns_per_m",
                                                ControlConfig().skyhook_ns_per_m))}
    for k in PREVIEW_SPACE:
        if k != "event_span_db":
            out[k] = float(config[k])
    out["event_full_db"] = out["event_on_db"] + float(config["event_span_db"])
    return out


def objective(scored: Any) -> float:
    return scored.wk_change_pct + (0.0 if scored.feasible else INFEASIBLE_PENALTY_PCT)


@dataclass
class Stage:
    """What one stage's trials share: the cases, their controller, the reference rows, the
    oracle's futures (one record per case, or None) and the base control. Where the
    reference rows are this stage's own controller run with ``reference_control``, a trial
    of that control takes them instead of running the cases again (the runs are
    deterministic: the same rows to the bit)."""

    name: str
    cases: list[LoopCase]
    controller: str
    reference_rows: list[dict[str, Any]]
    futures: list[Any] | None
    base: dict[str, Any] = field(default_factory=dict)
    reference_control: dict[str, Any] | None = None


def run_trial(stage: Stage, control: dict[str, Any]) -> dict[str, Any]:
    """Every case with this control; the scores Tune reports."""
    from hil.harness.loop.closed_loop import run_case
    from hil.harness.loop.compare import cached_runner

    if stage.reference_control is not None and control == stage.reference_control:
        rows = [dict(r) for r in stage.reference_rows]
    else:
        cfg = ecu_config(control)
        runner = cached_runner() if stage.controller == "preview" else None
        rows = []
        for k, case in enumerate(stage.cases):
            case = dataclasses.replace(case, controller=stage.controller)
            future = None if stage.futures is None else stage.futures[k]
            rows.append(run_case(case, ecu_config=cfg, runner=runner, reference=future).row())
    s = score(control, rows, stage.reference_rows)
    return {"objective": objective(s), "wk_change_pct": s.wk_change_pct,
            "tyre_change_pct": s.tyre_change_pct, "stop_hits": s.stop_hits,
            "feasible": s.feasible, "rows": rows}


def _trainable(config: dict[str, float], stage: Stage) -> None:
    from ray import tune

    control = control_of(stage.name, config, stage.base)
    result = run_trial(stage, control)
    tune.report({**{k: v for k, v in result.items() if k != "rows"},
                 "rows_json": json.dumps(json_safe(result["rows"]))})


def search(stage: Stage, *, trials: int, minutes: float | None, seed: int,
           storage: Path, on_trial: Callable[[dict[str, Any]], None] | None = None
           ) -> list[dict[str, Any]]:
    """Ray Tune's random search over the stage's space, the shipped defaults first; every
    finished trial as {config, control, scores, rows}, best first."""
    import os

    # Tune's own progress tables and hints: the caller shows a bar, and tune.md says more.
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    from ray import tune
    from ray.tune.search.basic_variant import BasicVariantGenerator

    space = SKYHOOK_SPACE if stage.name == "skyhook" else PREVIEW_SPACE
    callbacks = [_progress(on_trial)] if on_trial is not None else []
    tuner = tune.Tuner(
        tune.with_resources(tune.with_parameters(_trainable, stage=stage), {"cpu": 1}),
        param_space={k: tune.uniform(lo, hi) for k, (lo, hi) in space.items()},
        tune_config=tune.TuneConfig(
            # One process per worker for all its trials, not a new one per trial.
            metric="objective", mode="min", num_samples=trials, reuse_actors=True,
            time_budget_s=None if minutes is None else minutes * 60.0,
            search_alg=BasicVariantGenerator(points_to_evaluate=[defaults(stage.name)],
                                             random_state=seed)),
        run_config=tune.RunConfig(name=f"tune-{stage.name}", storage_path=str(storage.resolve()),
                                  verbose=0, callbacks=callbacks),
    )
    grid = tuner.fit()
    out = []
    for result in grid:
        if result.error is not None or not result.metrics or "objective" not in result.metrics:
            continue
        m = result.metrics
        config = {k: float(result.config[k]) for k in space}
        out.append({"config": config, "control": control_of(stage.name, config, stage.base),
                    "objective": m["objective"], "wk_change_pct": m["wk_change_pct"],
                    "tyre_change_pct": m["tyre_change_pct"], "stop_hits": m["stop_hits"],
                    "feasible": m["feasible"], "rows": json.loads(m["rows_json"])})
    if not out:
        raise HilError(f"hil tune: no {stage.name} trial finished (see {storage})")
    return sorted(out, key=lambda t: t["objective"])


def _progress(on_trial: Callable[[dict[str, Any]], None]) -> Any:
    """A Tune callback handing each finished trial's last result to ``on_trial`` (made
    here: Ray is imported only when a search runs)."""
    from ray.tune import Callback

    class Progress(Callback):
        def on_trial_complete(self, iteration, trials, trial, **info):  # type: ignore[no-untyped-def]
            on_trial(dict(trial.last_result or {}))

    return Progress()


@dataclass
class TuneResult:
    cases: list[str]
    predictor: str
    stages: dict[str, list[dict[str, Any]]]  # trials, best first
    chosen: dict[str, Any]  # the [ecu.control] overrides found
    #: The shipped defaults' scores beside the found ones, all against the shipped skyhook.
    shipped: dict[str, Any]
    wall_s: float

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def tune_ecu(*, stages: Sequence[str] = STAGES, trials: int = 12, minutes: float | None = None,
             predictor: str = "oracle", seed: int = 0, duration_s: float | None = None,
             out: Path, on_trial: Callable[[dict[str, Any]], None] | None = None,
             ) -> TuneResult:
    """Both stages (or the ones named) on a Ray runtime the caller has connected."""
    import ray

    from hil.harness.loop.compare import run_loop_case

    if predictor not in PREDICTORS:
        raise HilError(f"hil tune: --predictor must be one of {', '.join(PREDICTORS)}")
    start = time.perf_counter()
    cases = development_cases(duration_s)
    shipped_sky = {k: getattr(ControlConfig(), k) for k in SKYHOOK_SPACE}
    run = ray.remote(num_cpus=1)(run_loop_case)

    def skyhook_runs(control: dict[str, Any]) -> list[LoopResult]:
        cfg = ecu_config(control)
        return ray.get([run.remote(dataclasses.replace(c, controller="skyhook"),
                                   {"ecu_config": cfg}) for c in cases])

    shipped_runs = skyhook_runs(shipped_sky)
    shipped_rows = [r.row() for r in shipped_runs]
    found: dict[str, list[dict[str, Any]]] = {}
    chosen: dict[str, Any] = dict(shipped_sky)
    bar_runs = shipped_runs
    if "skyhook" in stages:
        stage = Stage("skyhook", cases, "skyhook", shipped_rows, None,
                      reference_control=dict(shipped_sky))
        found["skyhook"] = search(stage, trials=trials, minutes=minutes, seed=seed,
                                  storage=out / "ray", on_trial=on_trial)
        chosen = dict(found["skyhook"][0]["control"])
        if chosen != shipped_sky:
            bar_runs = skyhook_runs(chosen)
    shipped: dict[str, Any] = {"shipped skyhook": _scores(score(shipped_sky, shipped_rows,
                                                                shipped_rows))}
    if "skyhook" in found:
        shipped["found skyhook"] = _strip(found["skyhook"][0])
    if "preview" in stages:
        controller = "oracle" if predictor == "oracle" else "preview"
        futures = [r.record for r in bar_runs] if controller == "oracle" else None
        bar_rows = [r.row() for r in bar_runs]
        stage = Stage("preview", cases, controller, bar_rows, futures, base=dict(chosen))
        found["preview"] = search(stage, trials=trials, minutes=minutes, seed=seed + 1,
                                  storage=out / "ray", on_trial=on_trial)
        chosen = dict(found["preview"][0]["control"])
        # The shipped preview on the shipped skyhook, against the shipped skyhook: the
        # pair the found pair is compared with.
        shipped_stage = Stage("preview", cases, controller, shipped_rows,
                              [r.record for r in shipped_runs] if futures is not None else None,
                              base=dict(shipped_sky))
        control = control_of("preview", defaults("preview"), shipped_sky)
        # The found pair (its oracle's future is the found skyhook's run, as in its search).
        found_stage = dataclasses.replace(shipped_stage, futures=futures, base=dict(chosen))
        trial = ray.remote(num_cpus=1)(run_trial)
        pair = ray.get([trial.remote(shipped_stage, control),
                        trial.remote(found_stage, chosen)])
        shipped[f"shipped preview ({predictor})"] = _strip(pair[0])
        shipped[f"found skyhook and preview ({predictor})"] = _strip(pair[1])
    return TuneResult([c.label for c in cases], predictor, found, _control_only(chosen),
                      shipped, time.perf_counter() - start)


def _scores(s: Any) -> dict[str, Any]:
    return {"objective": objective(s), "wk_change_pct": s.wk_change_pct,
            "tyre_change_pct": s.tyre_change_pct, "stop_hits": s.stop_hits,
            "feasible": s.feasible}


def _strip(result: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in result.items() if k not in ("rows", "config", "control")}


def _control_only(control: dict[str, Any]) -> dict[str, Any]:
    known = {f.name for f in dataclasses.fields(ControlConfig)}
    return {k: v for k, v in control.items() if k in known}


# ------------------------------------------------------------------ output
def ecu_toml(result: TuneResult, command: str) -> str:
    """The found parameters as an ECU configuration (``hil ecu --config``, ``hil loop
    --ecu-config``): only the keys the search set; the rest stay at their defaults."""
    lines = [f"# Found by `{command}` on the development roads",
             f"# (predictor {result.predictor}):", *[f"#   {c}" for c in result.cases],
             "# Only the searched keys; every other key keeps its default (configs/ecu.toml).",
             "[ecu.control]"]
    for key, value in result.chosen.items():
        lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(round(float(value), 6))
    return json.dumps(str(value))  # a TOML basic string


def markdown(result: TuneResult, top: int = 10) -> str:
    lines = []
    for stage, trials in result.stages.items():
        keys = list(trials[0]["config"])
        against = "the shipped skyhook" if stage == "skyhook" else "stage 1's skyhook"
        lines += [f"Stage {stage}: {len(trials)} trials, the best {min(top, len(trials))} "
                  f"(changes against {against}, mean over {len(result.cases)} development "
                  f"cases; tyre load may rise {TYRE_SLACK:.0%}, stop hits may not):", "",
                  "| " + " | ".join(keys) + " | objective | Wk RMS | tyre load | stop hits | "
                  "ok |", "|" + "---|" * (len(keys) + 5)]
        for t in trials[:top]:
            lines.append("| " + " | ".join(f"{t['config'][k]:.3g}" for k in keys)
                         + f" | {t['objective']:+.2f} | {t['wk_change_pct']:+.2f} % | "
                         f"{t['tyre_change_pct']:+.2f} % | {t['stop_hits']} | "
                         f"{'yes' if t['feasible'] else 'no'} |")
        lines.append("")
    lines.append("The shipped defaults beside what was found (against the shipped skyhook):")
    lines.append("")
    for name, s in result.shipped.items():
        lines.append(f"- {name}: Wk RMS {s['wk_change_pct']:+.2f} %, tyre load "
                     f"{s['tyre_change_pct']:+.2f} %, stop hits {s['stop_hits']}")
    return "\n".join(lines) + "\n"


def save(result: TuneResult, out: Path, command: str) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "tune.json", "table": out / "tune.md", "config": out / "ecu.toml"}
    paths["json"].write_text(json.dumps(json_safe({"command": command, **result.as_dict()}),
                                        indent=1) + "\n", encoding="utf-8")
    paths["table"].write_text(f"Made by `{command}`\n\n" + markdown(result), encoding="utf-8")
    paths["config"].write_text(ecu_toml(result, command), encoding="utf-8")
    return paths
