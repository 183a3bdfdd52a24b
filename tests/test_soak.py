"""The soak run, short (scripts/soak.py runs it for an hour; docs/faults.md has those
figures): the daemon and the ECU as processes, the plant here, the API polled. What must
hold however long it runs: every poll answered, samples of both processes' memory and the
daemon's latency, the reports of both read back, and no decode or bus error."""

from __future__ import annotations

import json

import pytest

from hil.harness.soak import SoakConfig, format_report, run_soak

pytestmark = [pytest.mark.slow, pytest.mark.realtime]


def test_a_short_soak_reports_memory_latency_and_errors(tmp_path):
    report = run_soak(SoakConfig(duration_s=25.0, sample_every_s=5.0, out_dir=tmp_path))
    print(format_report(report))
    s = report.summary()
    assert s["track_s"] >= 24.9
    # The API answered every poll (/health may say "not ready" while warming up: 503).
    assert report.api_polls >= 30 and not report.api_errors
    assert len(report.samples) >= 3
    # Each is a live interpreter with numpy and cantools loaded (the ECU about 47 MiB since
    # it starts without asammdf's sympy and pandas), not a zero or a stale reading.
    assert all(x.daemon_rss_mib > 30 and x.ecu_rss_mib > 30 for x in report.samples)
    assert s["daemon_rss_mib"] and s["ecu_rss_mib"]
    assert [x.cycles for x in report.samples] == sorted(x.cycles for x in report.samples)
    assert s["e2e_ms_last_minute"]["p50"] is not None  # it predicted, and was timed
    # Both processes' own reports, written on their SIGINT.
    assert s["cycles"] >= 2000 and s["ecu_missed_deadlines"] is not None
    assert s["decode_errors"] == {} and s["bus"]["errors"] == {}
    saved = json.loads((tmp_path / "soak.json").read_text())
    assert saved["summary"]["api_polls"] == report.api_polls
    assert len(saved["samples"]) == len(report.samples)
