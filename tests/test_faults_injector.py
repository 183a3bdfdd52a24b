"""The fault injector: its syntax against the DBC, and what each kind does to the frames."""

from __future__ import annotations

import itertools
import math

import can
import pytest

from hil.canbus.codec import Codec, Decoded, Packer, Rejected, RejectKind
from hil.canbus.contract import load_contract
from hil.canbus.receiver import FrameReceiver
from hil.clock import ManualClock
from hil.faults.bus import FaultBus
from hil.faults.injector import FaultInjector, FaultState
from hil.faults.monitor import FaultMonitor, format_outcomes
from hil.faults.spec import FaultSpecError, parse_fault, parse_faults

CONTRACT = load_contract()
CODEC = Codec(CONTRACT)
PERIOD_S = 0.002


def imu_stream(n: int, t0: float = 0.0):
    """``n`` ImuAccel frames, one per period, AccelZ = 9.81 + k/100 (always changing)."""
    packer = Packer(CODEC)
    for k in range(n):
        t = t0 + k * PERIOD_S
        yield t, packer.pack("ImuAccel", {"AccelX_mps2": 0.1, "AccelY_mps2": -0.2,
                                          "AccelZ_mps2": 9.81 + k / 100}, timestamp=t).message


def run(text: str, n: int = 100) -> list[tuple[float, can.Message]]:
    injector = FaultInjector.of(CODEC, parse_faults(text, CONTRACT))
    out = []
    for t, msg in imu_stream(n):
        out += [(t, m) for m in injector.due(t) + injector.process(msg, t)]
    return out


def decoded(frames) -> list[Decoded | Rejected]:
    return [CODEC.decode(m) for _, m in frames]


# -------------------------------------------------------------------------- syntax
@pytest.mark.parametrize(("text", "words"), [
    ("drop:ImuAccel", ["no @START"]),
    ("explode:ImuAccel@1", ["kind 'explode'", "drop, delay"]),
    ("drop:ImuAcel@1", ["no message 'ImuAcel'", "ImuAccel"]),
    ("stick:ImuAccel@1", ["MESSAGE.SIGNAL", "ImuAccel.AccelZ_mps2"]),
    ("stick:ImuAccel.Nope@1", ["ImuAccel.AccelX_mps2"]),
    ("drop:ImuAccel.AccelZ_mps2@1", ["whole message"]),
    ("delay:ImuAccel@1", ["needs =ARG"]),
    ("delay:ImuAccel=soon@1", ["'soon' is not a time"]),
    ("repeat:ImuAccel=0.5@1", ["whole count"]),
    ("slow:ImuAccel=1@1", ["factor of 2"]),
    ("burst:0x0A0=100@1", ["ImuAccel of the contract"]),
    ("burst:0x900=100@1", ["not an 11-bit id"]),
    ("burst:lots@1", ["frame id"]),
    ("drop:ImuAccel@1+0", ["positive"]),
    ("drop:ImuAccel@later", ["'later' is not a time"]),
])
def test_bad_faults_are_one_line_naming_the_problem(text, words):
    with pytest.raises(FaultSpecError) as err:
        parse_fault(text, CONTRACT)
    message = str(err.value)
    assert "\n" not in message and text in message
    for word in words:
        assert word in message


def test_times_and_defaults():
    f = parse_fault("delay:WheelSpeeds=30ms@2.5s+250ms", CONTRACT)
    assert (f.arg, f.start_s, f.duration_s, f.end_s) == (0.030, 2.5, 0.25, 2.75)
    assert f.frame_id == CONTRACT.message("WheelSpeeds").frame_id
    assert parse_fault("repeat:ImuRate@1", CONTRACT).arg == 1
    assert parse_fault("slow:ImuRate@1", CONTRACT).end_s == math.inf
    rel = parse_fault("drop:ImuRate@+0.5+0.1", CONTRACT)
    assert rel.relative and rel.at(10.0).start_s == 10.5 and not rel.at(10.0).relative


def test_legacy_predictor_faults():
    stale = parse_faults("stale@10-10.5", CONTRACT)
    assert {f.message for f in stale} == {"PredHeave", "PredPitch", "PredRoll", "PredStatus",
                                          "PredHeartbeat"}
    assert all(f.kind == "drop" and f.start_s == 10 and f.duration_s == 0.5 for f in stale)
    assert [f.kind for f in parse_faults("invalid@1-2", CONTRACT)] == ["stick"]
    with pytest.raises(FaultSpecError):
        parse_faults("stale@2-1", CONTRACT)


# --------------------------------------------------------------------------- kinds
def test_outside_its_window_nothing_changes():
    clean = [m for _, m in imu_stream(100)]
    out = run("drop:ImuAccel@1+0.1")  # the stream lasts 0.2 s
    assert [bytes(m.data) for _, m in out] == [bytes(m.data) for m in clean]


def test_drop():
    out = run("drop:ImuAccel@0.05+0.02")
    times = [t for t, _ in out]
    assert len(out) == 90 and not any(0.05 - 1e-9 <= t < 0.07 - 1e-9 for t in times)


def test_delay_keeps_the_order_and_the_frames():
    out = run("delay:ImuAccel=10ms@0.05+0.02")
    counters = [d.counter for d in decoded(out)]
    assert len(out) == 100 and sorted(counters) != counters  # they arrive late, not lost
    late = [(t, d) for (t, _), d in zip(out, decoded(out), strict=True)
            if abs(d.timestamp - t) > 1e-9]
    assert len(late) == 10
    # Out with the first frame sent at or after their time: the sender's period resolves it.
    assert all(0.010 - 1e-9 <= t - d.timestamp <= 0.010 + PERIOD_S + 1e-9 for t, d in late)


def test_repeat_is_seen_as_repeated_by_a_receiver():
    out = run("repeat:ImuAccel=2@0.049+0.004")  # the frames at 0.050 and 0.052
    assert len(out) == 104
    receiver = FrameReceiver(CODEC)
    for t, m in out:
        receiver.receive(m, t)
    assert receiver.rejects == {RejectKind.REPEATED: 4}


def test_freeze_counter_keeps_the_crc_right():
    out = run("freeze-counter:ImuAccel@0.05+0.02")
    d = decoded(out)
    assert all(isinstance(x, Decoded) for x in d)  # the CRC is recomputed
    frozen = [x.counter for x, (t, _) in zip(d, out, strict=True) if 0.05 - 1e-9 <= t < 0.07]
    assert len(set(frozen)) == 1 and len(frozen) == 10
    receiver = FrameReceiver(CODEC)
    kinds = [getattr(receiver.receive(m, t), "kind", None) for t, m in out]
    assert kinds.count(RejectKind.REPEATED) == 9


def test_corrupt_crc():
    d = decoded(run("corrupt-crc:ImuAccel@0.05+0.02"))
    assert sum(isinstance(x, Rejected) and x.kind is RejectKind.BAD_CRC for x in d) == 10


def test_stick_holds_the_value_at_onset_or_the_given_one():
    d = decoded(run("stick:ImuAccel.AccelZ_mps2@0.05+0.02"))
    z = [x.values["AccelZ_mps2"] for x in d]
    assert z[25:35] == [z[25]] * 10 and z[24] != z[25] and z[35] != z[34]
    assert z[25] == pytest.approx(9.81 + 0.25, abs=0.003)
    d = decoded(run("stick:ImuAccel.AccelX_mps2=156.9@0.05+0.02"))
    assert [x.values["AccelX_mps2"] for x in d[25:35]] == [pytest.approx(156.9, abs=0.003)] * 10
    assert all(isinstance(x, Decoded) for x in d)


def test_slow_sends_every_other_frame_with_consecutive_counters():
    out = run("slow:ImuAccel=2@0.05+0.04")
    inside = [(t, d) for (t, _), d in zip(out, decoded(out), strict=True) if 0.05 <= t < 0.09]
    assert len(inside) == 10
    counters = [d.counter for _, d in inside]
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))
    assert all(b - a == pytest.approx(0.004) for (a, _), (b, _) in itertools.pairwise(inside))


def test_burst_rate():
    out = run("burst:0x7E0=5000@0.05+0.1")
    burst = [t for t, m in out if m.arbitration_id == 0x7E0]
    assert len(burst) == pytest.approx(500, abs=2)  # 5000/s for 0.1 s
    assert min(burst) >= 0.05 - 1e-9 and max(burst) <= 0.15 + PERIOD_S + 1e-9


# ------------------------------------------------------------- the bus and monitor
def test_fault_bus_and_monitor_time_the_reaction():
    clock = ManualClock(0.0)
    channel = "faults-bus-test"
    inner = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    spec = parse_fault("drop:ImuAccel@0.099+0.05", CONTRACT)  # the frames 0.100..0.148
    bus = FaultBus(inner, FaultInjector.of(CODEC, [spec]), clock, origin_s=0.0)
    watch = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    monitor = FaultMonitor(CODEC, clock.now)
    status = Packer(CODEC)
    damper = Packer(CODEC)
    base = {"ReasonStaleInput": 0, "ReasonInputE2EError": 0, "ReasonDegraded": 0,
            "ReasonModelSwapping": 0, "ReasonSaturated": 0, "ReasonWarmingUp": 0,
            "ReasonInputOutOfRange": 0, "ReasonInputStuck": 0, "ReasonInputSaturated": 0,
            "ReasonInputTiming": 0, "ReasonStopping": 0, "ModelVersion": 1, "GateLevel": 0.5,
            "Horizon_ms": 500, "InputCounter": 0}
    faults = dict.fromkeys(("FaultPredStale", "FaultPredE2E", "FaultPredInvalid",
                            "FaultImuLost", "FaultImuE2E", "FaultWheelSpeedLost",
                            "FaultActuator", "FaultInternal"), 0)
    try:
        for t, msg in imu_stream(200):
            clock.sleep_until(t)
            bus.send(msg)
            if round(t / PERIOD_S) % 5 == 0:  # a 10 ms "daemon": invalid 20-60 ms after onset
                stale = 0.12 <= t < 0.19
                bus.send(status.pack("PredStatus", {**base, "PredValid": 0 if stale else 1,
                                                    "ReasonStaleInput": int(stale)}).message)
                mode = 1 if 0.125 <= t < 0.3 else 2
                bus.send(damper.pack("DamperStatus", {**faults, "DamperMode": mode,
                                                      "ModeTransitions": 0}).message)
            while (m := watch.recv(0)) is not None:
                monitor.observe(m, clock.now())
    finally:
        bus.shutdown()
        watch.shutdown()
    (o,) = monitor.outcomes(bus.injector.states)
    assert o.frames == 25 and o.first_s == pytest.approx(0.1) and o.valid_before
    assert o.detected_after_s == pytest.approx(0.02) and o.reasons == ("StaleInput",)
    assert o.ecu_mode_before == "preview" and o.ecu_mode == "skyhook"
    assert o.ecu_fallback_after_s == pytest.approx(0.03)
    assert o.recovered_after_s == pytest.approx(0.19 - 0.148)
    assert o.ecu_recovered_after_s == pytest.approx(0.3 - 0.148)
    table = format_outcomes([o])
    assert "drop:ImuAccel@0.099+0.05" in table and "StaleInput" in table


def test_an_outcome_names_every_reason_of_its_invalid_stretch():
    """A corrupted stream whose first invalid status says only StaleInput (the sender
    stalled as the fault began) is reported with InputE2E too; what comes after the
    prediction is valid again, or past the horizon, is not the fault's."""
    monitor = FaultMonitor(Codec(load_contract()), run_time=lambda: 0.0)
    monitor.status = [(0.0, (True, ())), (1.02, (False, ("StaleInput",))),
                      (1.03, (False, ("InputE2E", "StaleInput"))), (1.04, (False, ("InputE2E",))),
                      (3.3, (True, ())), (3.4, (False, ("InputStuck",)))]
    spec = parse_fault("corrupt-crc:ImuRate@1+0.05", load_contract())
    state = FaultState(spec, frames=25, first_s=1.0, last_s=1.05)
    (o,) = monitor.outcomes([state])
    assert o.detected_after_s == pytest.approx(0.02)
    assert o.reasons == ("InputE2E", "StaleInput")
    assert o.recovered_after_s == pytest.approx(3.3 - 1.05)
    # Within the horizon only: a stretch that outlasts it is cut there.
    monitor.status[4:] = [(1.8, (False, ("InputTiming",))), (3.3, (True, ()))]
    (o,) = monitor.outcomes([state])
    assert o.reasons == ("InputE2E", "StaleInput")
