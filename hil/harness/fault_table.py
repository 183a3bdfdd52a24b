"""The fault table (``hil bench faults``): each fault of a fixed list injected into a
closed-loop run in lockstep (plant, daemon with the bundled model, ECU in preview), and how
long the daemon took to flag it, the ECU to fall back, and both to come back.

Lockstep makes the figures exact and repeatable: they are the logic's reaction times (the
daemon's 10 ms and the ECU's 5 ms cycles, the checks' own limits), with no scheduling noise.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from hil.canbus.bus_facts import PRED_HEARTBEAT_MESSAGE, PRED_STATUS_MESSAGE, PREDICTION_MESSAGES
from hil.canbus.contract import BusContract, load_contract
from hil.fanout import FanoutOptions, Outcome, Task, fan_out
from hil.faults.spec import parse_faults

if TYPE_CHECKING:
    from hil.sim.scenario import Scenario

#: (name, faults; ``{t}`` is the fault's start in track seconds)
CASES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("IMU accel stream stops 100 ms", ("drop:ImuAccel@{t}+0.1",)),
    ("all inputs stop 100 ms", ("drop:ImuAccel@{t}+0.1", "drop:ImuRate@{t}+0.1",
                                "drop:WheelSpeeds@{t}+0.1")),
    ("wheel speeds stop 300 ms", ("drop:WheelSpeeds@{t}+0.3",)),
    ("IMU at half rate 300 ms", ("slow:ImuAccel=2@{t}+0.3", "slow:ImuRate=2@{t}+0.3")),
    ("wheel speeds at half rate 500 ms", ("slow:WheelSpeeds=2@{t}+0.5",)),
    ("accelerometer stuck 300 ms", ("stick:ImuAccel.AccelX_mps2@{t}+0.3",
                                    "stick:ImuAccel.AccelY_mps2@{t}+0.3",
                                    "stick:ImuAccel.AccelZ_mps2@{t}+0.3")),
    ("IMU stuck 300 ms", ("stick:ImuAccel.AccelX_mps2@{t}+0.3",
                          "stick:ImuAccel.AccelY_mps2@{t}+0.3",
                          "stick:ImuAccel.AccelZ_mps2@{t}+0.3",
                          "stick:ImuRate.RateX_dps@{t}+0.3", "stick:ImuRate.RateY_dps@{t}+0.3",
                          "stick:ImuRate.RateZ_dps@{t}+0.3")),
    ("one IMU axis stuck 300 ms", ("stick:ImuAccel.AccelZ_mps2@{t}+0.3",)),
    ("IMU saturated 20 ms (16 g)", ("stick:ImuAccel.AccelZ_mps2=156.905@{t}+0.02",)),
    ("IMU frames 30 ms late for 200 ms", ("delay:ImuAccel=30ms@{t}+0.2",
                                          "delay:ImuRate=30ms@{t}+0.2")),
    ("IMU frames repeated 20 ms", ("repeat:ImuAccel@{t}+0.02",)),
    ("IMU counter frozen 20 ms", ("freeze-counter:ImuRate@{t}+0.02",)),
    ("IMU CRC corrupt 10 ms", ("corrupt-crc:ImuAccel@{t}+0.01",)),
    ("bus-load burst 4000 frames/s, 1 s", ("burst:0x7E0=4000@{t}+1",)),
    ("predictions stop 200 ms", tuple(f"drop:{m}@{{t}}+0.2" for m in (
        *PREDICTION_MESSAGES, PRED_STATUS_MESSAGE, PRED_HEARTBEAT_MESSAGE))),
    ("prediction CRC corrupt 10 ms", ("corrupt-crc:PredHeave@{t}+0.01",)),
    ("prediction counter frozen 50 ms", ("freeze-counter:PredStatus@{t}+0.05",)),
    ("prediction frames replayed 50 ms", ("repeat:PredHeave@{t}+0.05",)),
    ("PredValid forced 0, 200 ms", ("stick:PredStatus.PredValid=0@{t}+0.2",)),
)


@dataclass(frozen=True)
class FaultRow:
    name: str
    faults: tuple[str, ...]
    frames: int  # frames dropped, changed or added by the injector
    detected_ms: float | None
    reasons: tuple[str, ...]
    ecu_fallback_ms: float | None
    ecu_mode: str | None
    recovered_ms: float | None  # after the fault's last action
    ecu_recovered_ms: float | None
    daemon_missed: int  # deadlines (lockstep: 0 unless the loop is broken)
    daemon_faults: dict[str, int]  # input faults counted, by kind
    ecu_faults: dict[str, int]

    def as_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)


def case_faults(faults: tuple[str, ...], at_s: float, contract: BusContract):  # type: ignore[no-untyped-def]
    texts = [f.format(t=at_s) for f in faults]
    return tuple(s for text in texts for s in parse_faults(text, contract))


def selected(only: str | None) -> list[tuple[str, tuple[str, ...]]]:
    """The cases whose name contains ``only`` (any case), or all."""
    return [(name, faults) for name, faults in CASES
            if only is None or only.lower() in name.lower()]


def run_table(*, at_s: float = 1.0, duration_s: float = 5.0, only: str | None = None,
              options: FanoutOptions | None = None,
              progress: Callable[[FaultRow], None] | None = None) -> Outcome:
    """Every selected case, each a :mod:`hil.fanout` task run where ``options`` say (this
    process, a local Ray, a cluster); the rows in case order (None where a case failed
    twice), ``progress`` called with each as it arrives."""
    from hil.sim.scenario import load_scenario

    scenario = load_scenario("track_a").with_overrides(speed_kmh=60, total_mass_kg=5500,
                                                       duration_s=duration_s)
    tasks = [Task(name, run_fault_case, (name, faults, at_s, scenario),
                  identity=repr((name, faults, at_s, scenario)))
             for name, faults in selected(only)]

    def arrived(i: int, row: FaultRow, resumed: bool) -> None:
        if progress is not None:
            progress(row)

    return fan_out(tasks, options or FanoutOptions(), arrived)


_WORKER: dict[str, Any] = {}  # this process's model runner and contract, loaded once


def run_fault_case(name: str, faults: tuple[str, ...], at_s: float, scenario: Scenario
                   ) -> FaultRow:
    """One case: its faults at ``at_s`` into a lockstep run of ``scenario`` with preview
    (the bundled model), wherever it runs."""
    from hil.harness.loop.closed_loop import LoopCase, run_case
    from hil.model.bundled import default_model_card
    from hil.model.runner import ModelRunner
    from hil.sim.mr_damper import MRDamperParams

    if not _WORKER:
        _WORKER.update(contract=load_contract(), runner=ModelRunner(default_model_card()))
    contract = _WORKER["contract"]
    specs = case_faults(faults, at_s, contract)
    run = run_case(LoopCase(scenario, "preview", MRDamperParams(), specs),
                   runner=_WORKER["runner"], contract=contract)
    merged = _merge(run.fault_outcomes)
    # Frames faulted: per message, the fault that touched most (several sticks of one
    # message change the same frames).
    by_id: dict[int, int] = {}
    for spec in specs:
        by_id[spec.frame_id] = max(by_id.get(spec.frame_id, 0),
                                   run.injected.get(spec.text, 0))
    d = run.daemon or {}
    return FaultRow(
        name, tuple(f.format(t=at_s) for f in faults), sum(by_id.values()),
        _ms(merged["detected"]), merged["reasons"], _ms(merged["fallback"]),
        merged["mode"], _ms(merged["recovered"]), _ms(merged["ecu_recovered"]),
        int(d.get("missed_deadlines", 0)), dict(d.get("input_faults", {})),
        dict(run.ecu.get("input_faults", {})))


def _merge(outcomes):  # type: ignore[no-untyped-def]
    """One case's faults as one: the earliest flag and fallback, the latest recovery (None
    when one of them never came back)."""
    def last(values):  # type: ignore[no-untyped-def]
        return None if not values or None in values else max(values)

    flagged = [o for o in outcomes if o.detected_after_s is not None]
    earliest = min(flagged, key=lambda o: o.detected_after_s) if flagged else None
    fell = [o for o in outcomes if o.ecu_fallback_after_s is not None]
    fell_first = min(fell, key=lambda o: o.ecu_fallback_after_s) if fell else None
    return {
        "detected": earliest.detected_after_s if earliest else None,
        "reasons": earliest.reasons if earliest else (),
        "fallback": fell_first.ecu_fallback_after_s if fell_first else None,
        "mode": fell_first.ecu_mode if fell_first else None,
        "recovered": last([o.recovered_after_s for o in flagged]),
        "ecu_recovered": last([o.ecu_recovered_after_s for o in fell]),
    }


def _ms(value: float | None) -> float | None:
    return None if value is None else round(value * 1e3, 1)


def markdown(rows: list[FaultRow]) -> str:
    def cell(value: float | None) -> str:
        return "—" if value is None else f"{value:g}"

    lines = ["| fault | frames faulted | daemon flags after (ms) | reason | ECU falls back "
             "after (ms) | to | prediction back after (ms) | ECU in preview again after "
             "(ms) | input faults counted |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        counted = ", ".join(f"{k} {v}" for k, v in sorted({**r.daemon_faults}.items())) or "—"
        ecu = ", ".join(f"{k} {v}" for k, v in sorted(r.ecu_faults.items()))
        if ecu:
            counted += f"; ECU: {ecu}"
        lines.append(f"| {r.name} | {r.frames} | {cell(r.detected_ms)} | "
                     f"{', '.join(r.reasons) or '—'} | {cell(r.ecu_fallback_ms)} | "
                     f"{r.ecu_mode or '—'} | {cell(r.recovered_ms)} | "
                     f"{cell(r.ecu_recovered_ms)} | {counted} |")
    return "\n".join(lines)
