"""``hil bench``: the CWT case runs and compares like with like (the timing itself is the
benchmark's to report, not a test's to assert)."""

from __future__ import annotations

import pytest

from hil.harness.bench import bench_cwt, bench_ecu, format_cwt, format_ecu


def test_cwt_bench_checks_equality_with_the_offline_map():
    result = bench_cwt(cycles=40)
    assert result["max_rel_diff_vs_offline"] < 1e-5
    assert result["window_samples"] == 676 and result["scales"] == 60
    assert result["incremental_per_cycle_s"] > 0 and result["pywt_cwt_fft_per_window_s"] > 0
    line = format_cwt(result)
    assert "speed-up" in line and "676-sample window" in line


@pytest.mark.slow
def test_swap_bench_swaps_through_the_real_api_server():
    """``hil bench swap`` for a few seconds: uvicorn on loopback, the client's uploads and
    rollbacks all accepted and each swapped in at one cycle (timing is the bench's report,
    not asserted here)."""
    from hil.harness.bench import bench_daemon, format_swaps

    result = bench_daemon(5.0, cpu=None, swap_every_s=0.5)
    sw = result["swaps"]
    assert sw["failed"] == [] and sw["swaps"] >= 4 and sw["requests"] > 20
    assert 0 < sw["swap_cycle_p50_s"] <= sw["swap_cycle_max_s"]
    # One in-flight window per request (each from the request to after the swap cycle).
    windows = sw["in_swap_windows"]
    assert len(windows) == sw["swaps"]
    assert [w["request"] for w in windows[:2]] == ["upload", "rollback"]
    assert sw["in_swap_missed"] == sum(w["missed"] for w in windows)
    assert "while a swap was in flight" in format_swaps(sw)
    assert result["not_received"] == 0 and result["cycles"] > 300


def test_ecu_bench_times_every_cycle_of_the_loop():
    r = bench_ecu(2.0, cpu=None)
    step = r["step"]
    # 2 s of track plus the simulator's lead-in, one ECU cycle each 5 ms, each one timed.
    assert r["cycles"] == step["count"] > 400
    assert 0.0 < step["min_ms"] <= step["p50_ms"] <= step["p99_ms"] <= step["max_ms"] < 1000
    assert "p50" in format_ecu(r) and f"{r['cycles']} cycles" in format_ecu(r)


@pytest.mark.slow  # starts a local Ray: the fast loop leaves it to the suite
def test_the_fault_table_is_the_same_here_and_on_a_local_ray_and_a_rerun_runs_no_case(
        capsys, tmp_path):
    """``hil bench faults``: each case a task; two cases in this process and on a local Ray
    give the same rows to the bit, and the same command again takes both from the kept
    results without rewriting them."""
    import json

    from tests.cli_run import run_cli

    def table(jobs: str, kept: str) -> tuple[str, list, str]:
        out = tmp_path / f"faults-{jobs}-{kept}.json"
        rc, stdout, err = run_cli(capsys, "bench", "faults", "--only", "CRC corrupt",
                                  "--jobs", jobs, "--results-dir", str(tmp_path / kept),
                                  "--json", str(out))
        assert rc == 0, err
        return stdout, json.loads(out.read_text()), err

    here, rows, _ = table("1", "here")
    ray_table, ray_rows, err = table("2", "ray")
    assert "2 cases on a local Ray, 2 workers" in err
    assert [r["name"] for r in rows] == ["IMU CRC corrupt 10 ms", "prediction CRC corrupt 10 ms"]
    assert rows[0]["detected_ms"] is not None and rows[1]["ecu_fallback_ms"] is not None
    assert ray_rows == rows and ray_table == here
    kept = sorted((tmp_path / "here").glob("*.pkl"))
    stamps = [(p.stat().st_ino, p.stat().st_mtime_ns) for p in kept]
    assert len(kept) == 2
    again, again_rows, err = table("1", "here")
    assert "2 cases taken from" in err
    assert again_rows == rows and again == here
    assert [(p.stat().st_ino, p.stat().st_mtime_ns) for p in kept] == stamps
