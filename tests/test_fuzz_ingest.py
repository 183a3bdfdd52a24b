"""Fuzzing the bus input path: codec, receiver, the daemon's ingest and its control cycle.

Hypothesis draws lists of frame recipes (tests/fuzz_frames.py): random 11- and 29-bit ids,
contract ids with random payloads, every DLC 0..8 and wrong DLC fields, CAN FD frames up to
64 bytes, error and remote frames, genuine input frames (the codec's own encoder and E2E
protection) then mutated: bits flipped under the CRC, counters replayed or jumped, raw values
beyond the sensors' range or at SNA, timestamps far in the past or future, zero, negative,
NaN or infinite. Each frame is judged by the oracle from the contract's rules before it goes
in, and the tests check, frame by frame and cycle by cycle:

* nothing raises; each frame is stored, or counted once as a reject/fault of the kind the
  oracle says (so the counts by kind equal the oracle's, and their sum the frames in); a
  Rejected's detail is one line; a Decoded's values are finite and complete;
* every cycle's output is a consistent CycleOutput (energies finite and in range or None,
  PredValid only without an invalidating reason, an input fault invalidates the first cycle
  after it); no cycle takes more than :data:`STALL_S` (a gross stall detector);
* the store's fault list is drained by every take, its rings never grow, and retained memory
  (tracemalloc) does not grow with the number of frames.

At least :data:`MIN_FRAMES` hostile frames per run (about 114,000, with 106,000 genuine
ones around them), asserted by the last test with the list of what was made and what became
of it; atheris adds a coverage-guided run where it is installed. Derandomized (the same
frames every run), ``deadline=None``; the bulk tests do not shrink (see :data:`BULK`).

Timing: the automatic garbage collector is paused while an example runs and collected
between examples, as the daemon's loop does (hil.slackgc); BLAS runs on one thread (see
:func:`one_blas_thread`); and a call over :data:`STALL_S` counts as a stall only if the
process had the CPU for at least half of it, so a loaded CI machine does not fail it.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import re
import struct
import subprocess
import sys
import time
import tracemalloc
from collections import Counter
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from hil.canbus import e2e
from hil.canbus.bus_facts import DB_MAX, DB_MIN
from hil.canbus.codec import Codec, Decoded, Rejected, RejectKind
from hil.canbus.contract import load_contract
from hil.canbus.receiver import FrameReceiver
from hil.clock import ManualClock
from hil.node.inputs import OUT_OF_ORDER, RING_OVERFLOW, InputListener, InputStore
from service.config import DaemonConfig
from service.daemon import Daemon, open_runner
from service.predictor import _FAULT_REASON as FAULT_REASON
from service.predictor import INVALIDATING, CycleOutput, Predictor
from tests.fuzz_frames import (
    CONTRACT,
    FOREIGN,
    INPUTS,
    OK,
    OTHER,
    OTHERS,
    PROTECTED,
    STORE_FAULT_KINDS,
    STORED,
    Frame,
    Mutation,
    Oracle,
    Recipe,
    Traffic,
    odd_scaling_dbc,
    random_recipes,
    recipes,
)

ROOT = Path(__file__).resolve().parents[1]
MIN_FRAMES = 100_000
STALL_S = 0.050  # a cycle (or a frame's ingest) slower than this is a stall, not jitter
START_S = 100.0
CYCLE_TICKS = 5  # IMU periods (2 ms) per daemon cycle (10 ms)
FUZZ = settings(deadline=None, derandomize=True, database=None, print_blob=False,
                suppress_health_check=list(HealthCheck))
#: The bulk tests do not shrink: an example is hundreds of frames and shrinking one takes
#: many minutes; every assertion names the frame (or cycle) it failed on instead.
BULK = settings(FUZZ, phases=(Phase.explicit, Phase.reuse, Phase.generate))

#: Frames handed in by the tests of this module ("hostile": made from a recipe; "genuine":
#: the sensor traffic around them), and the tests that finished.
FRAMES: Counter[str] = Counter()
DONE: set[str] = set()
#: What the frames were and what became of them, over the run: "mutation:<m>", the
#: receiver's verdicts (RejectKind values, "ok:<message>") and the ingest's.
SEEN: Counter[str] = Counter()


def seen(frame: Frame) -> None:
    SEEN[f"mutation:{frame.mutation or 'genuine'}"] += 1
    SEEN[frame.outcome] += 1
    if frame.ingest:
        SEEN[frame.ingest] += 1

#: The faults of an input stream's data frames: each must invalidate the first cycle after
#: it, with the reason the predictor gives its kind.
INPUT_FAULTS = frozenset({RejectKind.BAD_CRC.value, RejectKind.WRONG_DLC.value,
                          RejectKind.COUNTER_JUMP.value, RejectKind.REPEATED.value,
                          RejectKind.OUT_OF_RANGE.value, OUT_OF_ORDER, RING_OVERFLOW})


@pytest.fixture(scope="module")
def runner():
    return open_runner(DaemonConfig(interface="virtual"))


@contextlib.contextmanager
def collector_paused():
    """The daemon's loop runs with the automatic collector off (hil.slackgc); so does an
    example, and its garbage is collected after it."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()
        gc.collect(1)


def timed(fn, *args):
    """``fn(*args)``, its wall time and the process's CPU time over it."""
    w0, c0 = time.perf_counter(), time.process_time()
    result = fn(*args)
    return result, time.perf_counter() - w0, time.process_time() - c0


def assert_no_stall(wall_s: float, cpu_s: float, what: object) -> None:
    """Over :data:`STALL_S` of wall time is a stall, unless the process ran for less than
    half of it: then the machine gave the CPU to someone else (a busy 2-core CI box)."""
    assert wall_s < STALL_S or cpu_s < STALL_S / 2, \
        f"{what} took {wall_s * 1e3:.1f} ms ({cpu_s * 1e3:.1f} ms of CPU)"


@pytest.fixture(scope="module", autouse=True)
def one_blas_thread():
    """The cycles here run with one BLAS thread, as the daemon's do (hil.blas: with
    OpenBLAS's default of a thread per core, a late cycle's product took up to 110 ms on a
    busy 2-core machine against 1.4 ms on one thread)."""
    from hil.blas import one_blas_thread as limit

    with limit():
        yield


def same_time(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


# ------------------------------------------------------------------- frame checks
def check_result(frame: Frame, result: Decoded | Rejected, *, receiver: bool = True,
                 contract=CONTRACT) -> None:
    """The receiver's (or with ``receiver=False`` the bare codec's) result is the oracle's,
    and well formed."""
    msg = frame.msg
    if frame.outcome.startswith(OK):
        assert isinstance(result, Decoded), (frame, result)
        spec = contract.message(frame.outcome[len(OK) + 1:])
        assert result.name == spec.name and result.frame_id == spec.frame_id
        assert set(result.values) | result.not_available == set(spec.payload_signals)
        assert not set(result.values) & result.not_available
        assert all(math.isfinite(v) for v in result.values.values()), result
        assert result.counter == msg.data[1] & 0x0F
        if receiver:
            assert result.e2e_status is not None and result.e2e_status.is_ok
    else:
        assert isinstance(result, Rejected), (frame, result)
        assert result.kind.value == frame.outcome, (frame, result)
        assert result.frame_id == msg.arbitration_id
        assert result.detail and "\n" not in result.detail, result
    assert same_time(result.timestamp, float(msg.timestamp))


class Ingest:
    """Feeds frames to an InputListener and checks, after each, that it was counted once as
    the oracle says; :meth:`take` checks what the cycle receives from the store."""

    def __init__(self, listener: InputListener, store: InputStore) -> None:
        self.listener, self.store = listener, store
        self._take = store.take
        self.stored: Counter[str] = Counter()
        self.faults: Counter[str] = Counter()
        self.other: Counter[str] = Counter()
        self.rejects: Counter[RejectKind] = Counter()
        self.pending: list[tuple[str, str | None]] = []  # faults since the last take
        self._stored_at_take: Counter[str] = Counter()
        self.frames = 0
        self.last_snapshot = None

    def feed(self, frame: Frame, now_s: float) -> None:
        result, wall_s, cpu_s = timed(self.listener.handle, frame.msg, now_s)
        assert_no_stall(wall_s, cpu_s, frame)
        check_result(frame, result)
        seen(frame)
        if isinstance(result, Rejected):
            self.rejects[result.kind] += 1
        self.frames += 1
        kind, _, name = frame.ingest.partition(":")
        if kind == STORED:
            self.stored[name] += 1
            assert self.store.stored[name] == self.stored[name], frame
        elif kind == OTHER:
            self.other[name] += 1
            assert self.listener.other_frames[name] == self.other[name], frame
        else:
            self.faults[frame.ingest] += 1
            self.pending.append((frame.ingest, frame.stream))
            assert self.store.fault_counts[frame.ingest] == self.faults[frame.ingest], frame
        # ... and nothing else moved: the frame was counted exactly once.
        counted = (sum(self.store.stored.values()) + sum(self.store.fault_counts.values())
                   + sum(self.listener.other_frames.values()))
        assert counted == self.frames + self.faults[RING_OVERFLOW], frame
        assert self.listener.received == self.frames

    def take(self):
        snap = self._take()
        assert not self.store._faults  # drained by every take
        taken = [(f.kind, f.stream) for f in snap.faults if f.kind != RING_OVERFLOW]
        assert taken == self.pending  # every fault, in order, with its stream
        self.pending = []
        overflowed = [f.stream for f in snap.faults if f.kind == RING_OVERFLOW]
        self.faults[RING_OVERFLOW] += len(overflowed)
        SEEN[RING_OVERFLOW] += len(overflowed)
        assert self.store.fault_counts == self.faults
        assert self.store.stored == self.stored and self.listener.other_frames == self.other
        for f in snap.faults:
            assert f.kind in STORE_FAULT_KINDS and f.detail and "\n" not in f.detail, f
        for name, entries in (("ImuAccel", snap.imu_accel), ("ImuRate", snap.imu_rate)):
            ring = self.store.rings[name]
            new = self.stored[name] - self._stored_at_take[name]
            assert len(entries) == min(new, ring.capacity)
            assert (name in overflowed) == (new > ring.capacity)
            assert np.isfinite(entries.values).all()  # the IMU has no SNA
            assert np.isfinite(entries.frame_time_s).all() and np.isfinite(entries.delay_s).all()
        if snap.wheel_latest is not None:
            t, values = snap.wheel_latest
            assert math.isfinite(t) and values.shape == (4,)
        self._stored_at_take = self.stored.copy()
        for name, ring in self.store.rings.items():  # preallocated: nothing grows
            assert ring._values.shape[0] == ring.capacity and ring._frame_time.size == \
                ring.capacity, name
        self.last_snapshot = snap
        return snap


def check_cycle(out: CycleOutput, now_s: float, faults) -> None:
    assert isinstance(out, CycleOutput)
    assert out.now_s == now_s
    assert out.valid == (out.energy_db is not None)
    if out.valid:
        assert not out.reasons & INVALIDATING, out.reasons
        energy = np.asarray(out.energy_db)
        assert energy.shape == (3, 4) and np.isfinite(energy).all()
        assert (energy >= DB_MIN).all() and (energy <= DB_MAX).all()
        assert out.gate is None or (math.isfinite(out.gate) and 0.0 <= out.gate <= 1.0)
    else:
        assert out.reasons & INVALIDATING, out.reasons
        assert out.gate is None
    assert isinstance(out.speed_mps, float)
    for f in faults:  # an input fault shows in the first cycle after it
        if f.stream is not None and f.kind in INPUT_FAULTS:
            assert not out.valid and FAULT_REASON[f.kind] in out.reasons, (f, out.reasons)
    assert out.feature_s >= 0 and out.inference_s >= 0


def assert_faults_counted_once(predictor: Predictor, ingest: Ingest) -> None:
    """Each fault the cycles took is in the predictor's counts once, by kind (as an input
    fault or as one of no input stream)."""
    c = predictor.counters
    for kind in STORE_FAULT_KINDS:
        taken = ingest.store.fault_counts[kind] - sum(1 for k, _ in ingest.pending if k == kind)
        assert c.faults[kind] + c.ignored[kind] == taken, kind


def spread(batch: list[Recipe], ticks: int) -> list[list[Recipe]]:
    """The batch's recipes, in order, spread over ``ticks`` IMU periods."""
    n = len(batch)
    return [batch[t * n // ticks:(t + 1) * n // ticks] for t in range(ticks)]


def run_traffic(traffic: Traffic, clock: ManualClock, ingest: Ingest, cycle, batch,
                *, ticks: int, inputs: bool = True, cycle_ticks: int = CYCLE_TICKS
                ) -> None:
    """``ticks`` IMU periods of genuine traffic with the batch's frames among them; a
    cycle every ``cycle_ticks`` periods."""
    for t, extra in enumerate(spread(batch, ticks)):
        assert clock.now() == traffic.now_s
        for frame in traffic.tick_frames():
            ingest.feed(frame, clock.now())
            FRAMES["genuine"] += 1
        for recipe in extra:
            ingest.feed(traffic.make(recipe, inputs=inputs), clock.now())
            FRAMES["hostile"] += 1
        traffic.advance()
        clock.advance(traffic.now_s - clock.now())
        if (t + 1) % cycle_ticks == 0:
            cycle()


# ----------------------------------------------------------- (a) codec and receiver
A_BATCH, A_EXAMPLES = 500, 130


@settings(BULK, max_examples=A_EXAMPLES)
@given(batch=recipes(size=A_BATCH))
def test_receiver_counts_every_frame_by_kind(batch: list[Recipe]) -> None:
    traffic = Traffic(seed=batch[0].entropy)
    rx = FrameReceiver(Codec(CONTRACT))
    rejects: Counter[RejectKind] = Counter()
    accepted: Counter[str] = Counter()
    bad: Counter[str] = Counter()  # per stream, its frames rejected (stream errors)
    with collector_paused():
        for recipe in batch:
            frame = traffic.make(recipe)
            result, wall_s, cpu_s = timed(rx.receive, frame.msg, traffic.now_s)
            assert_no_stall(wall_s, cpu_s, frame)
            check_result(frame, result)
            seen(frame)
            spec = None if frame.msg.is_extended_id else CONTRACT.by_id(frame.msg.arbitration_id)
            if isinstance(result, Rejected):
                rejects[result.kind] += 1
                stream_error = result.kind in {
                    RejectKind.BAD_CRC, RejectKind.WRONG_DLC, RejectKind.OUT_OF_RANGE,
                    RejectKind.REPEATED, RejectKind.COUNTER_JUMP}
                if stream_error and spec is not None:
                    bad[spec.name] += 1
            else:
                accepted[result.name] += 1
            traffic.now_s += 1e-4
    FRAMES["hostile"] += len(batch)
    assert rx.rejects == rejects and rx.accepted == accepted
    assert sum(rejects.values()) + sum(accepted.values()) == len(batch)
    for name in PROTECTED:  # per stream: every frame of it counted as good or bad once
        for now_s in (math.nan, -math.inf, traffic.now_s):  # any clock reading will do
            health = rx.health(name, now_s)
        assert (health.frames_ok, health.frames_rejected) == (accepted[name], bad[name]), name
    DONE.add("receiver")


# ---------------------------------------- scalings that overflow or give NaN / inf
@pytest.fixture(scope="module")
def odd_codec(tmp_path_factory) -> Codec:
    return Codec(load_contract(odd_scaling_dbc(tmp_path_factory.mktemp("dbc"))))


FLOAT_SPECIALS = st.sampled_from([math.nan, math.inf, -math.inf, -math.nan, 3.4e38, -0.0,
                                  1.0, 1e-45])


@settings(FUZZ, max_examples=800)
@given(bits=st.integers(0, 2**32 - 1) | FLOAT_SPECIALS.map(
    lambda v: int.from_bytes(struct.pack("<f", v), "little")),
       big=st.integers(0, 8191), counter=st.integers(0, 15))
def test_scalings_that_overflow_or_give_nan_are_out_of_range(odd_codec: Codec, bits: int,
                                                            big: int, counter: int) -> None:
    """A DBC may declare a float signal without a range (raw NaN or inf) or a factor that
    takes raw values beyond the float range: such values are rejected as out of range,
    never decoded, never an undecodable frame."""
    contract = odd_codec.contract
    spec = contract.message("SuspensionTravel")
    value = (bits << 16) | (big << 48)
    data = bytes(e2e.protect(value.to_bytes(8, "little"), counter, spec.data_ids))
    msg = can.Message(arbitration_id=spec.frame_id, is_extended_id=False, data=data)
    frame = Frame(msg, None, Oracle(contract).receive(msg), "", None)
    result = odd_codec.decode(msg)
    assert isinstance(result, Decoded | Rejected)
    if isinstance(result, Rejected):
        assert result.kind is not RejectKind.MALFORMED, result.detail
        assert result.detail and "\n" not in result.detail
    check_result(frame, result, receiver=False, contract=contract)
    SEEN[f"odd scaling: {frame.outcome}"] += 1
    FRAMES["hostile"] += 1
    DONE.add("scalings")


# ------------------------------------ (b) ingest and Predictor.step, a small store
B_BATCH, B_EXAMPLES, B_TICKS = 500, 70, 250


@settings(BULK, max_examples=B_EXAMPLES)
@given(batch=recipes(size=B_BATCH), cycle_ticks=st.sampled_from((1, 5, 5, 5, 20)))
def test_ingest_and_cycle_under_hostile_traffic(runner, batch: list[Recipe],
                                                cycle_ticks: int) -> None:
    """Listener + a store of 16-entry rings (a cycle every 20 periods overflows them) +
    the control cycle on a manual clock."""
    clock = ManualClock(START_S)
    traffic = Traffic(seed=batch[0].entropy, start_s=START_S)
    receiver = FrameReceiver(Codec(CONTRACT))
    store = InputStore(capacity_s=0.01)
    listener = InputListener(receiver, store, clock, wall=clock.now)
    predictor = Predictor(runner)
    ingest = Ingest(listener, store)

    def cycle() -> None:
        snap = ingest.take()
        out, wall_s, cpu_s = timed(predictor.step, clock.now(), snap)
        assert_no_stall(wall_s, cpu_s, f"cycle {predictor.counters.cycles}")
        check_cycle(out, clock.now(), snap.faults)

    with collector_paused():
        run_traffic(traffic, clock, ingest, cycle, batch, ticks=B_TICKS,
                    cycle_ticks=cycle_ticks)
    assert receiver.rejects == ingest.rejects
    assert_faults_counted_once(predictor, ingest)
    DONE.add("ingest")


# ---------------------------------------------- (c) the daemon, cycle by cycle
C_JUNK, C_HOSTILE, C_EXAMPLES = 300, 200, 24
C_HOSTILE_TICKS = 200  # 0.4 s of hostile input after the foreign traffic
C_VALID_TICKS = 225  # 0.45 s of valid prediction among foreign traffic, after the window


def window_ticks(runner) -> int:
    """IMU periods (2 ms) of the model's history: the prediction's warm-up."""
    return runner.features.history_samples


class NullBus(can.BusABC):
    """Receives nothing (the test hands frames to the listener itself), keeps what the
    daemon sent in its last cycle."""

    def __init__(self) -> None:
        super().__init__(channel="fuzz")
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)

    def _recv_internal(self, timeout):
        return None, False


def make_daemon(runner, clock: ManualClock, **config) -> tuple[Daemon, NullBus, Ingest]:
    bus = NullBus()
    daemon = Daemon(DaemonConfig(interface="virtual", status_every_s=0, **config), runner,
                    open_bus=lambda: bus, clock=clock, wall=clock.now, history=64)
    ingest = Ingest(daemon.listener, daemon.store)
    daemon.store.take = ingest.take  # check every snapshot the cycle takes
    daemon.start()
    return daemon, bus, ingest


def daemon_cycle(daemon: Daemon, bus: NullBus, ingest: Ingest, *, check_time: bool = True
                 ) -> CycleOutput:
    bus.sent.clear()
    _, wall_s, cpu_s = timed(daemon.cycle)
    if check_time:
        assert_no_stall(wall_s, cpu_s, f"cycle {daemon.predictor.counters.cycles}")
    out = daemon.recent[-1]
    check_cycle(out, daemon.clock.now(), ingest.last_snapshot.faults)
    # What it sent decodes, and says what the cycle decided.
    decoded = {d.name: d for d in map(daemon.codec.decode, bus.sent)}
    assert all(isinstance(d, Decoded) for d in decoded.values()), decoded
    assert decoded["PredStatus"].values["PredValid"] == out.valid
    assert bool(decoded["PredHeave"].not_available) == (not out.valid)
    return out


@settings(BULK, max_examples=C_EXAMPLES)
@given(junk=recipes(FOREIGN, size=C_JUNK), hostile=recipes(size=C_HOSTILE))
def test_daemon_in_lockstep_under_foreign_then_hostile_traffic(runner, junk: list[Recipe],
                                                               hostile: list[Recipe]) -> None:
    """Genuine inputs among foreign traffic (other ids, 29-bit, error, remote, FD frames, the
    other contract messages, good and bad) for the model's window and 0.45 s more: the
    prediction gets valid one window after the start and stays valid. Then 0.4 s of
    hostile input frames."""
    clock = ManualClock(START_S)
    traffic = Traffic(seed=junk[0].entropy, start_s=START_S)
    daemon, bus, ingest = make_daemon(runner, clock)
    outs: list[CycleOutput] = []

    def cycle() -> None:
        outs.append(daemon_cycle(daemon, bus, ingest))

    window_s = runner.features.history_samples / runner.features.sample_rate_hz
    clean_ticks = window_ticks(runner) + C_VALID_TICKS
    with collector_paused():
        run_traffic(traffic, clock, ingest, cycle, junk, ticks=clean_ticks, inputs=False)
        valid = [o.valid for o in outs]
        assert True in valid, "never valid among foreign traffic"
        first = valid.index(True)
        assert outs[first].now_s - START_S <= window_s + 0.05
        assert all(valid[first:]), "foreign traffic invalidated the prediction"
        assert daemon.store.stored["ImuAccel"] == clean_ticks  # no input frame lost
        run_traffic(traffic, clock, ingest, cycle, hostile, ticks=C_HOSTILE_TICKS)
        daemon.finish()
    assert daemon.receiver.rejects == ingest.rejects
    assert_faults_counted_once(daemon.predictor, ingest)
    assert daemon.bus_health.outages == 0
    DONE.add("daemon")


# ------------------------------------------------------------- (d) memory
def test_memory_does_not_grow_with_frames(runner) -> None:
    """Blocks of foreign traffic (the model's window and 0.15 s more, valid predictions at
    its end) then 0.3 s of hostile frames. After two blocks of warm-up (the history, the
    latency windows and the scorer fill), tracemalloc traces one block, then two more: what
    the two later blocks left allocated is within a small margin of what the first did,
    where anything kept per frame would have tripled it."""
    clock = ManualClock(START_S)
    traffic = Traffic(seed=7, start_s=START_S)
    daemon, bus, ingest = make_daemon(runner, clock)

    def cycle() -> None:
        daemon_cycle(daemon, bus, ingest, check_time=False)

    def block(k: int) -> None:
        valid = daemon.predictor.counters.valid_cycles
        run_traffic(traffic, clock, ingest, cycle, random_recipes(150, k, FOREIGN),
                    ticks=window_ticks(runner) + 75, inputs=False)
        assert daemon.predictor.counters.valid_cycles > valid  # the valid path ran
        run_traffic(traffic, clock, ingest, cycle, random_recipes(150, 1000 + k), ticks=150)

    for k in range(2):
        block(k)
    retained, frames = [], []
    tracemalloc.start()
    try:
        for k in range(2, 5):
            block(k)
            if k in (2, 4):
                gc.collect()
                retained.append(tracemalloc.get_traced_memory()[0])
                frames.append(ingest.frames)
    finally:
        tracemalloc.stop()
    daemon.finish()
    growth = retained[1] - retained[0]
    print(f"retained since warm-up: {retained[0] / 1024:.0f} KiB after one block, "
          f"{retained[1] / 1024:.0f} KiB after two more ({frames[1] - frames[0]} frames, "
          f"{growth / (frames[1] - frames[0]):+.2f} B/frame)")
    assert growth < 64 * 1024, (retained, frames)
    assert retained[1] < 1.5 * retained[0], (retained, frames)  # twice the frames, not twice
    assert len(daemon.recent) == daemon.recent.maxlen
    DONE.add("memory")


# ------------------------------------------------------------ regressions (inputs)
def _input_frame(name: str, counter: int, timestamp: float) -> can.Message:
    values = {"ImuAccel": {"AccelX_mps2": 0.1, "AccelY_mps2": 0.2, "AccelZ_mps2": 9.8}}[name]
    return Codec(CONTRACT).encode(name, values, counter, timestamp=timestamp).message


@pytest.mark.parametrize("bad_ts", [math.nan, math.inf, -math.inf])
def test_a_frame_without_a_time_is_a_fault_and_keeps_the_order_check(bad_ts: float) -> None:
    """A NaN timestamp compares false with everything: stored, it made the next frame's
    order check pass whatever its time (10 s, NaN, 5 s went in as three samples). A frame
    with no finite time is now an out-of-order fault, and the next frame is judged against
    the last frame that had one."""
    clock = ManualClock(START_S)
    store = InputStore()
    listener = InputListener(FrameReceiver(Codec(CONTRACT)), store, clock, wall=clock.now)
    for counter, ts in enumerate((10.0, bad_ts, 5.0, 11.0)):
        listener.handle(_input_frame("ImuAccel", counter, ts), clock.now())
    assert store.stored["ImuAccel"] == 2  # 10 s and 11 s
    assert store.fault_counts[OUT_OF_ORDER] == 2  # the frame without a time, and 5 s
    snap = store.take()
    assert np.isfinite(snap.imu_accel.frame_time_s).all()
    assert [f.kind for f in snap.faults] == [OUT_OF_ORDER, OUT_OF_ORDER]
    assert all(f.stream == "ImuAccel" and "\n" not in f.detail for f in snap.faults)


# --------------------------------------------------------------------- atheris
def test_atheris_receive_path(tmp_path: Path) -> None:
    """Coverage-guided raw bytes -> frames through receiver and listener, when atheris is
    installed (it is not a dependency of the project: the test skips without it)."""
    pytest.importorskip("atheris")
    runs = 20_000
    proc = subprocess.run(
        [sys.executable, "-m", "tests.fuzz_frames", f"-runs={runs}", "-seed=1",
         "-max_len=512", "-len_control=0", f"-artifact_prefix={tmp_path}/"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
        env={**os.environ, "PYTHONHASHSEED": "0"})
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert f"Done {runs} runs" in proc.stderr, proc.stderr[-2000:]
    counts = re.findall(r"fuzz_frames: (\d+) frames", proc.stderr)
    FRAMES["atheris"] += int(counts[-1]) if counts else 0
    print(f"atheris: {runs} inputs, {FRAMES['atheris']} frames or more")


# ---------------------------------------------------------------------- total
def test_at_least_min_frames_per_run() -> None:
    """Runs last (pytest keeps file order): the fuzz tests above handed in enough frames."""
    needed = {"receiver", "scalings", "ingest", "daemon", "memory"}
    if needed - DONE:
        pytest.skip(f"only part of the fuzz tests ran (missing {sorted(needed - DONE)})")
    print(f"fuzz frames: {FRAMES['hostile']} hostile, {FRAMES['genuine']} genuine around "
          f"them, {FRAMES['atheris']} from atheris")
    print(", ".join(f"{k} {v}" for k, v in sorted(SEEN.items())))
    assert FRAMES["hostile"] >= MIN_FRAMES, FRAMES  # without atheris's, which may not run
    # Every kind of frame was made, and every way of handling one happened.
    assert all(SEEN[f"mutation:{m}"] for m in Mutation), SEEN
    assert all(SEEN[k.value] for k in RejectKind if k is not RejectKind.MALFORMED), SEEN
    assert all(SEEN[f"{STORED}:{n}"] for n in INPUTS) and SEEN[OUT_OF_ORDER], SEEN
    assert SEEN[RING_OVERFLOW] and all(SEEN[f"{OTHER}:{n}"] for n in OTHERS), SEEN
    assert SEEN[RejectKind.MALFORMED.value] == 0, SEEN
    assert SEEN[f"odd scaling: {RejectKind.OUT_OF_RANGE.value}"], SEEN

