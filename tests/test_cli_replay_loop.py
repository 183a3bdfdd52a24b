"""``hil replay --loop`` from the command line: a receiver on the bus sees every pass's
alive counters continue, with no counter fault at the seams and the recorded payload."""

from __future__ import annotations

import json
import os
import signal
import threading

import can
import pytest

from hil.canbus import Codec, Decoded, FrameReceiver, RejectKind, load_contract
from hil.trace.formats import write_trace
from tests.cli_run import run_cli
from tests.test_trace_player import FOREIGN_ID, sensor_trace

#: Against the wall clock (threads, processes, real sleeps): scripts/beside_busy_loop.sh
#: runs these beside a busy loop.
pytestmark = pytest.mark.realtime


def test_replay_loop_continues_counters_across_passes(capsys, tmp_path):
    frames = sensor_trace()  # 98 ms, 115 frames
    trace = tmp_path / "loop.log"
    write_trace(trace, frames)
    channel = "cli-replay-loop"
    rx = can.Bus(interface="virtual", channel=channel)
    got: list[can.Message] = []

    def listen_then_interrupt() -> None:
        # Ctrl-C once two passes and a half have arrived; the rest is drained below.
        while (msg := rx.recv(timeout=10.0)) is not None:
            got.append(msg)
            if len(got) == len(frames) * 5 // 2:
                os.kill(os.getpid(), signal.SIGINT)
                return

    listener = threading.Thread(target=listen_then_interrupt)
    listener.start()
    try:
        rc, out, err = run_cli(capsys, "replay", str(trace), "--interface", "virtual",
                               "--iface", channel, "--loop", "--quiet", "--spin-us", "0",
                               "--json", str(tmp_path / "replay.json"))
        listener.join(timeout=15.0)
        while (msg := rx.recv(timeout=0.2)) is not None:
            got.append(msg)
    finally:
        rx.shutdown()
    assert rc == 0, err
    report = json.loads((tmp_path / "replay.json").read_text())
    assert report["interrupted"] and report["passes"] >= 3
    assert len(got) == report["sent"] >= 2 * len(frames)
    assert report["counters_rewritten"] > len(frames)
    assert "counters    " in out
    codec = Codec(load_contract())
    receiver = FrameReceiver(codec)
    for msg in got:
        receiver.receive(msg, msg.timestamp)
    assert receiver.rejects == {RejectKind.UNKNOWN_ID: sum(
        m.arbitration_id == FOREIGN_ID for m in got)}
    # The second pass carries the recording's values.
    second = got[len(frames):2 * len(frames)]
    for recorded, replayed in zip(frames, second, strict=True):
        a, b = codec.decode(recorded), codec.decode(replayed)
        if isinstance(a, Decoded):
            assert isinstance(b, Decoded) and b.values == a.values and b.name == a.name
        else:
            assert bytes(replayed.data) == bytes(recorded.data)
