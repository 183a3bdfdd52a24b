"""Drives into CAN logs and back: every supported format, through python-can's own writers
and readers, gives back the frames that went in (ids, data, DLC, timing to 2 µs), and the
frames carry the drive (decoded values equal the drive to one LSB; counters and CRCs hold)."""

from __future__ import annotations

import itertools
import sys

import can
import numpy as np
import pytest

from hil.canbus.bus_facts import TRAVEL_SIGNALS
from hil.canbus.codec import Codec, Decoded
from hil.canbus.contract import load_contract
from hil.canbus.drive_frames import decoded_signals
from hil.errors import InputFileError
from hil.pvs.layout import write_pvs_folder
from hil.pvs.loader import load_pvs
from hil.trace.compare import compare_traces
from hil.trace.convert import (
    decode_counts,
    drive_frame_count,
    drive_frames,
    write_frames,
)
from hil.trace.formats import FORMATS, TraceError, load_trace, read_trace, write_trace

CODEC = Codec(load_contract())


@pytest.fixture(scope="module")
def pvs_drive(tmp_path_factory):
    folder = write_pvs_folder(tmp_path_factory.mktemp("pvs") / "PVS 3", duration_s=6.0, seed=3)
    return load_pvs(folder)


@pytest.fixture(scope="module")
def sim_drive():
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    return simulate(load_scenario("track_a").with_overrides(  # rough road from the start
        speed_kmh=60, total_mass_kg=5500, duration_s=3.0))


@pytest.mark.parametrize("suffix", list(FORMATS))
def test_a_pvs_drive_survives_every_format(tmp_path, pvs_drive, suffix):
    start_s = float(pvs_drive.meta["start_unix_s"])
    frames = list(drive_frames(pvs_drive, CODEC, start_s=start_s))
    report = write_frames(frames, tmp_path / f"drive{suffix}", CODEC)
    assert report.total == len(frames) == drive_frame_count(pvs_drive, CODEC, travel=False)
    assert report.frames == {"ImuAccel": 3000, "ImuRate": 3000, "WheelSpeeds": 600}
    back = load_trace(tmp_path / f"drive{suffix}")
    result = compare_traces(frames, back)
    assert result.equal, str(result)
    assert result.max_time_error_s < 2e-6
    if FORMATS[suffix].keeps_absolute_time:
        assert back[0].timestamp == pytest.approx(start_s, abs=1e-5)
    # What a receiver decodes from the file is the drive, to the signal resolution.
    accel, rate, wheels = decoded_signals(back, CODEC)
    np.testing.assert_allclose(accel, pvs_drive.imu_accel_mps2[::1], atol=0.0025 / 2 + 1e-9)
    np.testing.assert_allclose(np.rad2deg(rate), np.rad2deg(pvs_drive.imu_rate_radps),
                               atol=0.03125 / 2 + 1e-9)
    np.testing.assert_allclose(wheels, pvs_drive.wheel_speed_mps[::5], atol=0.005 + 1e-9)


@pytest.mark.parametrize("suffix", list(FORMATS))
def test_a_simulated_run_carries_the_travel_sensor(tmp_path, sim_drive, suffix):
    frames = list(drive_frames(sim_drive, CODEC))  # travel: because the drive has it
    counts = decode_counts(frames, CODEC)
    assert counts == {"ImuAccel": 1500, "ImuRate": 1500, "WheelSpeeds": 300,
                      "SuspensionTravel": 600}
    path = tmp_path / f"sim{suffix}"
    write_trace(path, frames)
    back = load_trace(path)
    result = compare_traces(frames, back)
    assert result.equal, str(result)
    travel = [CODEC.decode(m) for m in back if m.arbitration_id == 0x0C0]
    got_mm = np.array([[d.values[s] for s in TRAVEL_SIGNALS] for d in travel])
    # Every 5 ms: on the 500 Hz samples at 0, 10, 20 ms..., between two of them at 5, 15 ms...
    t_s = np.array([m.timestamp for m in back if m.arbitration_id == 0x0C0])
    np.testing.assert_allclose(t_s - back[0].timestamp, 0.005 * np.arange(len(t_s)),
                               atol=2e-6)  # the formats' resolution
    deflection_mm = sim_drive.extras["suspension_travel_m"] * 1e3
    want_mm = np.column_stack([np.interp(t_s, sim_drive.time_s, deflection_mm[:, w])
                               for w in range(4)])
    np.testing.assert_allclose(got_mm, want_mm, atol=0.025 + 1e-9)
    assert np.ptp(want_mm) > 5.0  # the road moves the dampers: the check is not on zeros
    # In time order, as a bus would carry them.
    assert all(b.timestamp >= a.timestamp for a, b in itertools.pairwise(back))
    # Alive counters step by one per message and every CRC checks.
    decoded = [CODEC.decode(m) for m in back]
    assert all(isinstance(d, Decoded) for d in decoded)
    for name in ("ImuAccel", "SuspensionTravel"):
        counters = [d.counter for d in decoded if d.name == name]
        assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))


def test_travel_from_a_drive_without_it_is_a_clear_error(pvs_drive):
    with pytest.raises(InputFileError, match="no suspension travel"):
        next(drive_frames(pvs_drive, CODEC, travel=True))


def test_a_trace_converts_between_formats_frame_for_frame(tmp_path, sim_drive):
    frames = list(drive_frames(sim_drive, CODEC, start_s=1_765_785_600.0))
    write_trace(tmp_path / "a.log", frames)
    report = write_frames(read_trace(tmp_path / "a.log"), tmp_path / "b.blf", CODEC)
    assert report.total == len(frames)
    write_frames(read_trace(tmp_path / "b.blf"), tmp_path / "c.asc", CODEC)
    assert compare_traces(frames, read_trace(tmp_path / "c.asc")).equal


def test_foreign_and_odd_frames_round_trip(tmp_path):
    odd = [
        can.Message(timestamp=10.0, arbitration_id=0x7FF, data=b"", is_extended_id=False),
        can.Message(timestamp=10.001, arbitration_id=0x1ABCDE0F, data=bytes(range(8))),
        can.Message(timestamp=10.0015, arbitration_id=0x123, is_remote_frame=True, dlc=4,
                    is_extended_id=False),
        can.Message(timestamp=10.002, arbitration_id=0x0A0, data=b"\x01\x02\x03",
                    is_extended_id=False),
    ]
    for suffix in (".blf", ".asc"):
        write_trace(tmp_path / f"odd{suffix}", odd)
        result = compare_traces(odd, read_trace(tmp_path / f"odd{suffix}"))
        assert result.equal, f"{suffix}: {result}"
    # The candump format as python-can writes it ('123#R') keeps no DLC for a remote frame:
    # a known limit of that format (docs/traces.md); everything else survives.
    write_trace(tmp_path / "odd.log", odd)
    back = load_trace(tmp_path / "odd.log")
    assert back[2].is_remote_frame and back[2].dlc == 0
    assert compare_traces([odd[i] for i in (0, 1, 3)], [back[i] for i in (0, 1, 3)]).equal


def test_the_comparison_finds_a_changed_byte_a_shifted_frame_and_a_lost_one():
    frames = [can.Message(timestamp=0.002 * k, arbitration_id=0x0A0, data=bytes([k] * 8),
                          is_extended_id=False) for k in range(5)]
    changed = [*frames[:2], can.Message(timestamp=0.004, arbitration_id=0x0A0,
                                         data=bytes([9] * 8), is_extended_id=False), *frames[3:]]
    assert "frame 3" in str(compare_traces(frames, changed))
    shifted = [*frames[:4], can.Message(timestamp=0.00801, arbitration_id=0x0A0,
                                         data=bytes([4] * 8), is_extended_id=False)]
    assert "frame 5" in str(compare_traces(frames, shifted))
    assert str(compare_traces(frames, frames[:4])) == "4 frames, expected 5"


def test_bad_files_give_one_line_naming_them(tmp_path):
    with pytest.raises(TraceError, match=r"unknown trace format '\.txt'"):
        load_trace(tmp_path / "drive.txt")
    with pytest.raises(TraceError, match="no such file"):
        load_trace(tmp_path / "missing.blf")
    (tmp_path / "junk.blf").write_bytes(b"not a blf file at all")
    with pytest.raises(TraceError, match=r"junk\.blf: cannot read as Vector BLF"):
        load_trace(tmp_path / "junk.blf")
    (tmp_path / "bad.log").write_text("(1.000000) vcan0 0A0#0011\n(1.001000) vcan0 0A0#zz\n")
    with pytest.raises(TraceError, match=r"bad\.log: frame 2 does not read"):
        load_trace(tmp_path / "bad.log")
    (tmp_path / "empty.log").write_text("")
    with pytest.raises(TraceError, match="no frames"):
        load_trace(tmp_path / "empty.log")


def test_a_bad_pvs_folder_is_one_clear_error(tmp_path):
    with pytest.raises(InputFileError, match="no such folder"):
        load_pvs(tmp_path / "PVS 99")
    (tmp_path / "PVS 4").mkdir()
    with pytest.raises(InputFileError, match=r"dataset_gps_mpu_left\.csv"):
        load_pvs(tmp_path / "PVS 4")


def test_an_mf4_without_asammdf_names_the_install_extra(monkeypatch, tmp_path):
    from hil.trace.formats import TraceError, trace_format

    monkeypatch.setitem(sys.modules, "asammdf", None)  # import asammdf raises ImportError
    with pytest.raises(TraceError, match=r"drive\.mf4: .*asammdf \(pip install "
                                         r"'pigcnn-hil\[mf4\]'\)"):
        trace_format(tmp_path / "drive.mf4")
