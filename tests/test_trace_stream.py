"""``hil eval --trace`` streamed: the recording digested frame by frame, the rows scored in
blocks, the model in ONNX Runtime batches, against the whole-drive reference path.

The recordings here are made without a daemon: a drive's sensor frames and a prediction
cycle every 10 ms (PredHeave/Pitch/Roll with steady values, PredStatus valid, naming the
newest IMU sample), which is all the evaluation reads of a daemon. The daemon-made
recording's equality is in tests/test_trace_evaluate.py.
"""

from __future__ import annotations

import gc
import heapq
import tracemalloc

import can
import numpy as np
import pytest

from hil.canbus.bus_facts import (
    IMU_MESSAGES,
    INPUT_COUNTER_SIGNAL,
    PRED_STATUS_MESSAGE,
    PRED_VALID_SIGNAL,
    PREDICTION_MESSAGES,
)
from hil.canbus.codec import Codec, Packer
from hil.canbus.contract import load_contract
from hil.canbus.drive_frames import sensor_frames
from hil.drive import DriveRecord
from hil.model.bundled import default_model_card
from hil.model.checkpoint import load_model
from hil.model.evaluate import (
    DrivePredictions,
    evaluate_drive,
    evaluate_rows,
    evaluate_rows_reference,
    models_from_cards,
)
from hil.model.features import FeatureConfig
from hil.model.runner import ModelRunner
from hil.trace.evaluate import (
    REORDER_REJECT,
    TraceDigest,
    decode_trace,
    digest_trace,
    evaluate_recording,
)
from hil.units import GRAVITY_MPS2

pytestmark = pytest.mark.usefixtures("torch_one_thread")

CONTRACT = load_contract()
CODEC = Codec(CONTRACT)
FS = 500.0
#: ONNX Runtime against PyTorch on the same maps, model space (log(1 + E)): measured
#: 2.3e-6 on the daemon's recording; the bus carries 0.05 dB steps.
ORT_TOLERANCE = 2e-5
#: The blocks against the whole-drive maps: the same arithmetic on a narrower piece, so
#: float32 rounding of the power (and FFT rounding of the truth's CWT) only.
BLOCK_TOLERANCE = 1e-5


def noisy_drive(seconds: float, seed: int = 0) -> DriveRecord:
    """A drive whose IMU has energy in every band (filtered noise plus a few tones)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * FS)
    t = np.arange(n) / FS
    kernel = np.ones(9) / 9
    heave = np.convolve(rng.normal(0, 1.5, n), kernel, "same") + 0.8 * np.sin(2 * np.pi * 4 * t)
    pitch = np.convolve(rng.normal(0, 0.03, n), kernel, "same") + 0.02 * np.sin(2 * np.pi * t)
    roll = np.convolve(rng.normal(0, 0.02, n), kernel, "same")
    accel = np.column_stack([0.1 * heave, np.zeros(n), GRAVITY_MPS2 + heave])
    rate = np.column_stack([roll, pitch, np.zeros(n)])
    speed = 12.0 + 2.0 * np.sin(2 * np.pi * t / 40.0)
    return DriveRecord(FS, t, accel, rate, np.repeat(speed[:, None], 4, axis=1), speed,
                       heave, pitch, roll)


def prediction_frames(record: DriveRecord, start_s: float) -> list[can.Message]:
    """A valid cycle every 10 ms, 1 ms after the IMU sample it names (steady dB values)."""
    packer = Packer(CODEC)
    out = []
    step = round(CONTRACT.message(PRED_STATUS_MESSAGE).cycle_time_s * FS)
    for k, i in enumerate(range(step - 1, record.n_samples, step)):
        t = start_s + i / FS + 1e-3
        for m in PREDICTION_MESSAGES:
            values = {s: -20.0 + (k % 7) for s in CONTRACT.message(m).payload_signals}
            out.append(packer.pack(m, values, timestamp=t).message)
        status = {s: 0.0 for s in CONTRACT.message(PRED_STATUS_MESSAGE).payload_signals}
        status.update({PRED_VALID_SIGNAL: 1.0, INPUT_COUNTER_SIGNAL: float(i % 16),
                       "Horizon_ms": 500.0})
        out.append(packer.pack(PRED_STATUS_MESSAGE, status, timestamp=t).message)
    return out


def recording(seconds: float, seed: int = 0) -> list[can.Message]:
    record = noisy_drive(seconds, seed)
    return list(heapq.merge(sensor_frames(record, CODEC, start_s=50.0),
                            prediction_frames(record, 50.0), key=lambda m: m.timestamp))


@pytest.fixture(scope="module")
def torch_bundled():
    model, card = load_model(default_model_card())
    return {"PI-GCNN": (model, FeatureConfig.from_dict(card["features"]))}


@pytest.fixture(scope="module")
def ort_bundled():
    models, _ = models_from_cards((("PI-GCNN", str(default_model_card())),))
    return models


def assert_scores_close(got: DrivePredictions, want: DrivePredictions, model_tol: float,
                        model: str = "PI-GCNN") -> None:
    np.testing.assert_array_equal(got.rows, want.rows)
    np.testing.assert_allclose(got.target, want.target, rtol=0, atol=BLOCK_TOLERANCE)
    np.testing.assert_allclose(got.realised, want.realised, rtol=0, atol=BLOCK_TOLERANCE)
    assert list(got.predictions) == list(want.predictions)
    for name, pred in want.predictions.items():
        tol = model_tol if name == model else BLOCK_TOLERANCE
        np.testing.assert_allclose(got.predictions[name], pred, rtol=0, atol=tol,
                                   err_msg=name)


# ------------------------------------------------------------------ the scores are the same
def test_blocks_give_the_whole_drives_scores(torch_bundled):
    """Blocks of 7 s (five of them, edges included) against the whole-drive maps."""
    record = noisy_drive(34.0)
    whole = evaluate_drive(record, torch_bundled, stride=7)
    got = evaluate_rows(record, torch_bundled, whole.rows, block_samples=3_500)
    want = evaluate_rows_reference(record, torch_bundled, whole.rows)
    assert len(whole.rows) > 1_000
    assert_scores_close(got, want, BLOCK_TOLERANCE)
    assert_scores_close(whole, want, BLOCK_TOLERANCE)


@pytest.mark.slow  # tens of seconds: the fast loop leaves it to the suite
def test_blocks_give_the_whole_drives_ridge_and_paper_baselines(torch_bundled):
    """A simulated drive (it has a wheelbase, so the ridges score), slow enough that the
    wheelbase term reaches 0.8 s before a block, with the paper's buffered baselines and
    NON-CAUSAL ridge: blocks of 5 s against the whole-drive maps."""
    from hil.model.bundled import default_paper_ridge, default_ridge
    from hil.model.evaluate import PaperProtocol, ridge_from_file
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    record = simulate(load_scenario("dev_rough").with_overrides(speed_kmh=15.0,
                                                                duration_s=16.0))
    ridge = ridge_from_file(str(default_ridge()))
    paper = PaperProtocol(ridge_path=str(default_paper_ridge()))
    whole = evaluate_drive(record, torch_bundled, stride=11, ridge=ridge, paper=paper)
    got = evaluate_rows(record, torch_bundled, whole.rows, ridge=ridge, paper=paper,
                        block_samples=2_500)
    want = evaluate_rows_reference(record, torch_bundled, whole.rows, ridge=ridge,
                                   paper=paper)
    assert {"ridge (wheelbase term)", "ridge (wheelbase term) [NON-CAUSAL]",
            "persistence [NON-CAUSAL]"} <= set(want.predictions)
    assert_scores_close(got, want, BLOCK_TOLERANCE)
    assert_scores_close(whole, want, BLOCK_TOLERANCE)


def test_onnx_runtime_batches_give_the_per_cycle_daemon_model(torch_bundled, ort_bundled):
    """The card's ONNX graph in batches against PyTorch, and against the daemon's own
    path: one cycle at a time through ModelRunner (batch 1), the model inputs of each."""
    runner = ort_bundled["PI-GCNN"][0]
    assert isinstance(runner, ModelRunner)
    record = noisy_drive(20.0)
    rows = evaluate_drive(record, torch_bundled, stride=5).rows
    got = evaluate_rows(record, ort_bundled, rows)
    want = evaluate_rows_reference(record, torch_bundled, rows)
    assert_scores_close(got, want, ORT_TOLERANCE)
    from hil.model.evaluate import DriveInputs
    from hil.model.features import band_power_cumsum, model_inputs

    inputs = DriveInputs.of(record, runner.features)
    csum = band_power_cumsum(inputs.power, runner.features)
    single = ModelRunner(default_model_card(), threads=1)
    for j in range(0, len(rows), 97):
        x, e = model_inputs(inputs.power, rows[j:j + 1], inputs.speed_mps[rows[j:j + 1]],
                            runner.features, csum)
        one = single.predict(x, inputs.speed_mps[rows[j:j + 1]], e)[0]
        np.testing.assert_allclose(got.predictions["PI-GCNN"][j], one, rtol=0,
                                   atol=ORT_TOLERANCE)


def test_rows_outside_the_drive_are_refused(torch_bundled):
    record = noisy_drive(12.0)
    with pytest.raises(ValueError, match="rows must lie"):
        evaluate_rows(record, torch_bundled, np.array([10, record.n_samples]))


# ------------------------------------------------------------------ the frames stream
def test_the_digest_is_the_sorted_decode():
    """Streamed through the reorder buffer, the frames come out in decode_trace's stable
    time order: also where a merged log has them swapped within half a second."""
    frames = recording(12.0)
    rng = np.random.default_rng(3)
    shuffled = list(frames)
    for i in rng.choice(len(frames) - 40, 300, replace=False):
        j = i + int(rng.integers(1, 40))
        shuffled[i], shuffled[j] = shuffled[j], shuffled[i]
    for source in (frames, shuffled):
        whole = TraceDigest.of(decode_trace(source, CODEC))
        got = digest_trace(iter(source), CODEC)
        assert got.frames == whole.frames == len(frames)
        assert got.by_message == whole.by_message
        assert got.rejected == whole.rejected
        np.testing.assert_array_equal(got.imu_samples(), whole.imu_samples())
        np.testing.assert_array_equal(got.wheel_points(), whole.wheel_points())
        a, b = got.cycles(), whole.cycles()
        np.testing.assert_array_equal(a.time_s, b.time_s)
        np.testing.assert_array_equal(a.energy_db, b.energy_db)
        np.testing.assert_array_equal(a.input_counter, b.input_counter)
        assert (a.incomplete, a.reasons) == (b.incomplete, b.reasons)
        assert got.unpaired_frames == whole.unpaired_frames
    assert len(TraceDigest.of(decode_trace(frames, CODEC)).cycles()) == 1200


def test_a_frame_older_than_the_reorder_window_is_counted_not_fatal(ort_bundled):
    frames = recording(12.0)
    late = frames.pop(next(i for i, m in enumerate(frames) if m.timestamp > 55.0
                           and m.arbitration_id == CONTRACT.message(IMU_MESSAGES[0]).frame_id))
    frames.insert(next(i for i, m in enumerate(frames) if m.timestamp > 58.0), late)
    bad = can.Message(timestamp=58.5, arbitration_id=0x7FF, data=bytes(8), is_extended_id=False)
    frames.insert(next(i for i, m in enumerate(frames) if m.timestamp > 58.5), bad)
    _, info = evaluate_recording(iter(frames), ort_bundled)  # a stream, as from a file
    assert info.rejected == {REORDER_REJECT: 1, "unknown_id": 1}
    assert info.frames == len(frames)
    assert info.unpaired_imu_frames == 1  # its ImuRate partner waited for it in vain
    assert info.scored_rows > 500


# ------------------------------------------------------------------ memory does not grow
def traced_peak_bytes(frames: list[can.Message], models) -> tuple[int, int]:
    """(tracemalloc peak of evaluate_recording over the frames, rows scored). The list was
    made before tracing starts: what is measured is what the evaluation holds."""
    gc.collect()
    tracemalloc.start()
    try:
        _, info = evaluate_recording(iter(frames), models, stride=4, block_samples=5_000)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak, info.scored_rows


@pytest.mark.slow  # tens of seconds: the fast loop leaves it to the suite
def test_the_memory_of_a_long_recording_does_not_grow_with_its_length(ort_bundled):
    """A 4× longer recording: the peak grows by the rebuilt drive's per-sample columns
    (about 20 float64 values a sample) and the per-row results, not by the frames (3 a
    sample, ~1 kB each decoded) nor by whole-drive CWT maps (3 × 60 float32 causal and 3 ×
    16 complex128 per sample: ~1.5 kB). Both recordings are longer than one block and the
    CWT's reach on both sides (46.5 s with 10 s blocks), so both peak in a full block.
    (The whole-drive path grew by about 5.4 kB a sample: 2.9 GB for PVS 9's 915 s.)"""
    short = recording(50.0, seed=1)
    long = recording(200.0, seed=1)
    evaluate_recording(iter(short[:20_000]), ort_bundled)  # imports and caches: not data
    peak_1, rows_1 = traced_peak_bytes(short, ort_bundled)
    peak_4, rows_4 = traced_peak_bytes(long, ort_bundled)
    samples = (200.0 - 50.0) * FS
    assert rows_4 > 3.5 * rows_1
    growth_per_sample = (peak_4 - peak_1) / samples
    print(f"tracemalloc peak {peak_1 / 1e6:.1f} MB (50 s), {peak_4 / 1e6:.1f} MB (200 s): "
          f"{growth_per_sample:.0f} B per added sample")
    assert growth_per_sample < 400, (peak_1, peak_4, growth_per_sample)
    assert peak_4 < 2.0 * peak_1, (peak_1, peak_4)
