"""The daemon end to end on python-can's in-process ``virtual`` bus, in real time: a
simulated run goes in as IMU and wheel-speed frames at their real rates, and the
prediction frames that come out decode, arrive every cycle and equal the offline model
on the same (CAN-quantised) data."""

from __future__ import annotations

import itertools
import threading
import time

import numpy as np
import pytest

from hil.canbus import make_bus
from hil.canbus.bus_facts import (
    DB_MAX,
    DB_MIN,
    PRED_HEARTBEAT_MESSAGE,
    PRED_STATUS_MESSAGE,
    PREDICTION_MESSAGES,
    PredictorState,
    Reason,
    band_signal,
)
from hil.canbus.codec import Codec, Decoded
from hil.canbus.contract import load_contract
from hil.canbus.drive_frames import decoded_signals, sensor_frames
from hil.canbus.replay import ReplayBus
from hil.clock import ManualClock, MonotonicClock
from hil.model.features import from_model_space, input_modes, model_inputs, power_map
from hil.sim.run import simulate
from hil.sim.scenario import load_scenario
from hil.trace.evaluate import floored_db
from hil.trace.player import play
from service.config import DaemonConfig
from service.daemon import Daemon, open_runner
from service.predictor import INVALIDATING

#: Against the wall clock (threads, processes, real sleeps): scripts/beside_busy_loop.sh
#: runs these beside a busy loop.
pytestmark = pytest.mark.realtime

DRIVE_S = 4.0
_channels = itertools.count()


@pytest.fixture(scope="module")
def drive():
    scenario = load_scenario("track_b").with_overrides(speed_kmh=60.0, total_mass_kg=5500.0,
                                                       duration_s=DRIVE_S)
    return simulate(scenario)


@pytest.fixture(scope="module")
def runner():
    return open_runner(DaemonConfig())


def offline_db(messages, codec, runner, rows, speeds):
    """The offline feature code and model on the frames' decoded values."""
    accel, rate, _ = decoded_signals(messages, codec)
    cfg = runner.features
    power = power_map(input_modes(accel, rate, cfg), cfg)
    maps, energy = model_inputs(power, np.asarray(rows), np.asarray(speeds), cfg)
    y = runner.predict(maps, np.asarray(speeds, dtype=np.float32), energy)
    with np.errstate(divide="ignore"):
        db = 10 * np.log10(from_model_space(y.astype(np.float64).reshape(-1, 3, 4)))
    return np.clip(np.nan_to_num(db, neginf=DB_MIN), DB_MIN, DB_MAX)


@pytest.mark.slow
def test_daemon_on_virtual_bus_matches_the_offline_model(drive, runner):
    contract = load_contract()
    codec = Codec(contract)
    messages = list(sensor_frames(drive, codec))
    channel = f"daemon-test-{next(_channels)}"
    # Silence limits well above the in-process sender's stalls on a loaded machine: this
    # test is not about staleness (tests/test_service_faults.py is).
    config = DaemonConfig(interface="virtual", channel=channel, status_every_s=0,
                          imu_gap_limit_ms=250.0, wheel_timeout_ms=250.0)
    daemon = Daemon(config, runner, history=10_000)
    out_ids = [contract.message(n).frame_id for n in (*PREDICTION_MESSAGES, "PredStatus")]
    ecu = make_bus("virtual", channel,
                   can_filters=[{"can_id": i, "can_mask": 0x7FF} for i in out_ids])
    received = []
    stop, done = threading.Event(), threading.Event()

    def record() -> None:
        while True:  # until told to stop, then until the queue is empty
            msg = ecu.recv(timeout=0.05)
            if msg is not None:
                received.append(msg)
            elif done.is_set():
                return

    recorder = threading.Thread(target=record)
    recorder.start()
    worker = threading.Thread(target=daemon.run, args=(stop,))
    worker.start()
    try:
        assert daemon.started.wait(30)
        sensors = make_bus("virtual", channel)
        sent = play(sensors, messages, MonotonicClock())
        sensors.shutdown()
        # The last frames are in flight: let the daemon receive them, and a cycle use the
        # last sample, before it stops.
        deadline = time.monotonic() + 2.0
        while ((daemon.store.stored["ImuAccel"] < len(drive.time_s)
                or not daemon.recent
                or daemon.recent[-1].newest_sample < len(drive.time_s) - 1)
               and time.monotonic() < deadline):
            time.sleep(0.005)
        stop.set()
        worker.join(30)
        assert not worker.is_alive()
    finally:
        stop.set()
        done.set()
        recorder.join(5)
        ecu.shutdown()
    assert sent == len(messages)
    c = daemon.predictor.counters
    # Every frame the sensors sent was stored; nothing was rejected.
    assert daemon.store.stored["ImuAccel"] == len(drive.time_s)
    assert daemon.store.stored["WheelSpeeds"] == len(drive.time_s) // 5
    assert not c.faults and not daemon.receiver.rejects
    # A frame set for every cycle (and the final one), in order, each decoding cleanly,
    # with one alive counter per cycle that steps by one.
    decoded = [codec.decode(m) for m in received]
    assert all(isinstance(d, Decoded) for d in decoded)
    status = [d for d in decoded if d.name == "PredStatus"]
    assert len(status) == c.cycles + 1
    assert all((b.counter - a.counter) % 16 == 1 for a, b in itertools.pairwise(status))
    keeper = daemon.keeper
    assert keeper is not None and c.cycles == keeper.cycles
    # Cycles ran at their deadlines: every 10 ms slot was either run or counted as missed.
    elapsed_slots = c.cycles + keeper.missed_total
    assert elapsed_slots >= DRIVE_S / 0.010 * 0.95
    # Valid once a full window has arrived, then for the rest of the drive.
    valid = [d.values["PredValid"] == 1 for d in status[:-1]]
    assert status[-1].values["PredValid"] == 0
    first = valid.index(True)
    window_s = runner.features.history_samples / 500
    # Judged on the samples the first valid cycle had, not on the count of cycles before
    # it (a loaded machine skips deadlines, so fewer cycles may span the window).
    cycles = list(daemon.recent)
    first_valid = next(o for o in cycles if o.valid)
    assert first == cycles.index(first_valid)
    assert first_valid.newest_sample + 1 >= runner.features.history_samples, first_valid
    assert first_valid.now_s - cycles[0].now_s >= window_s - 0.05
    # A window per restart: in real time the in-process sensors can fall silent past the
    # 20 ms limit (StaleInput, then warming up again; seen in a CI run), nothing else.
    assert set(c.reasons) <= {"ReasonWarmingUp", "ReasonStaleInput", "ReasonSaturated"}, c
    assert sum(valid) >= (DRIVE_S - window_s * (1 + c.window_restarts) - 0.2) / 0.010 \
        - keeper.missed_total - c.reasons["ReasonStaleInput"], c
    # The frames carry the daemon's own numbers, to the signal resolution (0.05 dB).
    heave = [d for d in decoded if d.name == "PredHeave"]
    cycles = list(daemon.recent)
    assert len(cycles) == c.cycles
    on_bus = []
    for k, out in enumerate(cycles):
        if not out.valid:
            assert "Heave_0_3Hz_dB" in heave[k].not_available
            continue
        on_bus.append([heave[k].values[band_signal("PredHeave", b)] for b in range(4)])
        np.testing.assert_allclose(on_bus[-1], out.energy_db[0], atol=0.026)
        # The physics gate travels in the status frame (0.004 per step).
        assert out.gate is not None
        assert abs(status[k].values["GateLevel"] - out.gate) <= 0.0021
    # And the daemon's numbers are the offline model's on the same data, at the same
    # sample and speed (the incremental CWT equals the offline one to 1e-5).
    valid_cycles = [o for o in cycles if o.valid]
    rows = [o.newest_sample for o in valid_cycles]
    # In order; a cycle that found no new sample (the sender stalled for a cycle on a busy
    # machine, or the drive had ended before the stop) repeats one. To the last sample,
    # unless a restart came after the last valid cycle (a stall near the end of the drive
    # leaves a window too short to predict on: seen in a CI run).
    assert rows == sorted(rows)
    last_valid = max(k for k, o in enumerate(cycles) if o.valid)
    restarted_after = any(Reason.STALE_INPUT in o.reasons for o in cycles[last_valid + 1:])
    assert rows[-1] == len(drive.time_s) - 1 or restarted_after, (rows[-1], cycles[-3:])
    assert len(set(rows)) >= 0.95 * len(rows)
    reference = offline_db(messages, codec, runner, rows, [o.speed_mps for o in valid_cycles])
    online = np.stack([o.energy_db for o in valid_cycles])
    # In dB of E + the sensor floor: far below the floor the model's float32 log(1 + E)
    # holds an energy in a few ulps, and the incremental CWT's 1e-5 shows as 0.005 dB
    # (seen beside a busy loop at -75 dB, 4 dB under the pitch floor).
    np.testing.assert_allclose(floored_db(online.reshape(-1, 12)),
                               floored_db(reference.reshape(-1, 12)), atol=1e-3)
    np.testing.assert_allclose(online, reference, atol=0.02)
    # The predictions vary with the road (not a constant output that would match anything).
    assert np.ptp(online[:, 0, 1]) > 3.0
    gates = np.array([o.gate for o in valid_cycles])
    assert gates.min() > 0.0 and gates.max() <= 1.0


def test_the_last_prediction_status_says_stopping(drive, runner):
    """Lockstep on recorded frames: valid predictions until the stop, then one PredStatus
    with PredValid = 0 and ReasonStopping = 1 (no other reason), and the Stopping heartbeat."""
    codec = Codec(load_contract())
    clock = ManualClock(-0.005)
    bus = ReplayBus(list(sensor_frames(drive, codec)), clock)
    config = DaemonConfig(interface="virtual", duration_s=3.0, status_every_s=0)
    daemon = Daemon(config, runner, open_bus=lambda: bus, clock=clock, wall=clock.now)
    assert daemon.run() == 0
    decoded = [codec.decode(m) for m in bus.sent]
    assert all(isinstance(d, Decoded) for d in decoded)
    status = [d for d in decoded if d.name == PRED_STATUS_MESSAGE]
    assert len(status) == daemon.predictor.counters.cycles + 1
    *cycles, last = status
    assert any(d.values["PredValid"] == 1 for d in cycles)  # it ran healthy up to the stop
    assert cycles[-1].values["PredValid"] == 1
    assert all(d.values["ReasonStopping"] == 0 for d in cycles)
    assert last.values["PredValid"] == 0 and last.values["ReasonStopping"] == 1
    assert {r for r in Reason if last.values[r.value] == 1} == {Reason.STOPPING}
    heave = [d for d in decoded if d.name == PREDICTION_MESSAGES[0]][-1]
    assert heave.counter == last.counter
    assert heave.not_available == {band_signal(PREDICTION_MESSAGES[0], b) for b in range(4)}
    assert decoded[-1].name == PRED_HEARTBEAT_MESSAGE
    assert decoded[-1].values["PredictorState"] == PredictorState.STOPPING
    # A cycle that saw it would not predict either.
    assert Reason.STOPPING in INVALIDATING
