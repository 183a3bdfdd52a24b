"""SIGKILL of the daemon mid-run and a restart (``hil bench restart``'s run, short): the new
process predicts again after one input window, and the ECU covers the gap with a fallback
and returns to preview. The figures are the benchmark's (docs/faults.md); here, behaviour."""

from __future__ import annotations

import pytest

from hil.harness.restart import format_restart, run_restart
from tests.onnx_models import bundled_window_s

pytestmark = [pytest.mark.slow, pytest.mark.realtime]


def test_killed_daemon_restarts_and_the_ecu_covers_the_gap(tmp_path):
    r = run_restart(drive_s=40.0, out_dir=tmp_path)
    print(format_restart(r))
    window_s = bundled_window_s()
    # Valid again once the new process has a window of IMU samples, not before: its first
    # frame is invalid (warming up), and it cannot have a window sooner than one window
    # after it started. It stores samples from its bus opening, before its first cycle, so
    # "first frame to valid" alone may be shorter than a window (1.24 s seen under load).
    assert r["first_frame_valid"] is False
    assert r["start_to_valid_s"] >= window_s - 0.05
    assert r["first_frame_to_valid_s"] > 0.5 * window_s
    assert r["valid_gap_s"] >= r["startup_s"] + r["first_frame_to_valid_s"] - 0.05
    # The ECU left preview in the gap, well before the new daemon came back, for a fallback,
    # and returned to preview after the predictions did.
    assert r["ecu_left_preview_after_s"] is not None
    assert r["ecu_left_preview_after_s"] < r["valid_gap_s"] / 2
    assert r["ecu_mode_in_gap"] in ("skyhook", "failsafe")
    assert r["ecu_preview_again_after_valid_s"] >= 0.4  # its healthy half second first
    assert (tmp_path / "daemon-2.log").read_text().count("hil run") >= 1
