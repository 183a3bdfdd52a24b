"""The ECU's control parameters, chosen on development roads only.

Two stages, each a grid of ``[ecu.control]`` overrides run in the lockstep closed loop over
the development cases (:data:`DEV_ROADS` x :data:`DEV_SPEEDS_KMH`, one load, one coil lag):

1. **skyhook**: its coefficient, hybrid (groundhook) share and stop guard, each candidate
   against the shipped skyhook of before this sweep (:data:`REFERENCE`);
2. **preview**, the event law fed by the ``oracle`` (the true future energies of the stage's
   winning skyhook run of the same case): what a perfect prediction adds on top of that
   skyhook;
3. **axle** (run on its own, :func:`axle_sweep`, on top of the first two stages' winners as
   recorded): the axle law — the event law plus the wheelbase preview of the rear corners
   (:mod:`sim_ecu.axle`) — fed by the oracle, against the same skyhook.

Each stage keeps the candidate with the lowest mean Wk-RMS change whose dynamic tyre load
(the mean of the cases' worst corners) is no more than 2 % above its reference and whose
stop hits are no more than its reference's. The test tracks (``track_a``, ``track_b``) and
their seeds are never run here; ``tests/test_loop_sweep.py`` checks that, and that the
shipped defaults are this sweep's winners.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.errors import HilError
from hil.harness.loop.closed_loop import LoopCase, LoopResult, run_case
from hil.jsonsafe import json_safe
from hil.sim.mr_damper import MRDamperParams
from hil.sim.scenario import load_scenario
from sim_ecu.config import EcuConfig

DEV_ROADS = ("dev_rough", "dev_proving")
DEV_SPEEDS_KMH = (25.0, 50.0)
DEV_LOAD_KG = 4500.0
DEV_LAG_MS = 30.0
#: The skyhook every stage-1 candidate is measured against: the defaults before this sweep.
REFERENCE = {"skyhook_ns_per_m": 5000.0, "groundhook_share": 0.0, "stop_guard_m": 0.0}
TYRE_SLACK = 0.02

SKYHOOK_GRID = {"skyhook_ns_per_m": (5000.0, 10000.0, 15000.0),
                "groundhook_share": (0.0, 0.3, 0.5),
                "stop_guard_m": (0.0, 0.05)}
#: Stage 2 runs on top of stage 1's winner; the event law's sky coefficient is that skyhook's.
PREVIEW_GRID = {"event_current_a": (0.0, 0.5),
                "event_guard_m": (0.0, 0.04, 0.08),
                "event_on_db": (3.0, 6.0)}
EVENT_SPAN_DB = 12.0  # event_full_db = event_on_db + this
#: Stage 3, the axle law on top of stages 1 and 2's winners: the rear guard from the front's
#: travel (linear, or the energy guard with a mass) and the pit hold.
AXLE_GRID = {"axle_guard_m": (0.05, 0.08),
             "axle_mass_kg": (0.0, 1200.0),
             "axle_extend_a": (0.0, 2.0)}
#: ... at these (exploratory development runs, docs/ecu.md).
AXLE_FIXED = {"axle_lead_s": 0.08, "axle_extend_m": 0.01, "axle_extend_mps": 0.8}


def dev_cases() -> list[LoopCase]:
    damper = dataclasses.replace(MRDamperParams(), lag_s=DEV_LAG_MS * 1e-3)
    return [LoopCase(load_scenario(road).with_overrides(speed_kmh=v, total_mass_kg=DEV_LOAD_KG),
                     "skyhook", damper)
            for road in DEV_ROADS for v in DEV_SPEEDS_KMH]


def grid(axes: dict[str, Sequence[float]]) -> list[dict[str, float]]:
    names = list(axes)
    return [dict(zip(names, values, strict=True)) for values in itertools.product(*axes.values())]


def ecu_config(control: dict[str, Any]) -> EcuConfig:
    return EcuConfig().with_overrides({f"control.{k}": v for k, v in control.items()})


@dataclass
class Scored:
    control: dict[str, Any]
    rows: list[dict[str, Any]]  # one per development case
    wk_change_pct: float  # mean over the cases, against the stage's reference
    tyre_change_pct: float
    stop_hits: int
    feasible: bool

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def score(control: dict[str, Any], rows: list[dict[str, Any]],
          reference: list[dict[str, Any]]) -> Scored:
    still = [i for i, b in enumerate(reference) if not b["wk_rms_mps2"] > 0]
    if still:
        raise HilError(f"development case {still[0]}: its reference ride has no Wk RMS "
                       f"({reference[still[0]]['wk_rms_mps2']}); a cut this short leaves "
                       "nothing to score: run more of the road")
    wk = [r["wk_rms_mps2"] / b["wk_rms_mps2"] - 1 for r, b in zip(rows, reference, strict=True)]
    tyre = (sum(r["tyre_load_rms_ratio"] for r in rows)
            / sum(b["tyre_load_rms_ratio"] for b in reference) - 1)
    hits = sum(r["travel_limit_hits"] for r in rows)
    ok = tyre <= TYRE_SLACK and hits <= sum(b["travel_limit_hits"] for b in reference)
    return Scored(control, rows, 100 * sum(wk) / len(wk), 100 * tyre, hits, ok)


def best(scored: Iterable[Scored]) -> Scored:
    pool = list(scored)
    feasible = [s for s in pool if s.feasible] or pool
    return min(feasible, key=lambda s: s.wk_change_pct)


def run_all(work: list[tuple[LoopCase, EcuConfig, Any]], jobs: int = 1,
            progress: Callable[[int], None] | None = None) -> list[LoopResult]:
    """Each (case, ECU config, oracle reference or None) in the lockstep loop, in order
    (``jobs`` above 1: on a local Ray, hil.fanout)."""
    from hil.fanout import FanoutOptions, Task, fan_out

    tasks = [Task(case.label, _run_one, (case, cfg, ref)) for case, cfg, ref in work]
    outcome = fan_out(tasks, FanoutOptions(jobs=jobs),
                      None if progress is None else lambda i, v, resumed: progress(1))
    outcome.raise_failures("the sweep")
    return outcome.values


def _run_one(case: LoopCase, cfg: EcuConfig, reference: Any) -> LoopResult:
    result = run_case(case, ecu_config=cfg, reference=reference)
    result.history = []
    return result


def sweep(jobs: int = 1, progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Both stages; returns what ``save`` writes (the winners under ``chosen``)."""
    cases = dev_cases()
    sky_grid = grid(SKYHOOK_GRID)
    work = [(c, ecu_config(REFERENCE), None) for c in cases]
    work += [(c, ecu_config(g), None) for g in sky_grid for c in cases]
    results = run_all(work, jobs, progress)
    n = len(cases)
    reference = [r.row() for r in results[:n]]
    stage1 = [score(g, [r.row() for r in results[n * (k + 1):n * (k + 2)]], reference)
              for k, g in enumerate(sky_grid)]
    sky = best(stage1)
    sky_index = sky_grid.index(sky.control)
    sky_runs = results[n * (sky_index + 1):n * (sky_index + 2)]

    base = {**sky.control, "preview_law": "event",
            "event_sky_ns_per_m": sky.control["skyhook_ns_per_m"]}
    pv_grid = [{**base, **g, "event_full_db": g["event_on_db"] + EVENT_SPAN_DB}
               for g in grid(PREVIEW_GRID)]
    work = [(dataclasses.replace(c, controller="oracle"), ecu_config(g), r.record)
            for g in pv_grid for c, r in zip(cases, sky_runs, strict=True)]
    results = run_all(work, jobs, progress)
    stage2 = [score(g, [r.row() for r in results[n * k:n * (k + 1)]], sky.rows)
              for k, g in enumerate(pv_grid)]
    pv = best(stage2)
    return {"cases": [c.label for c in cases], "reference": REFERENCE,
            "reference_rows": reference,
            "skyhook": [s.as_dict() for s in stage1], "preview": [s.as_dict() for s in stage2],
            "chosen": {"skyhook": sky.control, "preview": pv.control}}


def axle_sweep(chosen: dict[str, dict[str, Any]], jobs: int = 1,
               progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Stage 3 on top of ``chosen`` (stages 1 and 2's winners): the chosen skyhook's runs
    again (the oracle's future and the reference), then each axle candidate with the
    oracle. Returns the stage's rows and winner (``axle``, ``chosen_axle``)."""
    cases = dev_cases()
    sky_runs = run_all([(c, ecu_config(chosen["skyhook"]), None) for c in cases], jobs,
                       progress)
    sky_rows = [r.row() for r in sky_runs]
    base = {**chosen["skyhook"], **chosen["preview"], "preview_law": "axle", **AXLE_FIXED}
    ax_grid = [{**base, **g} for g in grid(AXLE_GRID)]
    work = [(dataclasses.replace(c, controller="oracle"), ecu_config(g), r.record)
            for g in ax_grid for c, r in zip(cases, sky_runs, strict=True)]
    results = run_all(work, jobs, progress)
    n = len(cases)
    stage3 = [score(g, [r.row() for r in results[n * k:n * (k + 1)]], sky_rows)
              for k, g in enumerate(ax_grid)]
    return {"axle": [s.as_dict() for s in stage3], "chosen_axle": best(stage3).control}


def with_axle(result: dict[str, Any], axle: dict[str, Any]) -> dict[str, Any]:
    """``result`` (stages 1 and 2) with stage 3 added."""
    return {**result, "axle": axle["axle"],
            "chosen": {**result["chosen"], "axle": axle["chosen_axle"]}}


def markdown(result: dict[str, Any]) -> str:
    lines = []
    stages = [("skyhook", "the skyhook before this sweep"), ("preview", "the chosen skyhook")]
    if "axle" in result:
        stages.append(("axle", "the chosen skyhook"))
    for stage, against in stages:
        keys = [k for k in result[stage][0]["control"] if k not in ("preview_law",)]
        if stage == "axle":  # only what the stage varies
            keys = [k for k in keys if k in AXLE_GRID]
        lines += [f"Stage {stage} (changes against {against}; mean over the "
                  f"{len(result['cases'])} development cases):", "",
                  "| " + " | ".join(keys) + " | Wk RMS | tyre load | stop hits | ok |",
                  "|" + "---|" * (len(keys) + 4)]
        chosen = result["chosen"][stage]
        for s in sorted(result[stage], key=lambda s: s["wk_change_pct"]):
            mark = " **chosen**" if s["control"] == chosen else ""
            lines.append("| " + " | ".join(f"{s['control'][k]:g}" for k in keys)
                         + f" | {s['wk_change_pct']:+.1f} % | {s['tyre_change_pct']:+.1f} % | "
                         f"{s['stop_hits']} | {'yes' if s['feasible'] else 'no'}{mark} |")
        lines.append("")
    return "\n".join(lines)


def save(result: dict[str, Any], out_dir: Path) -> dict[str, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    js = out_dir / "sweep.json"
    js.write_text(json.dumps(json_safe(result), indent=1) + "\n", encoding="utf-8")
    md = out_dir / "sweep.md"
    md.write_text(markdown(result), encoding="utf-8")
    return {"json": js, "table": md}
