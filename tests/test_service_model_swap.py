"""Model swapping: what an upload must pass, what it must never do (run code), and the swap
itself, handed over between two cycles (deterministic, on a recorded bus)."""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path

import can
import numpy as np
import pytest

from hil.canbus.codec import Codec, Decoded, RejectKind
from hil.canbus.contract import load_contract
from hil.canbus.drive_frames import sensor_frames
from hil.canbus.factory import kernel_filters
from hil.canbus.replay import ReplayBus
from hil.clock import ManualClock
from hil.model.bundled import default_model_card
from service.config import DaemonConfig
from service.daemon import INPUT_MESSAGES, Daemon, model_version, open_runner
from service.model_swap import LoadedModel, ModelRejected, ModelSlot, onnx_sha256
from tests.onnx_models import card_for, constant_model, pickle_payload

CODEC = Codec(load_contract())
BUNDLED_ONNX = (default_model_card().parent / "model.onnx").read_bytes()
BUNDLED_CARD = default_model_card().read_bytes()


@pytest.fixture(scope="module")
def runner():
    return open_runner(DaemonConfig(interface="virtual"))


def _slot(runner, tmp_path: Path) -> ModelSlot:
    return ModelSlot(LoadedModel(runner, runner.card_path, onnx_sha256(runner), time.time(),
                                 "start"), store_dir=tmp_path / "models")


def test_a_valid_upload_is_stored_under_our_names_and_queued(runner, tmp_path):
    slot = _slot(runner, tmp_path)
    graph = constant_model(2.0)
    model = slot.install_upload(card_for(graph), graph)
    assert slot.pending is model and model.source == "upload"
    assert model.card_path.parent.parent == tmp_path / "models"
    assert sorted(p.name for p in model.card_path.parent.iterdir()) == ["model.json",
                                                                         "model.onnx"]
    assert model.p99_latency_s is not None and model.p99_latency_s < 0.1
    assert not list((tmp_path / "models").glob(".upload-*"))  # no temporary left behind
    # The cycle's side: one take, then nothing; active and previous move along.
    assert slot.take() is model and slot.take() is None
    assert slot.active is model and slot.previous.source == "start" and slot.swaps == 1
    back = slot.request_rollback()
    assert slot.take() is back and slot.active.sha256 == onnx_sha256(runner)


def test_old_uploads_are_deleted_but_never_one_in_use(runner, tmp_path):
    slot = _slot(runner, tmp_path)
    slot.keep_uploads = 1
    models = []
    for value in (1.0, 2.0, 3.0, 4.0):
        graph = constant_model(value)
        models.append(slot.install_upload(card_for(graph), graph))
        assert slot.take() is models[-1]
    graph = constant_model(5.0)
    shadow = slot.prepare_upload(card_for(graph), graph, source="shadow")
    stored = set((tmp_path / "models").iterdir())
    # In use: the active (4.0), the previous (3.0), the shadow; kept: the newest other one.
    in_use = {models[3].card_path.parent, models[2].card_path.parent,
              shadow.card_path.parent}
    assert in_use <= stored and len(stored) == 3 + 1
    assert models[1].card_path.parent in stored and models[0].card_path.parent not in stored
    back = slot.request_rollback()  # the previous one is still on disk to roll back to
    assert slot.take() is back and back.card_path.is_file()


@pytest.mark.parametrize("case, message", [
    ("corrupt", "does not load"),
    ("truncated", "does not load"),
    ("hash", "is not the card's"),
    ("not_json", "not JSON"),
    ("no_onnx", "names no ONNX graph"),
    ("nan", "non-finite"),
    ("wrong_shape", "input maps are"),
    ("other_features", "feature config differs"),
    ("pickle", "pickle"),
    ("too_big", "over the limit"),
])
def test_bad_uploads_are_refused_with_the_reason_and_the_old_model_stays(
        runner, tmp_path, case, message):
    slot = _slot(runner, tmp_path)
    slot.max_upload_bytes = 2_000_000
    graph = constant_model(1.0)
    card = card_for(graph)
    if case == "corrupt":
        graph = bytes(np.random.default_rng(1).integers(0, 256, 4000, dtype=np.uint8))
        card = card_for(graph)
    elif case == "truncated":
        graph = BUNDLED_ONNX[: len(BUNDLED_ONNX) // 2]
        card = card_for(graph)
    elif case == "hash":
        card = card_for(constant_model(3.0))
    elif case == "not_json":
        card = b"\x00not json"
    elif case == "no_onnx":
        card = b'{"name": "x"}'
    elif case == "nan":
        graph = constant_model(math.nan)
        card = card_for(graph)
    elif case == "wrong_shape":
        graph = constant_model(1.0, n_columns=16)
        card = card_for(graph)
    elif case == "other_features":
        card = card_for(graph, n_columns=16)
    elif case == "pickle":
        graph = pickle_payload(str(tmp_path / "owned"))
        card = card_for(graph)
    elif case == "too_big":
        graph = BUNDLED_ONNX * 8
    with pytest.raises(ModelRejected, match=message):
        slot.install_upload(card, graph)
    assert slot.pending is None and slot.take() is None
    assert slot.active.source == "start"
    assert not list((tmp_path / "models").glob("*"))  # nothing kept, no temporary left
    assert not (tmp_path / "owned").exists()


def test_a_non_causal_upload_is_refused_by_the_runner_and_the_old_model_stays(runner,
                                                                             tmp_path):
    slot = _slot(runner, tmp_path)
    graph = constant_model(2.0)
    with pytest.raises(ModelRejected) as exc:
        slot.install_upload(card_for(graph, right_buffer_s=0.5), graph)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("model.json: ") and "NON-CAUSAL" in msg
    assert "live bus" in msg and str(tmp_path) not in msg  # the store's path stays hidden
    assert slot.pending is None and slot.active.source == "start" and slot.rejected == 1


def test_a_pickle_is_never_unpickled_even_behind_a_valid_looking_card(runner, tmp_path):
    """The payload creates a file when unpickled; the upload path never unpickles."""
    target = tmp_path / "created-by-pickle"
    payload = pickle_payload(str(target))
    import pickle

    slot = _slot(runner, tmp_path)
    for card in (card_for(payload), card_for(payload, n_columns=32)):
        with pytest.raises(ModelRejected):
            slot.install_upload(card, payload)
    assert not target.exists()
    pickle.loads(payload)  # the payload is real: unpickling it does create the file
    assert target.exists()


# ------------------------------------------------------------ the swap in the cycle
START_S, SIM_S = 100.0, 4.0


class _SwapAt(ReplayBus):
    """A recorded bus that, when its clock passes ``at_s``, calls ``action`` once (the API
    thread's upload, here inline so the run stays deterministic)."""

    def __init__(self, frames, clock, at_s: float, action, **kw) -> None:  # type: ignore[no-untyped-def]
        super().__init__(frames, clock, **kw)
        self.at_s, self.action, self.fired_at = at_s, action, None

    def recv(self, timeout=None):  # type: ignore[no-untyped-def]
        if self.fired_at is None and self.clock.now() >= self.at_s:
            self.fired_at = self.clock.now()
            self.action()
        return super().recv(timeout)


FLOOD_FPS = 4000  # unrelated frames: about a classic 500 kbit/s bus's worth


@pytest.mark.slow
@pytest.mark.parametrize("flood", [False, True], ids=["quiet", "flood"])
def test_the_swap_lands_between_two_cycles_and_loses_none(runner, flood):
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    record = simulate(load_scenario("track_b").with_overrides(
        speed_kmh=60, total_mass_kg=5500, duration_s=SIM_S))
    frames = list(sensor_frames(record, CODEC, start_s=START_S))
    end_s = START_S - 0.005 + SIM_S  # the daemon's last deadline: frames after it unread
    n_inputs = sum(m.timestamp < end_s for m in frames)
    if flood:  # 4000 frames/s of a foreign id for the 2 s around the swap, unfiltered:
        # the daemon's listener decodes and counts every one of them
        n = 2 * FLOOD_FPS
        frames += [can.Message(timestamp=START_S + 1.5 + k / FLOOD_FPS, arbitration_id=0x123,
                               is_extended_id=False, data=bytes(8)) for k in range(n)]
        frames.sort(key=lambda m: m.timestamp)
    clock = ManualClock(end_s - SIM_S)
    cfg = DaemonConfig(interface="virtual", duration_s=SIM_S, status_every_s=0,
                       kernel_filters=not flood)
    graph = constant_model(2.0)
    holder: dict[str, Daemon] = {}
    swap_s = START_S + 2.5  # after the first full window: valid before and after
    bus = _SwapAt(frames, clock, swap_s,
                  lambda: holder["d"].models.install_upload(card_for(graph), graph),
                  can_filters=None if flood else kernel_filters(CODEC.contract,
                                                                INPUT_MESSAGES))
    daemon = Daemon(cfg, runner, open_bus=lambda: bus, clock=clock, wall=clock.now)
    holder["d"] = daemon
    assert daemon.run() == 0
    assert daemon.models.swaps == 1 and daemon.keeper.missed_total == 0
    # Every input frame stored, every flood frame counted as what it is, and no input fault.
    assert sum(daemon.store.stored.values()) == n_inputs
    assert dict(daemon.receiver.rejects) == ({RejectKind.UNKNOWN_ID: 2 * FLOOD_FPS}
                                             if flood else {})
    assert not daemon.predictor.counters.faults
    # The swap cycle's own work (real time: the upload was validated before it, inline)
    # is an ordinary cycle's: far inside the period.
    (rec,) = daemon.swap_log
    assert rec.missed_after == rec.missed_before == 0
    if not flood:  # under a flood its time is the benchmark's: hil bench swap --flood
        assert rec.cycle_s < 0.5 * cfg.cycle_s
    print(f"swap cycle {rec.cycle_s * 1e3:.3f} ms; inference p50 "
          f"{daemon.latency.stages['inference'].percentile(50) * 1e3:.3f} ms")
    status = [d for d in map(CODEC.decode, bus.sent)
              if isinstance(d, Decoded) and d.name == "PredStatus"]
    status_sent_s = [m.timestamp for m in bus.sent if m.arbitration_id == 0x203]
    heave = [d for d in map(CODEC.decode, bus.sent)
             if isinstance(d, Decoded) and d.name == "PredHeave"]
    versions = [int(s.values["ModelVersion"]) for s in status[:-1]]
    new_version = model_version(daemon.runner)
    assert new_version != model_version(runner)
    first_new = versions.index(new_version)
    # One switch, never back, at the first cycle after the upload; no cycle lost.
    assert set(versions[:first_new]) == {model_version(runner)}
    assert set(versions[first_new:]) == {new_version}
    assert status_sent_s[first_new - 1] < bus.fired_at <= status_sent_s[first_new]
    assert all((b.counter - a.counter) % 16 == 1 for a, b in itertools.pairwise(status))
    # Valid on both sides of the swap, and the new model's numbers from that cycle on:
    # log(1 + E) = 2 in every channel -> E = e^2 - 1 -> 10 log10(E) dB.
    assert status[first_new - 1].values["PredValid"] == 1 == status[first_new].values[
        "PredValid"]
    want_db = 10 * math.log10(math.e ** 2 - 1)
    got = [heave[first_new].values[f"Heave_{b}_dB"] for b in ("0_3Hz", "3_8Hz")]
    assert got == pytest.approx([want_db, want_db], abs=0.05)
    assert heave[first_new - 1].values["Heave_0_3Hz_dB"] != pytest.approx(want_db, abs=0.05)
