"""``hil eval --trace``: a recorded bench run scored from its own frames.

The recording is real: ten seconds of Track B as sensor frames, the daemon run over them
deterministically (a :class:`ReplayBus` on a :class:`ManualClock`, as in
test_service_faults.py), and the sensor frames plus everything the daemon sent, merged by
timestamp and written as a CAN log. Ten seconds, not fewer: the future-energy target is
only valid 2.45 s (the lowest scale's cone of influence) from both ends of the record.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass

import can
import numpy as np
import pytest

from hil.canbus.codec import Codec
from hil.canbus.contract import load_contract
from hil.canbus.drive_frames import decoded_signals, sensor_frames
from hil.canbus.factory import kernel_filters
from hil.canbus.replay import ReplayBus
from hil.clock import ManualClock
from hil.drive import DriveRecord
from hil.trace.evaluate import (
    BUNDLED_LABEL,
    DAEMON_LABEL,
    RecordingError,
    card_model_version,
    cycle_stride,
    db_to_model_space,
    decode_trace,
    evaluate_recording,
    model_space_to_db,
    prediction_cycles,
    rebuild_drive,
)
from hil.trace.formats import FORMATS, load_trace, write_trace
from hil.units import DEG_PER_RAD
from service.config import DaemonConfig
from service.daemon import INPUT_MESSAGES, Daemon, model_version, open_runner
from service.predictor import CycleOutput
from tests.cli_run import run_cli

pytestmark = pytest.mark.usefixtures("torch_one_thread")

START_S = 100.0
SIM_S = 10.0
CONTRACT = load_contract()
CODEC = Codec(CONTRACT)
ID = {name: CONTRACT.message(name).frame_id for name in CONTRACT.messages}
ACCEL_LSB, RATE_LSB_DPS, WHEEL_LSB = 0.0025, 0.03125, 0.01  # the DBC's resolutions


@dataclass
class Bench:
    record: DriveRecord  # the simulated drive
    sensors: list[can.Message]
    frames: list[can.Message]  # the recording: sensors + what the daemon sent
    outputs: list[CycleOutput]  # the daemon's own cycles
    daemon: Daemon
    runner: object


def plain(msg: can.Message, **changes) -> can.Message:
    """A copy as a recorder stores it (ReplayBus's channel text has spaces, which the
    candump format cannot carry)."""
    fields = dict(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                  is_extended_id=msg.is_extended_id, data=bytes(msg.data), dlc=msg.dlc,
                  is_error_frame=msg.is_error_frame)
    fields.update(changes)
    return can.Message(**fields)


def run_daemon(runner, sensors: list[can.Message]) -> tuple[Daemon, list[can.Message]]:
    """The daemon over ``sensors`` on a replay bus; the recording of that bus."""
    cfg = DaemonConfig(interface="virtual", duration_s=SIM_S + 0.1, status_every_s=0)
    clock = ManualClock(START_S - 0.005)
    bus = ReplayBus(sensors, clock, can_filters=kernel_filters(CONTRACT, INPUT_MESSAGES))
    daemon = Daemon(cfg, runner, open_bus=lambda: bus, clock=clock, wall=clock.now,
                    history=5000)
    assert daemon.run() == 0
    return daemon, sorted([plain(m) for m in sensors] + [plain(m) for m in bus.sent],
                          key=lambda m: m.timestamp)


@pytest.fixture(scope="module")
def bench() -> Bench:
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    record = simulate(load_scenario("track_b").with_overrides(
        speed_kmh=60, total_mass_kg=5500, duration_s=SIM_S))
    sensors = list(sensor_frames(record, CODEC, start_s=START_S))
    runner = open_runner(DaemonConfig(interface="virtual"))
    daemon, frames = run_daemon(runner, sensors)
    return Bench(record, sensors, frames, list(daemon.recent), daemon, runner)


def index(frames: list[can.Message], name: str, t_s: float) -> int:
    return next(i for i, m in enumerate(frames) if m.arbitration_id == ID[name]
                and abs(m.timestamp - t_s) < 1e-6)


@pytest.fixture(scope="module")
def blf(bench, tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("trace") / "bench.blf"
    write_trace(path, bench.frames)
    return str(path)


@pytest.fixture(scope="module")
def clean(blf):
    return evaluate_recording(blf)


@pytest.fixture
def run_cli_capture(capsys, tmp_path):
    # Its finished cases kept under the test's own folder, not the working directory's.
    return lambda path, *extra: run_cli(capsys, "eval", "--trace", str(path), "--results-dir",
                                        str(tmp_path / "cases"), *extra)


# ------------------------------------------------------------------ decoding and the drive
@pytest.mark.parametrize("suffix", sorted(FORMATS))
def test_the_imu_comes_back_to_the_bus_resolution_in_every_format(bench, tmp_path, suffix):
    if FORMATS[suffix].needs:
        pytest.importorskip(FORMATS[suffix].needs)
    path = tmp_path / f"bench{suffix}"
    write_trace(path, bench.frames)
    trace = decode_trace(load_trace(path), CODEC, str(path))
    assert trace.frames == len(bench.frames) and not trace.rejected
    drive = rebuild_drive(trace, CODEC)
    rec, sim = drive.record, bench.record
    assert rec.n_samples == sim.n_samples and drive.interpolated == 0 and not drive.gaps
    assert drive.unpaired_frames == drive.repeated_samples == drive.counter_mismatches == 0
    # Exactly what a receiver of the sensor frames decodes ...
    accel, rate, wheels = decoded_signals(bench.sensors, CODEC)
    np.testing.assert_allclose(rec.imu_accel_mps2, accel, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.imu_rate_radps, rate, rtol=0, atol=1e-9)
    # ... which is the simulated IMU to the bus's quantisation (half an LSB).
    np.testing.assert_allclose(rec.imu_accel_mps2, sim.imu_accel_mps2, rtol=0,
                               atol=ACCEL_LSB / 2 + 1e-9)
    np.testing.assert_allclose(rec.imu_rate_radps * DEG_PER_RAD,
                               sim.imu_rate_radps * DEG_PER_RAD, rtol=0,
                               atol=RATE_LSB_DPS / 2 + 1e-9)
    assert np.ptp(rec.imu_accel_mps2[:, 2]) > 1.0  # a real signal, not a constant
    # Wheel speeds come with every 5th sample, and are interpolated between.
    np.testing.assert_allclose(rec.wheel_speed_mps[::5], wheels, atol=1e-9)
    np.testing.assert_allclose(rec.wheel_speed_mps[::5], sim.wheel_speed_mps[::5],
                               atol=WHEEL_LSB / 2 + 1e-9)
    np.testing.assert_allclose(rec.wheel_speed_mps[2], 0.6 * wheels[0] + 0.4 * wheels[1])
    # The truth is the IMU itself (as for a PVS drive): gravity removed, rates as sent.
    assert "truth_channels" not in rec.meta
    assert abs(rec.heave_accel_mps2.mean()) < 0.05
    np.testing.assert_array_equal(rec.pitch_rate_radps, rec.imu_rate_radps[:, 1])
    np.testing.assert_array_equal(rec.roll_rate_radps, rec.imu_rate_radps[:, 0])
    np.testing.assert_allclose(drive.sample_time_s - drive.sample_time_s[0], sim.time_s,
                               atol=2e-6)


def test_the_cycles_are_the_daemons(bench):
    counters = bench.daemon.predictor.counters
    cycles = prediction_cycles(decode_trace(bench.frames, CODEC))
    # Every cycle's four frames and the final (invalid) set; nothing left incomplete.
    assert len(cycles) == counters.cycles + 1 and cycles.incomplete == 0
    assert cycles.valid.sum() == counters.valid_cycles > 500
    assert not cycles.valid[-1]
    assert [bool(v) for v in cycles.valid[:-1]] == [o.valid for o in bench.outputs]
    np.testing.assert_allclose(cycles.time_s[:-1], [o.now_s for o in bench.outputs], atol=1e-9)
    ours = np.stack([o.energy_db.reshape(12) for o in bench.outputs if o.valid])
    np.testing.assert_allclose(cycles.energy_db[cycles.valid], ours, atol=0.026)  # 0.05 dB LSB
    assert np.isnan(cycles.energy_db[~cycles.valid]).all()
    assert cycles.reasons["ReasonWarmingUp"] == counters.reasons["ReasonWarmingUp"] > 0
    assert set(cycles.model_versions) == {model_version(bench.runner)}


def test_db_and_model_space_convert_both_ways():
    rng = np.random.default_rng(0)
    y = rng.uniform(0.01, 8.0, size=(50, 12)).astype(np.float32)
    db = model_space_to_db(y, CODEC)
    np.testing.assert_allclose(db_to_model_space(db), y, rtol=1e-5, atol=1e-6)
    # Pitch and roll travel in rad²/s² on the bus, the model's space is in deg²/s².
    assert db[0, 4] == pytest.approx(10 * math.log10(math.expm1(y[0, 4]) / DEG_PER_RAD**2),
                                     abs=1e-4)


def test_the_card_model_version_is_the_daemons(bench):
    assert card_model_version(bench.runner.card) == model_version(bench.runner)
    assert cycle_stride(5) == 1 and cycle_stride(10) == 2 and cycle_stride(1) == 1


# ------------------------------------------------------------------ evaluation
@pytest.mark.slow
def test_the_recorded_daemon_is_its_offline_model(bench, clean):
    drive, info = clean
    counters = bench.daemon.predictor.counters
    assert info.frames == len(bench.frames) and info.rejected == {}
    assert info.imu_samples == bench.record.n_samples and info.interpolated_samples == 0
    assert (info.cycles, info.valid_cycles) == (counters.cycles + 1, counters.valid_cycles)
    # The rows are the newest sample each scored cycle's prediction used.
    from hil.spectral.targets import future_band_energy

    target = future_band_energy(bench.record.modes())
    history = bench.runner.features.history_samples
    used = np.array([o.newest_sample for o in bench.outputs if o.valid])
    expected = used[(used >= history) & target.valid[used]]
    np.testing.assert_array_equal(drive.rows, expected)
    assert info.scored_rows == len(expected) > 400
    assert sum(info.dropped.values()) + info.scored_rows == info.valid_cycles
    assert list(drive.predictions) == [DAEMON_LABEL, BUNDLED_LABEL, "real-time baseline",
                                       "persistence"]
    # The daemon ran the bundled model: within the bus resolution of the offline run.
    a = info.agreement[BUNDLED_LABEL]
    assert a.max_abs_db < 0.1 and a.median_abs_db < 0.03 and a.min_pearson_r > 0.999
    assert a.model_version_matches is True
    # And so the tables say so: the same R against the truth, unlike the baselines'.
    from hil.model.train import pearson_per_channel

    r = {n: pearson_per_channel(p, drive.target) for n, p in drive.predictions.items()}
    np.testing.assert_allclose(r[DAEMON_LABEL], r[BUNDLED_LABEL], atol=0.005)
    assert np.abs(r[DAEMON_LABEL] - r["persistence"]).max() > 0.1
    assert r[DAEMON_LABEL][0] > 0.5  # heave 0-3 Hz follows the truth
    assert np.ptp(drive.predictions[DAEMON_LABEL][:, 1]) > 0.5  # and varies with the road
    assert drive.truth == "imu"
    assert BUNDLED_LABEL in info.summary() and "valid" in info.summary()


def test_the_streamed_scores_are_the_whole_recordings(bench, blf, clean):
    """The streamed path (frames digested one at a time, rows in 30 s blocks, the card's
    ONNX graph in batches) against the reference: every frame decoded into a list, the
    whole-drive maps, PyTorch. Tolerances as in tests/test_trace_stream.py."""
    from hil.model.checkpoint import load_model
    from hil.model.evaluate import evaluate_rows_reference
    from hil.model.features import FeatureConfig
    from hil.model.runner import ModelRunner
    from tests.test_trace_stream import ORT_TOLERANCE, assert_scores_close

    drive, info = clean
    model, card = load_model(bench.runner.card_path)
    torch_models = {BUNDLED_LABEL: (model, FeatureConfig.from_dict(card["features"]))}
    reference = evaluate_rows_reference(
        rebuild_drive(decode_trace(load_trace(blf), CODEC), CODEC).record, torch_models,
        drive.rows)
    streamed = dataclasses.replace(drive, predictions={
        k: v for k, v in drive.predictions.items() if k != DAEMON_LABEL})
    assert_scores_close(streamed, reference, ORT_TOLERANCE, model=BUNDLED_LABEL)
    # The daemon's dB agree with the ONNX batches as with PyTorch (0.025 dB: the bus step).
    _, with_torch = evaluate_recording(blf, torch_models, cards={BUNDLED_LABEL: card})
    a, b = info.agreement[BUNDLED_LABEL], with_torch.agreement[BUNDLED_LABEL]
    assert abs(a.max_abs_db - b.max_abs_db) < 1e-3
    assert abs(a.median_abs_db - b.median_abs_db) < 1e-3
    assert with_torch.scored_rows == info.scored_rows
    from hil.trace.evaluate import _bundled

    assert isinstance(_bundled()[0][BUNDLED_LABEL][0], ModelRunner)


@pytest.mark.slow
def test_another_model_does_not_agree(bench, blf):
    import torch

    from hil.model.checkpoint import build_network
    from hil.model.features import FeatureConfig
    from hil.model.network_config import NetworkConfig

    torch.manual_seed(0)
    card = bench.runner.card
    other = build_network(NetworkConfig.from_dict(card["network"])).eval()
    features = FeatureConfig.from_dict(card["features"])
    _, info = evaluate_recording(blf, {"untrained": (other, features)},
                                 cards={"untrained": {"weights_sha256": "00" * 32}})
    a = info.agreement["untrained"]
    assert a.max_abs_db > 1.0 and a.model_version_matches is False


@pytest.mark.slow
def test_bad_frames_and_lost_imu_frames_are_counted_not_fatal(bench, clean):
    """Frames lost or damaged on the way to the recorder (the daemon got them all)."""
    frames = [plain(m) for m in bench.frames]
    imu = {ID["ImuAccel"], ID["ImuRate"]}
    i = index(frames, "ImuAccel", START_S + 4.0)
    data = bytearray(frames[i].data)
    data[3] ^= 0x10
    frames[i] = plain(frames[i], data=bytes(data))  # bad CRC: its sample is filled
    del frames[index(frames, "ImuRate", START_S + 4.5)]  # a lost frame: its sample is filled
    gap = (START_S + 8.0 - 1e-6, START_S + 8.04 - 1e-6)  # 20 samples lost: a gap
    frames = [m for m in frames if not (m.arbitration_id in imu and gap[0] <= m.timestamp
                                        < gap[1])]
    frames += [plain(frames[0], arbitration_id=0x7AB, timestamp=START_S + 2.0),
               can.Message(timestamp=START_S + 3.0, is_error_frame=True)]
    _, info = evaluate_recording(frames, name="faulty")
    assert info.rejected == {"bad_crc": 1, "unknown_id": 1, "error_frame": 1}
    assert info.imu_samples == bench.record.n_samples
    assert info.interpolated_samples == 22 and info.unpaired_imu_frames == 2
    assert info.gaps == [(pytest.approx(8.0, abs=1e-6), 20)]
    # Rows whose windows reach the gap are not scored; the others still are. They agree
    # but near the two filled samples, which the daemon had (up to ~1 dB in the high bands).
    _, clean_info = clean
    assert info.dropped["near_a_gap"] > 0
    assert info.scored_rows + info.dropped["near_a_gap"] == clean_info.scored_rows
    assert info.agreement[BUNDLED_LABEL].median_abs_db < 0.03
    assert "faulty" in info.summary() and "bad_crc 1" in info.summary()


@pytest.mark.slow
def test_a_sample_the_daemon_lost_too_is_filled_as_the_daemon_fills_it(bench):
    sensors = list(bench.sensors)
    del sensors[index(sensors, "ImuRate", START_S + 4.5)]
    daemon, frames = run_daemon(bench.runner, sensors)
    assert daemon.predictor.counters.samples_filled == 1
    _, info = evaluate_recording(frames, name="lost")
    assert info.interpolated_samples == 1 and info.unpaired_imu_frames == 1 and not info.gaps
    assert info.valid_cycles == daemon.predictor.counters.valid_cycles
    assert info.agreement[BUNDLED_LABEL].max_abs_db < 0.1


def test_a_recording_without_predictions_or_imu_is_one_clear_error(bench, tmp_path,
                                                                  run_cli_capture):
    sensors = tmp_path / "sensors.blf"
    write_trace(sensors, [plain(m) for m in bench.sensors])
    with pytest.raises(RecordingError, match="no valid prediction cycle") as exc:
        evaluate_recording(sensors)
    assert str(sensors) in str(exc.value) and "\n" not in str(exc.value)
    warming = [m for m in bench.frames if m.timestamp < START_S + 1.0]  # never valid yet
    with pytest.raises(RecordingError, match=r"no valid prediction cycle.* \d+ cycle"):
        evaluate_recording(warming, name="warming")
    imu = {ID["ImuAccel"], ID["ImuRate"]}
    with pytest.raises(RecordingError, match="no IMU frames"):
        evaluate_recording([m for m in bench.frames if m.arbitration_id not in imu],
                           name="no-imu")
    rc, _, err = run_cli_capture(sensors)
    assert rc == 1 and str(sensors) in err and "no valid prediction cycle" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_hil_eval_trace_prints_and_writes_the_tables(bench, blf, run_cli_capture, tmp_path):
    out_json = tmp_path / "eval.json"
    rc, out, err = run_cli_capture(blf, "--json", str(out_json))
    assert rc == 0, err
    assert "track_a" not in out and "track_b" not in out  # --trace alone: no simulated runs
    assert "bench.blf" in out and "Pearson R per channel" in out
    # The report wraps its lines, and where depends on the path's length (a pytest-xdist
    # worker's temporary folder is longer): judged on the words.
    assert f"{bench.daemon.predictor.counters.valid_cycles} valid" in " ".join(out.split())
    data = json.loads(out_json.read_text())["bench.blf"]
    r = data["pearson_r"]
    assert list(r) == [DAEMON_LABEL, BUNDLED_LABEL, "real-time baseline", "persistence"]
    np.testing.assert_allclose(r[DAEMON_LABEL], r[BUNDLED_LABEL], atol=0.005)
    rec = data["recording"]
    assert rec["valid_cycles"] == bench.daemon.predictor.counters.valid_cycles
    assert rec["agreement"][BUNDLED_LABEL]["max_abs_db"] < 0.1
    assert rec["agreement"][BUNDLED_LABEL]["model_version_matches"] is True
    assert data["flat_road"] is None



def test_samples_are_placed_by_alive_counter_even_when_they_arrive_in_a_burst():
    from hil.trace.evaluate import _grid_index

    # Eight samples 2 ms apart, then a stall: the next five arrive within 0.1 ms of each
    # other (a live bus after a hiccup), one sample lost on the way (counter 12 missing),
    # then a 40 ms silence that wraps the 4-bit counter (20 samples later).
    times = np.r_[0.002 * np.arange(8), 0.030 + 0.00002 * np.arange(5), 0.070]
    counters = np.r_[np.arange(8), [8, 9, 10, 11, 13], (13 + 20) % 16]
    idx, keep, repeated, mismatches = _grid_index(times, counters, 0.002)
    assert keep.all() and repeated == 0
    assert idx.tolist() == [*range(8), 8, 9, 10, 11, 13, 33]
    assert mismatches >= 1  # the burst disagrees with its arrival times, and says so
    # A stall of 24 ms (more than half the 32 ms wrap) before one sample, then the burst
    # that catches up: one late sample, not 16 lost ones (beside a busy loop the recorder
    # stalled so, and 16 phantom samples were rebuilt per stall).
    times = np.r_[0.002 * np.arange(20), 0.040 + 0.024, 0.0641 + 0.0001 * np.arange(11),
                  0.002 * np.arange(32, 60)]
    counters = np.arange(60) % 16
    idx, keep, _, _ = _grid_index(times, counters, 0.002)
    assert keep.all() and idx.tolist() == list(range(60))
    # Sixteen samples really lost (on time before and after): a wrap, placed 16 later.
    times = 0.002 * np.r_[np.arange(20), np.arange(36, 60)]
    idx, _, _, _ = _grid_index(times, np.r_[np.arange(20), np.arange(36, 60)] % 16, 0.002)
    assert idx.tolist() == [*range(20), *range(36, 60)]
    # A sender falling steadily behind (its clock 10 % or 50 % slow over 2 s) loses nothing.
    for slow in (1.1, 1.5):
        times = 0.002 * slow * np.arange(1000)
        idx, _, _, _ = _grid_index(times, np.arange(1000) % 16, 0.002)
        assert idx.tolist() == list(range(1000)), slow
    # The same counter twice in a row is the same sample.
    idx, keep, repeated, _ = _grid_index(np.array([0.0, 0.002, 0.0021]), np.array([0, 1, 1]),
                                         0.002)
    assert keep.tolist() == [True, True, False] and repeated == 1
