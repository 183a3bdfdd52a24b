"""The harness of the daemon's input-fault tests: seven seconds of Track B sensor traffic,
built once per test module; each case injects its fault into a copy of the frame list and
runs the daemon over it on a :class:`ReplayBus` with a :class:`ManualClock` (deterministic,
about a second per run). What the daemon sent is decoded and read cycle by cycle: PredHeave
(SNA when there is no prediction) and PredStatus (PredValid and the Reason bits).

A test module binds the fixtures with :func:`fixtures`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can
import pytest

from hil.canbus.bus_facts import PREDICTION_MESSAGES, Reason, band_signal
from hil.canbus.codec import Codec, Decoded
from hil.canbus.contract import load_contract
from hil.canbus.drive_frames import sensor_frames
from hil.canbus.factory import kernel_filters
from hil.canbus.replay import ReplayBus
from hil.clock import ManualClock
from service.config import DaemonConfig
from service.daemon import INPUT_MESSAGES, Daemon, open_runner

START_S = 100.0  # timestamp of the first sensor frame
SIM_S = 7.0
RUN_S = SIM_S + 0.1
CYCLE_S = 0.010
FAULT_S = START_S + 3.0  # after the first full window (2.24 s), well before the end
EPS = 1e-6
DATA_END_S = START_S + SIM_S  # no sensor frame from here on; the last cycles go stale

CONTRACT = load_contract()
CODEC = Codec(CONTRACT)
ID = {name: CONTRACT.message(name).frame_id for name in CONTRACT.messages}
HEAVE_SIGNALS = frozenset(band_signal("PredHeave", b) for b in range(4))


# ------------------------------------------------------------------ fixtures and helpers
def make_clean_frames() -> list[can.Message]:
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    record = simulate(load_scenario("track_b").with_overrides(
        speed_kmh=60, total_mass_kg=5500, duration_s=SIM_S))
    return list(sensor_frames(record, CODEC, start_s=START_S))


def make_runner():
    return open_runner(DaemonConfig(interface="virtual"))


def window_of(runner) -> float:
    return runner.features.history_samples / runner.features.sample_rate_hz


@dataclass(frozen=True)
class CycleStatus:
    t: float
    valid: bool
    reasons: frozenset[str]
    heave: Decoded
    counter: int


@dataclass
class Run:
    rc: int
    daemon: Daemon
    bus: ReplayBus
    statuses: list[CycleStatus]  # one per cycle, then the final one
    heartbeats: list[tuple[float, Decoded]]  # (send time, frame)
    sent_by_name: dict[str, int]

    @property
    def cycles(self) -> list[CycleStatus]:
        return self.statuses[:-1]

    def energies(self) -> list[tuple[float, ...]]:
        return [tuple(s.heave.values.get(n, math.nan) for n in sorted(HEAVE_SIGNALS))
                for s in self.cycles]


class SteppedClockBus(ReplayBus):
    """Frames from ``step_at_s`` on carry timestamps ``step_s`` earlier: the realtime clock
    that SocketCAN stamps frames with was stepped back (NTP, chrony)."""

    step_at_s = FAULT_S
    step_s = 0.5

    def recv(self, timeout=None):
        msg = super().recv(timeout)
        if msg is not None and msg.timestamp >= self.step_at_s - EPS:
            msg = clone(msg, timestamp=msg.timestamp - self.step_s)
        return msg


def run_daemon(runner, frames: list[can.Message], *, mutate=None, bus_type=ReplayBus,
               wall_of=lambda clock: clock.now, **config) -> Run:
    """Run the daemon over ``frames``; ``mutate(frames)`` runs after the bus sorted them."""
    cfg = DaemonConfig(interface="virtual", duration_s=RUN_S, status_every_s=0, **config)
    clock = ManualClock(START_S - 0.005)
    # The daemon opens no bus of its own here, so the kernel filters it would ask SocketCAN
    # for are given to the replay bus, which applies them in software.
    filters = kernel_filters(CONTRACT, INPUT_MESSAGES) if cfg.kernel_filters else None
    bus = bus_type(frames, clock, can_filters=filters)
    if mutate is not None:
        mutate(frames)
    daemon = Daemon(cfg, runner, open_bus=lambda: bus, clock=clock, wall=wall_of(clock))
    rc = daemon.run()
    statuses, heartbeats = [], []
    sent_by_name: dict[str, int] = {}
    last_heave: Decoded | None = None
    for msg in bus.sent:
        decoded = CODEC.decode(msg)
        assert isinstance(decoded, Decoded), decoded  # everything the daemon sends decodes
        sent_by_name[decoded.name] = sent_by_name.get(decoded.name, 0) + 1
        if decoded.name == "PredHeave":
            last_heave = decoded
        elif decoded.name == "PredStatus":
            assert last_heave is not None and last_heave.counter == decoded.counter
            reasons = frozenset(r.value for r in Reason if decoded.values[r.value] == 1)
            statuses.append(CycleStatus(msg.timestamp, decoded.values["PredValid"] == 1,
                                        reasons, last_heave, decoded.counter))
        elif decoded.name == "PredHeartbeat":
            heartbeats.append((msg.timestamp, decoded))
    return Run(rc, daemon, bus, statuses, heartbeats, sent_by_name)


def at(frames: list[can.Message], name: str, t_s: float) -> int:
    """Index of message ``name`` stamped ``t_s``."""
    fid = ID[name]
    for i, m in enumerate(frames):
        if m.arbitration_id == fid and abs(m.timestamp - t_s) < EPS:
            return i
    raise LookupError(f"no {name} at {t_s}")


def clone(msg: can.Message, **changes) -> can.Message:
    fields = dict(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                  is_extended_id=msg.is_extended_id, data=bytes(msg.data), dlc=msg.dlc)
    fields.update(changes)
    return can.Message(**fields)


def drop_imu(frames: list[can.Message], t0_s: float, t1_s: float) -> list[can.Message]:
    """Without the ImuAccel/ImuRate frames stamped in [t0, t1)."""
    imu = {ID["ImuAccel"], ID["ImuRate"]}
    return [m for m in frames if not (m.arbitration_id in imu
                                      and t0_s - EPS <= m.timestamp < t1_s - EPS)]


def assert_survived(run: Run) -> None:
    """(a) run returned 0 and every cycle sent its four frames, plus the final four."""
    cycles = run.daemon.predictor.counters.cycles
    assert run.rc == 0
    # One cycle per period (a re-anchored phase may fit one more into the run).
    assert abs(cycles - RUN_S / CYCLE_S) <= 1.5
    for name in (*PREDICTION_MESSAGES, "PredStatus"):
        assert run.sent_by_name[name] == cycles + 1, name
    assert len(run.statuses) == cycles + 1
    # One alive counter per cycle, advancing by one.
    assert all((b.counter - a.counter) % 16 == 1
               for a, b in zip(run.statuses, run.statuses[1:], strict=False))
    # Bus health untouched by input faults.
    assert run.daemon.bus_health.outages == 0
    # PredHeave is SNA exactly when PredValid is 0.
    for s in run.statuses:
        if s.valid:
            assert set(s.heave.values) == HEAVE_SIGNALS and not s.heave.not_available
        else:
            assert s.heave.not_available == HEAVE_SIGNALS and not s.heave.values


def assert_flags_and_recovers(run: Run, fault_s: float, reason: Reason, window_s: float,
                              *, recover_after_s: float | None = None,
                              latched: bool = True) -> None:
    """(b) the first status after ``fault_s`` is invalid with ``reason``; (c) the prediction
    stays invalid until about ``recover_after_s`` (default: one window) after the fault,
    then is valid to the end."""
    recover_after_s = window_s if recover_after_s is None else recover_after_s
    before = [s for s in run.cycles if s.t < fault_s]
    after = [s for s in run.cycles if s.t > fault_s]
    assert before[-1].valid, "the prediction was valid right before the fault"
    first = after[0]
    assert first.t - fault_s <= CYCLE_S + EPS
    assert not first.valid
    assert reason.value in first.reasons
    recovered = next(s for s in after if s.valid)
    dt = recovered.t - fault_s
    assert recover_after_s - 2 * CYCLE_S <= dt <= recover_after_s + 5 * CYCLE_S, dt
    assert not any(s.valid for s in after if s.t < recovered.t)
    assert all(s.valid for s in after if recovered.t <= s.t < DATA_END_S)
    if latched:  # an input fault's reason stays set for (about) one window
        assert all(reason.value in s.reasons for s in after
                   if s.t < fault_s + window_s - CYCLE_S)
    # Not valid much earlier: half a window after the fault it is still invalid.
    assert not next(s for s in after if s.t >= fault_s + 0.5).valid


def assert_one_fault(run: Run, baseline: Run, window_s: float, fault_s: float, reason: Reason,
                     faults: dict[str, int]) -> None:
    """(a)-(d) for one injected input fault: survived, flagged with ``reason`` and recovered,
    counted exactly as ``faults``, and the window restarted once."""
    assert_survived(run)
    assert_flags_and_recovers(run, fault_s, reason, window_s)
    assert run.daemon.predictor.counters.faults == faults
    assert_one_more_restart(run, baseline)


def assert_one_more_restart(run: Run, baseline: Run) -> None:
    """The IMU fault started a new window (once)."""
    restarts = run.daemon.predictor.counters.window_restarts
    assert restarts == baseline.daemon.predictor.counters.window_restarts + 1


def assert_same_predictions(run: Run, baseline: Run) -> None:
    assert [s.valid for s in run.cycles] == [s.valid for s in baseline.cycles]
    assert run.energies() == baseline.energies()


def fixtures():
    """The module-scoped fixtures ``clean_frames``, ``runner``, ``window_s``, ``baseline``:
    ``clean_frames, runner, window_s, baseline = daemon_faults.fixtures()``."""
    def clean_frames():
        return make_clean_frames()

    def runner():
        return make_runner()

    def window_s(runner):
        return window_of(runner)

    def baseline(runner, clean_frames):
        return run_daemon(runner, list(clean_frames))

    module = pytest.fixture(scope="module")
    return module(clean_frames), module(runner), module(window_s), module(baseline)
