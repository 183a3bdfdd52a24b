"""FrameReceiver: per-stream alive counter, E2E state machine, freshness and reject counts."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import can
import pytest

from hil.canbus import (
    Codec,
    Decoded,
    FrameReceiver,
    Packer,
    Rejected,
    RejectKind,
    load_contract,
)
from hil.canbus.e2e import CheckStatus, StreamState
from tests.dbc_edits import unprotected_heartbeat_dbc

ACCEL = {"AccelX_mps2": 0.5, "AccelY_mps2": -0.25, "AccelZ_mps2": 9.81}
RATE = {"RateX_dps": 1.0, "RateY_dps": -2.0, "RateZ_dps": 0.5}
DT = 0.002  # ImuAccel cycle time


def _frames(codec: Codec, n: int, name: str = "ImuAccel") -> list[can.Message]:
    packer = Packer(codec)
    values = ACCEL if name == "ImuAccel" else RATE
    return [packer.pack(name, values, timestamp=i * DT).message for i in range(n)]


def _corrupt(msg: can.Message, byte: int = 4, mask: int = 0x10) -> can.Message:
    data = bytearray(msg.data)
    data[byte] ^= mask
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(data),
                       is_extended_id=False, timestamp=msg.timestamp)


def _state(rx: FrameReceiver, name: str = "ImuAccel", now: float = 0.0) -> StreamState:
    return rx.health(name, now).state


def _make_valid(rx: FrameReceiver, frames: list[can.Message]) -> None:
    """Feed genuine frames one cycle apart; the stream must accept them all and be VALID."""
    for i, frame in enumerate(frames):
        assert isinstance(rx.receive(frame, now_s=i * DT), Decoded), i
    assert _state(rx) is StreamState.VALID


def _untouched(rx: FrameReceiver) -> None:
    for name in rx.stream_names():
        h = rx.health(name, 1.0)
        assert h.state is StreamState.NODATA, name
        assert (h.frames_ok, h.frames_rejected, h.age_s, h.fresh) == (0, 0, None, False), name
        assert rx.state_transitions(name) == 0, name


# ---------------------------------------------------------------------- stream setup
def test_every_protected_message_has_a_stream(codec: Codec) -> None:
    rx = FrameReceiver(codec)
    assert sorted(rx.stream_names()) == sorted(codec.contract.messages)
    _untouched(rx)
    assert rx.rejects == Counter()


# ------------------------------------------------------------------ counter and state
def test_first_frame_initial_then_ok_and_valid_after_three(codec: Codec) -> None:
    rx = FrameReceiver(codec)
    frames = _frames(codec, 4)
    assert _state(rx) is StreamState.NODATA
    statuses, states = [], []
    for i, msg in enumerate(frames):
        result = rx.receive(msg, now_s=i * DT)
        assert isinstance(result, Decoded), result
        assert result.name == "ImuAccel"
        assert result.counter == i
        statuses.append(result.e2e_status)
        states.append(_state(rx, now=i * DT))
    assert statuses == [CheckStatus.INITIAL, CheckStatus.OK, CheckStatus.OK, CheckStatus.OK]
    assert states == [StreamState.INIT, StreamState.INIT, StreamState.VALID, StreamState.VALID]
    assert rx.state_transitions("ImuAccel") == 2
    h = rx.health("ImuAccel", 3 * DT)
    assert (h.frames_ok, h.frames_rejected) == (4, 0)
    assert rx.accepted["ImuAccel"] == 4
    assert rx.rejects == Counter()


def test_counter_wraps_without_errors(codec: Codec) -> None:
    rx = FrameReceiver(codec)
    results = [rx.receive(m, now_s=i * DT) for i, m in enumerate(_frames(codec, 40))]
    assert all(isinstance(r, Decoded) for r in results)
    assert [r.e2e_status for r in results[1:]] == [CheckStatus.OK] * 39
    assert [r.counter for r in results] == [i % 16 for i in range(40)]
    assert _state(rx) is StreamState.VALID
    assert rx.rejects == Counter()


def test_drops_resync_and_recovery(codec: Codec) -> None:
    rx = FrameReceiver(codec)
    frames = _frames(codec, 30)
    t = 0.0

    def send(i: int) -> Decoded | Rejected:
        nonlocal t
        t += DT
        return rx.receive(frames[i], now_s=t)

    for i in range(3):
        assert isinstance(send(i), Decoded)
    assert _state(rx) is StreamState.VALID

    # one frame lost (3 skipped): delta 2 is within max_delta 2
    result = send(4)
    assert isinstance(result, Decoded)
    assert result.e2e_status is CheckStatus.OK_SOME_LOST
    assert _state(rx) is StreamState.VALID
    result = send(5)
    assert isinstance(result, Decoded) and result.e2e_status is CheckStatus.OK

    # three frames lost (6, 7, 8): delta 4 > max_delta 2
    result = send(9)
    assert isinstance(result, Rejected)
    assert result.kind is RejectKind.COUNTER_JUMP
    assert result.frame_id == 0x0A0
    assert "ImuAccel" in result.detail
    assert _state(rx) is StreamState.INVALID
    assert not rx.health("ImuAccel", t).valid

    # the counter resynchronised on frame 9: the next 7 good frames are not yet enough
    for i in range(10, 17):
        result = send(i)
        assert isinstance(result, Decoded), i
        assert result.e2e_status is CheckStatus.OK, i
        assert _state(rx) is StreamState.INVALID, i
    result = send(17)  # the 8th consecutive good frame
    assert isinstance(result, Decoded)
    assert _state(rx) is StreamState.VALID
    assert rx.health("ImuAccel", t).valid
    assert rx.rejects == Counter({RejectKind.COUNTER_JUMP: 1})
    h = rx.health("ImuAccel", t)
    assert (h.frames_ok, h.frames_rejected) == (3 + 2 + 8, 1)


def test_duplicate_is_repeated(codec: Codec) -> None:
    rx = FrameReceiver(codec)
    frames = _frames(codec, 6)
    _make_valid(rx, frames[:4])
    result = rx.receive(frames[3], now_s=4 * DT)
    assert isinstance(result, Rejected)
    assert result.kind is RejectKind.REPEATED
    assert result.frame_id == 0x0A0
    assert _state(rx) is StreamState.INVALID
    # the original sequence continues normally
    result = rx.receive(frames[4], now_s=5 * DT)
    assert isinstance(result, Decoded) and result.e2e_status is CheckStatus.OK
    assert rx.rejects == Counter({RejectKind.REPEATED: 1})


def test_bad_crc_invalidates_the_stream(codec: Codec) -> None:
    rx = FrameReceiver(codec)
    frames = _frames(codec, 14)
    _make_valid(rx, frames[:4])
    result = rx.receive(_corrupt(frames[4]), now_s=4 * DT)
    assert isinstance(result, Rejected)
    assert result.kind is RejectKind.BAD_CRC
    assert _state(rx) is StreamState.INVALID
    h = rx.health("ImuAccel", 4 * DT)
    assert (h.frames_ok, h.frames_rejected) == (4, 1)
    assert not h.valid
    # the genuine frame 4 still follows frame 3: the bad frame did not move the counter
    result = rx.receive(frames[4], now_s=5 * DT)
    assert isinstance(result, Decoded) and result.e2e_status is CheckStatus.OK
    for i in range(5, 11):
        assert isinstance(rx.receive(frames[i], now_s=(i + 1) * DT), Decoded)
        assert _state(rx) is StreamState.INVALID
    rx.receive(frames[11], now_s=12 * DT)  # 8th good frame since the error
    assert _state(rx) is StreamState.VALID
    assert rx.rejects == Counter({RejectKind.BAD_CRC: 1})


def test_reject_counts_are_exact(codec: Codec) -> None:
    rx = FrameReceiver(codec)
    frames = _frames(codec, 20)
    sequence = [
        frames[0], frames[1], frames[2],
        frames[2],  # REPEATED
        _corrupt(frames[3]),  # BAD_CRC
        frames[3],
        frames[3],  # REPEATED
        frames[8],  # COUNTER_JUMP (delta 5)
        frames[9],
        _corrupt(frames[10], byte=0, mask=0x01),  # BAD_CRC (the CRC byte itself)
        frames[10],
        frames[11],
        frames[15],  # COUNTER_JUMP (delta 4)
        can.Message(arbitration_id=0x0A0, data=bytes(7), is_extended_id=False),  # WRONG_DLC
        can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False),  # UNKNOWN_ID
    ]
    kinds = []
    for i, msg in enumerate(sequence):
        result = rx.receive(msg, now_s=i * DT)
        kinds.append(result.kind if isinstance(result, Rejected) else None)
    assert kinds == [None, None, None, RejectKind.REPEATED, RejectKind.BAD_CRC, None,
                     RejectKind.REPEATED, RejectKind.COUNTER_JUMP, None, RejectKind.BAD_CRC,
                     None, None, RejectKind.COUNTER_JUMP, RejectKind.WRONG_DLC,
                     RejectKind.UNKNOWN_ID]
    assert rx.rejects == Counter({RejectKind.REPEATED: 2, RejectKind.BAD_CRC: 2,
                                  RejectKind.COUNTER_JUMP: 2, RejectKind.WRONG_DLC: 1,
                                  RejectKind.UNKNOWN_ID: 1})
    h = rx.health("ImuAccel", len(sequence) * DT)
    assert h.frames_ok == 7
    assert h.frames_rejected == 7  # every reject except the unknown id
    assert h.state is StreamState.INVALID
    assert rx.accepted == Counter({"ImuAccel": 7})


def test_streams_are_independent(codec: Codec) -> None:
    rx = FrameReceiver(codec)
    accel, rate = _frames(codec, 12, "ImuAccel"), _frames(codec, 12, "ImuRate")
    for i in range(12):
        a = rx.receive(accel[i], now_s=i * DT)
        r = rx.receive(rate[i], now_s=i * DT)
        assert isinstance(a, Decoded) and isinstance(r, Decoded), i
        assert a.counter == r.counter == i  # same counter on two streams is no repeat
    assert _state(rx, "ImuAccel") is _state(rx, "ImuRate") is StreamState.VALID
    # an error on ImuAccel leaves ImuRate alone
    assert isinstance(rx.receive(_corrupt(_frames(codec, 1)[0]), now_s=0.1), Rejected)
    assert _state(rx, "ImuAccel") is StreamState.INVALID
    assert _state(rx, "ImuRate") is StreamState.VALID
    assert rx.health("ImuRate", 11 * DT).frames_rejected == 0
    assert _state(rx, "PredHeave") is StreamState.NODATA


# ------------------------------------------------------------------------- freshness
def test_freshness_uses_the_injected_clock(codec: Codec) -> None:
    rx = FrameReceiver(codec)
    frames = _frames(codec, 3)  # message timestamps 0, 0.002, 0.004: not the clock
    h = rx.health("ImuAccel", 100.0)
    assert (h.fresh, h.age_s, h.valid) == (False, None, False)
    for i, msg in enumerate(frames):
        rx.receive(msg, now_s=100.0 + i * DT)
    last = 100.0 + 2 * DT
    timeout = 3 * 0.002  # 3 cycles of 2 ms

    h = rx.health("ImuAccel", last)
    assert h.state is StreamState.VALID
    assert h.age_s == pytest.approx(0.0)
    assert h.fresh and h.valid

    h = rx.health("ImuAccel", last + 0.0059)
    assert h.age_s == pytest.approx(0.0059)
    assert h.fresh and h.valid

    h = rx.health("ImuAccel", last + timeout + 0.0001)
    assert h.age_s == pytest.approx(0.0061)
    assert not h.fresh
    assert h.state is StreamState.VALID
    assert not h.valid  # valid needs fresh too

    # a new frame makes it fresh again
    rx.receive(_frames(codec, 4)[3], now_s=last + 0.05)
    h = rx.health("ImuAccel", last + 0.0501)
    assert h.fresh and h.valid
    assert h.age_s == pytest.approx(0.0001)


def test_fresh_but_not_valid_while_init(codec: Codec) -> None:
    rx = FrameReceiver(codec)
    rx.receive(_frames(codec, 1)[0], now_s=5.0)
    h = rx.health("ImuAccel", 5.001)
    assert h.fresh
    assert h.state is StreamState.INIT
    assert not h.valid


def test_rejected_crc_frame_does_not_refresh(codec: Codec) -> None:
    rx = FrameReceiver(codec)
    frames = _frames(codec, 3)
    for i, msg in enumerate(frames):
        rx.receive(msg, now_s=i * DT)
    rx.receive(_corrupt(frames[2]), now_s=1.0)
    h = rx.health("ImuAccel", 1.0)
    assert h.age_s == pytest.approx(1.0 - 2 * DT)
    assert not h.fresh


@pytest.mark.parametrize("name", sorted(m.name for m in load_contract().db.messages))
def test_timeout_is_three_cycle_times(codec: Codec, name: str) -> None:
    spec = codec.contract.message(name)
    rx = FrameReceiver(codec)
    names = spec.payload_signals
    values = {}
    message = codec.contract.cantools_message(name)
    for sig in names:
        s = message.get_signal_by_name(sig)
        values[sig] = s.minimum
    msg = Packer(codec).pack(name, values).message
    assert isinstance(rx.receive(msg, now_s=10.0), Decoded)
    timeout = 3 * spec.cycle_time_s
    assert rx.health(name, 10.0 + 0.99 * timeout).fresh
    assert not rx.health(name, 10.0 + 1.01 * timeout).fresh
    # timeout_cycles scales it
    rx2 = FrameReceiver(codec, timeout_cycles=10)
    rx2.receive(msg, now_s=10.0)
    assert rx2.health(name, 10.0 + 9.9 * spec.cycle_time_s).fresh
    assert not rx2.health(name, 10.0 + 10.1 * spec.cycle_time_s).fresh


# ------------------------------------------------------------------------------ replay
def test_replay_attack_is_caught(codec: Codec) -> None:
    rx = FrameReceiver(codec)
    frames = _frames(codec, 20)
    _make_valid(rx, frames[:10])

    replay = rx.receive(frames[4], now_s=10 * DT)  # genuine bytes, valid CRC, old counter
    assert isinstance(replay, Rejected)
    assert replay.kind is RejectKind.COUNTER_JUMP
    nxt = rx.receive(frames[10], now_s=11 * DT)  # the receiver resynced to the replayed 4
    assert isinstance(nxt, Rejected)
    assert nxt.kind is RejectKind.COUNTER_JUMP
    assert rx.rejects == Counter({RejectKind.COUNTER_JUMP: 2})
    assert _state(rx) is StreamState.INVALID
    nxt = rx.receive(frames[11], now_s=12 * DT)
    assert isinstance(nxt, Decoded) and nxt.e2e_status is CheckStatus.OK
    assert rx.rejects == Counter({RejectKind.COUNTER_JUMP: 2})


# ----------------------------------------------------------- frames outside the streams
def test_unknown_ids_touch_no_stream(codec: Codec) -> None:
    rx = FrameReceiver(codec)
    for frame_id in (0x000, 0x123, 0x7FF, 0x0A2):
        result = rx.receive(can.Message(arbitration_id=frame_id, data=bytes(8),
                                        is_extended_id=False), now_s=1.0)
        assert isinstance(result, Rejected) and result.kind is RejectKind.UNKNOWN_ID
    _untouched(rx)
    assert rx.rejects == Counter({RejectKind.UNKNOWN_ID: 4})
    assert rx.accepted == Counter()


def test_unknown_ids_do_not_disturb_a_valid_stream(codec: Codec) -> None:
    rx = FrameReceiver(codec)
    frames = _frames(codec, 8)
    for i in range(4):
        rx.receive(frames[i], now_s=i * DT)
        rx.receive(can.Message(arbitration_id=0x321, data=bytes(8), is_extended_id=False),
                   now_s=i * DT)
    assert _state(rx) is StreamState.VALID
    assert rx.health("ImuAccel", 0.0).frames_rejected == 0
    assert rx.state_transitions("ImuAccel") == 2


def _unprotected_receiver(tmp_path: Path) -> FrameReceiver:
    path = unprotected_heartbeat_dbc(tmp_path, "receiver_unprotected.dbc")
    return FrameReceiver(Codec(load_contract(path)))


def test_unprotected_message_has_no_stream(tmp_path: Path) -> None:
    rx = _unprotected_receiver(tmp_path)
    assert "PredHeartbeat" not in rx.stream_names()
    assert len(rx.stream_names()) == 10
    for _ in range(3):  # the same bytes again are no REPEATED: nothing checks a counter
        result = rx.receive(can.Message(arbitration_id=0x3F0, data=bytes([0, 1, 5, 0]),
                                        is_extended_id=False), now_s=1.0)
        assert isinstance(result, Decoded), result
        assert result.e2e_status is None
        assert result.values["Uptime_s"] == 5
    assert rx.accepted == Counter({"PredHeartbeat": 3})
    assert rx.rejects == Counter()
    with pytest.raises(KeyError):
        rx.health("PredHeartbeat", 1.0)
    _untouched(rx)


def test_rejected_unprotected_frames_touch_no_stream(tmp_path: Path) -> None:
    rx = _unprotected_receiver(tmp_path)
    short = can.Message(arbitration_id=0x3F0, data=bytes(3), is_extended_id=False)
    long = can.Message(arbitration_id=0x3F0, data=bytes(8), is_extended_id=False)
    out_of_range = can.Message(arbitration_id=0x3F0, data=bytes([0, 0x70, 0, 0]),
                               is_extended_id=False)  # PredictorState raw 7 > 3
    kinds = [rx.receive(m, now_s=1.0) for m in (short, long, out_of_range)]
    assert [getattr(k, "kind", None) for k in kinds] == [
        RejectKind.WRONG_DLC, RejectKind.WRONG_DLC, RejectKind.OUT_OF_RANGE]
    assert rx.rejects == Counter({RejectKind.WRONG_DLC: 2, RejectKind.OUT_OF_RANGE: 1})
    _untouched(rx)


@pytest.mark.parametrize("flags", [{"is_extended_id": True},
                                   {"is_extended_id": False, "is_error_frame": True}],
                         ids=["extended_id", "error_frame"])
def test_foreign_frame_types_do_not_touch_a_stream(codec: Codec, flags: dict) -> None:
    rx = FrameReceiver(codec)
    frames = _frames(codec, 4)
    _make_valid(rx, frames[:4])
    foreign = can.Message(arbitration_id=0x0A0, data=bytes(frames[3].data), **flags)
    result = rx.receive(foreign, now_s=4 * DT)
    assert isinstance(result, Rejected)
    assert _state(rx) is StreamState.VALID
    assert rx.health("ImuAccel", 4 * DT).frames_rejected == 0


def test_a_silence_restarts_the_counter_check(codec: Codec) -> None:
    """After a silence as long as the counter's wrap (16 periods) the counter cannot tell
    the frames it missed from a jump: the first frame starts the check afresh, as E2E
    profile 2 resynchronises; the silence itself is stale input, not a counter fault. A
    shorter hole is still judged."""
    rx = FrameReceiver(codec)
    frames = _frames(codec, 40)
    _make_valid(rx, frames[:5])
    # 16 frames later the counter is back where it was: without the restart, "repeated".
    back = rx.receive(frames[20], now_s=4 * DT + 0.1)
    assert isinstance(back, Decoded) and back.e2e_status is CheckStatus.INITIAL
    assert not rx.rejects
    # A hole of 15 periods (14 frames lost) is still a jump.
    jump = rx.receive(frames[35], now_s=4 * DT + 0.1 + 15 * DT)
    assert isinstance(jump, Rejected) and jump.kind is RejectKind.COUNTER_JUMP


def test_a_frozen_counter_stays_repeated_however_long(codec: Codec) -> None:
    """A sender repeating its counter keeps sending: no silence, so no restart; every
    frame after the first is a repeat (and the stream is not kept fresh by them)."""
    rx = FrameReceiver(codec)
    frames = _frames(codec, 5)
    _make_valid(rx, frames)
    kinds = [getattr(rx.receive(frames[-1], now_s=(5 + k) * DT), "kind", None)
             for k in range(40)]
    assert kinds == [RejectKind.REPEATED] * 40
    assert not rx.health("ImuAccel", 45 * DT).fresh
