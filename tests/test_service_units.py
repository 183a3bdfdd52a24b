"""Unit tests of the daemon's parts: configuration, latency histograms, IMU alignment, the
input rings and the output frames."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hil.canbus.bus_facts import (
    PRED_STATUS_MESSAGE,
    PREDICTION_MESSAGES,
    PredictorState,
    Reason,
    band_signal,
)
from hil.canbus.codec import Codec, Decoded
from hil.errors import InputFileError
from hil.histogram import LatencyHistogram
from hil.node.align import ImuAligner
from hil.node.inputs import OUT_OF_ORDER, RING_OVERFLOW, Entries, InputStore, SignalRing
from hil.units import DEG_PER_RAD
from service.config import DaemonConfig, load_config
from service.frames import OutputEncoder

REPO = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------------------ config
def _toml(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "daemon.toml"
    path.write_text(body, encoding="utf-8")
    return path


@pytest.mark.parametrize(("body", "key"), [
    ("[daemon]\nbogus_key = 1\n", "bogus_key"),
    ("[daemon]\ncycle_ms = \"fast\"\n", "cycle_ms"),
    ("[daemon]\nthreads = true\n", "threads"),  # a bool is not an int here
    ("[daemon]\nkernel_filters = 1\n", "kernel_filters"),
    ("[daemon]\ncycle_ms = -10.0\n", "cycle_ms"),
    ("[daemon]\ncycle_ms = 0\n", "cycle_ms"),
    ("[daemon]\nimu_gap_limit_ms = nan\n", "imu_gap_limit_ms"),
    ("[daemon]\nreconnect_interval_s = inf\n", "reconnect_interval_s"),
    ("[daemon]\nduration_s = 0\n", "duration_s"),
    ("[daemon]\nstatus_every_s = -1\n", "status_every_s"),
    ("[daemon]\nimu_gap_limit_ms = 3.0\n", "imu_gap_limit_ms"),
    ("[daemon]\nbackend = \"tensorrt\"\n", "backend"),
    ("[daemon]\n[other]\nx = 1\n", "other"),
])
def test_bad_config_names_file_and_key(tmp_path, body, key):
    path = _toml(tmp_path, body)
    with pytest.raises(InputFileError) as err:
        load_config(path)
    message = str(err.value)
    assert str(path) in message
    assert key in message
    assert "\n" not in message  # one line


def test_config_syntax_error_and_missing_file_name_the_file(tmp_path):
    path = _toml(tmp_path, "[daemon\n")
    with pytest.raises(InputFileError, match=r"daemon\.toml"):
        load_config(path)
    with pytest.raises(InputFileError, match=r"nope\.toml"):
        load_config(tmp_path / "nope.toml")


def test_config_file_values_applied(tmp_path):
    cfg = load_config(_toml(tmp_path, "[daemon]\ncycle_ms = 5\nchannel = \"vcan1\"\n"
                                      "duration_s = 2.5\n"))
    assert cfg.cycle_ms == 5 and cfg.cycle_s == pytest.approx(0.005)
    assert cfg.channel == "vcan1" and cfg.duration_s == 2.5
    assert cfg.interface == DaemonConfig().interface  # the rest stays at the defaults


def test_with_overrides_ignores_none():
    base = DaemonConfig(channel="vcan3", duration_s=10.0)
    cfg = base.with_overrides({"channel": None, "duration_s": None, "cycle_ms": 5.0})
    assert cfg.channel == "vcan3" and cfg.duration_s == 10.0 and cfg.cycle_ms == 5.0
    assert base.cycle_ms == 10.0  # a copy
    assert base.with_overrides({"channel": None}) == base


def test_with_overrides_checks_keys_and_values():
    with pytest.raises(InputFileError, match=r"--flags: unknown key 'nope'"):
        DaemonConfig().with_overrides({"nope": 1}, source="--flags")
    with pytest.raises(InputFileError, match="command line: cycle_ms"):
        DaemonConfig().with_overrides({"cycle_ms": -1.0})


def test_shipped_daemon_toml_equals_defaults():
    assert load_config(REPO / "configs" / "daemon.toml") == DaemonConfig()
    assert load_config(None) == DaemonConfig()


# ----------------------------------------------------------------------------- latency
def test_latency_percentiles_within_one_bin():
    rng = np.random.default_rng(7)
    x = rng.lognormal(mean=math.log(1e-3), sigma=0.8, size=20_000)  # around 1 ms
    h = LatencyHistogram()
    for v in x:
        h.record(float(v))
    bin_ratio = 10 ** (1 / 100)  # 100 bins per decade: 2.33 % wide
    for q in (1, 50, 90, 99, 99.9):
        exact = float(np.percentile(x, q, method="inverted_cdf"))
        got = h.percentile(q)
        # The bin's geometric middle: at most half a bin (in log) off the exact value.
        assert abs(math.log(got / exact)) <= math.log(bin_ratio) / 2 + 1e-12, q
    assert h.min_s == x.min() and h.max_s == x.max()
    assert h.percentile(0) == x.min() and h.percentile(100) == x.max()
    assert h.mean_s == pytest.approx(x.mean(), rel=1e-9)
    assert h.count == len(x)


def test_latency_single_value_and_extremes():
    h = LatencyHistogram()
    h.record(2.5e-3)
    assert h.percentile(50) == 2.5e-3  # clamped to the exact extremes
    h.record(20.0)  # beyond the last bin
    h.record(-1.0)  # clamped to 0 (below the first bin)
    assert h.min_s == 0.0 and h.max_s == 20.0
    assert h.percentile(100) == 20.0
    assert 0.0 <= h.percentile(1) <= 1e-6  # the underflow bin: reported as at most 1 µs


def test_latency_empty_is_nan():
    h = LatencyHistogram()
    assert math.isnan(h.percentile(50)) and math.isnan(h.mean_s)
    s = h.summary()
    assert s["count"] == 0
    assert all(math.isnan(v) for k, v in s.items() if k != "count")


# ------------------------------------------------------------------------------- align
def _entries(counters, values, rx) -> Entries:
    n = len(counters)
    return Entries(np.asarray(rx, float), np.asarray(rx, float), np.zeros(n),
                   np.asarray(counters, np.int64), np.asarray(values, float).reshape(n, 3))


def _imu(counters, rx, offset=0.0):
    """Accel and rate entries whose values encode the counter (rate in deg/s)."""
    acc = [[c + offset, 2 * c, 3 * c] for c in counters]
    rate = [[c * DEG_PER_RAD, 0.0, -c * DEG_PER_RAD] for c in counters]
    return _entries(counters, acc, rx), _entries(counters, rate, rx)


def test_aligner_pairs_by_counter_whatever_the_arrival_order():
    a = ImuAligner(max_fill=9)
    acc, _ = _imu([0, 1, 2], [0.000, 0.002, 0.004])
    _, rate = _imu([0, 1, 2], [0.0001, 0.0015, 0.0045])  # rate of 1 before accel of 1
    out = a.feed(acc, rate)
    assert out.filled == 0 and not out.discontinuity
    np.testing.assert_allclose(out.accel_mps2[:, 0], [0, 1, 2])
    np.testing.assert_allclose(out.rate_radps[:, 0], [0, 1, 2])  # deg/s -> rad/s
    np.testing.assert_allclose(out.rate_radps[:, 2], [0, -1, -2])
    assert out.newest_rx_s == pytest.approx(0.0045)
    # A sample whose halves arrive in different cycles (rate first) comes out in the later.
    acc3, rate3 = _imu([3], [0.006])
    assert len(a.feed(_imu([], [])[0], rate3).accel_mps2) == 0
    out = a.feed(acc3, _imu([], [])[1])
    np.testing.assert_allclose(out.accel_mps2[:, 0], [3])


def test_aligner_counter_wraps():
    a = ImuAligner(max_fill=9)
    out = a.feed(*_imu([14, 15, 0, 1], [0.0, 0.002, 0.004, 0.006]))
    assert len(out.accel_mps2) == 4 and out.filled == 0 and not out.discontinuity


def test_aligner_fills_one_lost_sample_linearly():
    a = ImuAligner(max_fill=9)
    a.feed(*_imu([0, 1], [0.0, 0.002]))
    out = a.feed(*_imu([3, 4], [0.006, 0.008]))  # sample 2 lost
    assert out.filled == 1 and not out.discontinuity
    np.testing.assert_allclose(out.accel_mps2, [[2, 4, 6], [3, 6, 9], [4, 8, 12]])
    np.testing.assert_allclose(out.rate_radps[:, 0], [2, 3, 4])


def test_aligner_reports_a_gap_beyond_max_fill():
    a = ImuAligner(max_fill=2)
    a.feed(*_imu([0, 1], [0.0, 0.002]))
    out = a.feed(*_imu([5, 6], [0.010, 0.012]))  # 3 lost > max_fill 2
    assert out.discontinuity and out.filled == 0
    np.testing.assert_allclose(out.accel_mps2[:, 0], [5, 6])  # only the new window's
    # Within one feed: the samples before the gap are dropped too.
    b = ImuAligner(max_fill=2)
    out = b.feed(*_imu([0, 1, 5], [0.0, 0.002, 0.010]))
    assert out.discontinuity
    np.testing.assert_allclose(out.accel_mps2[:, 0], [5])
    # Exactly max_fill lost is still filled.
    c = ImuAligner(max_fill=2)
    out = c.feed(*_imu([0, 3], [0.0, 0.006]))
    assert not out.discontinuity and out.filled == 2


def test_aligner_drops_an_orphan_half():
    a = ImuAligner(max_fill=9)
    a.feed(*_imu([0, 1], [0.0, 0.002]))
    orphan, _ = _imu([2], [0.004], offset=100.0)  # accel of 2 without its rate
    a.feed(orphan, _imu([], [])[1])
    out = a.feed(*_imu([3], [0.006]))
    assert a.halves_dropped == 1
    assert out.filled == 1  # sample 2 is interpolated, the orphan's values are not used
    np.testing.assert_allclose(out.accel_mps2[:, 0], [2, 3])


# ------------------------------------------------------------------------------ inputs
def _fill(ring: SignalRing, n: int) -> None:
    for k in range(n):
        ring.append(0.1 * k, 0.1 * k + 0.01, 0.001, k % 16, [k, -k, 2 * k])


def test_signal_ring_wraps_and_reports_lost_entries():
    ring = SignalRing(("a", "b", "c"), capacity=4)
    _fill(ring, 3)
    entries, lost = ring.since(0)
    assert lost == 0 and len(entries) == 3
    np.testing.assert_allclose(entries.values[:, 0], [0, 1, 2])
    _fill(ring, 0)
    for k in range(3, 7):
        ring.append(0.1 * k, 0.1 * k + 0.01, 0.001, k, [k, -k, 2 * k])
    assert ring.written == 7
    entries, lost = ring.since(3)  # entries 3..6 are all still there
    assert lost == 0
    np.testing.assert_allclose(entries.values[:, 0], [3, 4, 5, 6])
    np.testing.assert_array_equal(entries.counter, [3, 4, 5, 6])
    np.testing.assert_allclose(entries.frame_time_s, [0.3, 0.4, 0.5, 0.6])
    entries, lost = ring.since(1)  # 1 and 2 were overwritten
    assert lost == 2
    np.testing.assert_allclose(entries.values[:, 0], [3, 4, 5, 6])
    entries, lost = ring.since(7)
    assert len(entries) == 0 and lost == 0
    frame_s, values = ring.latest()  # receive time minus the kernel delay
    assert frame_s == pytest.approx(0.609) and list(values) == [6, -6, 12]


def test_input_store_out_of_order_and_overflow():
    store = InputStore(capacity_s=0.032)  # the minimum ring of 16 entries
    store.store("ImuAccel", 1.000, 1.0, 0.0, 0, [0, 0, 0])
    store.store("ImuAccel", 0.999, 1.001, 0.0, 1, [0, 0, 0])  # back in time
    snap = store.take()
    assert [f.kind for f in snap.faults] == [OUT_OF_ORDER]
    assert snap.faults[0].stream == "ImuAccel" and len(snap.imu_accel) == 1
    for k in range(20):
        store.store("ImuRate", 2.0 + k, 2.0 + k, 0.0, k % 16, [0, 0, 0])
    snap = store.take()
    assert [f.kind for f in snap.faults] == [RING_OVERFLOW]
    assert len(snap.imu_rate) == 16 and snap.faults[0].rx_time_s == 6.0
    assert store.fault_counts == {OUT_OF_ORDER: 1, RING_OVERFLOW: 1}


# ------------------------------------------------------------------------------ frames
def test_output_frames_share_a_counter_and_round_trip(codec: Codec):
    enc = OutputEncoder(codec, model_version=0x1AB, horizon_ms=500.0)
    energy = np.array([[12.34, -3.21, 50.0, 0.0],
                       [-99.9, 104.6, 7.77, 33.33],
                       [1.01, 2.02, 3.03, 4.04]])
    reasons = frozenset({Reason.DEGRADED})
    for cycle in range(3):
        frames = enc.cycle_frames(True, reasons, energy, 0.5)
        decoded = [codec.decode(m) for m in frames]
        assert all(isinstance(d, Decoded) for d in decoded)
        assert [d.name for d in decoded] == [*PREDICTION_MESSAGES, PRED_STATUS_MESSAGE]
        assert {d.counter for d in decoded} == {cycle}  # one counter, advancing together
    for m, d in enumerate(decoded[:3]):
        for b in range(4):
            # 0.05 dB steps: rounding is at most half a step off.
            assert d.values[band_signal(d.name, b)] == pytest.approx(energy[m][b], abs=0.025)
    status = decoded[3].values
    assert status["PredValid"] == 1 and status["ReasonDegraded"] == 1
    assert all(status[r.value] == 0 for r in Reason if r is not Reason.DEGRADED)
    assert status["ModelVersion"] == 0xAB and status["Horizon_ms"] == 500
    assert status["GateLevel"] == pytest.approx(0.5, abs=0.002)


def test_output_frames_sna_without_prediction(codec: Codec):
    enc = OutputEncoder(codec, model_version=1, horizon_ms=500.0)
    frames = enc.cycle_frames(False, frozenset({Reason.WARMING_UP, Reason.STALE_INPUT}),
                              None, None)
    decoded = [codec.decode(m) for m in frames]
    for d in decoded[:3]:
        assert d.values == {}
        assert d.not_available == {band_signal(d.name, b) for b in range(4)}
    status = decoded[3]
    assert "GateLevel" in status.not_available
    assert status.values["PredValid"] == 0
    assert status.values["ReasonWarmingUp"] == 1 and status.values["ReasonStaleInput"] == 1


def test_output_frames_saturate_out_of_range_energy(codec: Codec):
    enc = OutputEncoder(codec, model_version=1, horizon_ms=500.0)
    energy = np.full((3, 4), 150.0)
    energy[0, 0] = -150.0
    heave = codec.decode(enc.cycle_frames(True, frozenset(), energy, None)[0])
    assert heave.values[band_signal("PredHeave", 0)] == pytest.approx(-100.0)
    assert heave.values[band_signal("PredHeave", 1)] == pytest.approx(104.7)


def test_heartbeat(codec: Codec):
    enc = OutputEncoder(codec, model_version=1, horizon_ms=500.0)
    hb = codec.decode(enc.heartbeat(PredictorState.STOPPING, 12.9))
    assert hb.name == "PredHeartbeat"
    assert hb.values == {"PredictorState": PredictorState.STOPPING, "Uptime_s": 12}


def test_recent_latencies_keep_the_last_minute_in_reused_buckets():
    from service.latency import RecentLatencies

    recent = RecentLatencies(window_s=60.0, bucket_s=10.0)
    buckets = list(recent._buckets)
    for k in range(120):  # one inference a second for two minutes, growing by 1 ms a second
        recent.record(float(k), inference=1e-3 * (k + 1))
    merged = recent.merged(119.0).stages["inference"]
    # Buckets that began at 60, 70 ... 110 s: the last minute and what the current one adds.
    assert merged.count == 60 and merged.min_s == pytest.approx(0.061)
    assert merged.max_s == pytest.approx(0.120)
    assert recent._buckets == buckets  # the same objects: emptied and reused, none new


def test_the_output_tail_in_plain_python_equals_the_numpy_reference():
    """``energy_db_of`` (12 values, no arrays) gives what from_model_space, log10, nan_to_num
    and clip give, clamping flag included: ordinary outputs, zero and negative energy, nan,
    one too loud for the frame and one beyond float range."""
    from hil.canbus.bus_facts import DB_MAX, DB_MIN
    from hil.model.features import from_model_space
    from service.predictor import energy_db_of

    def reference(y: np.ndarray) -> tuple[np.ndarray, bool]:
        with np.errstate(divide="ignore", over="ignore"):
            db = 10.0 * np.log10(from_model_space(y.reshape(3, 4)))
        clamped = np.clip(np.nan_to_num(db, nan=DB_MIN, neginf=DB_MIN), DB_MIN, DB_MAX)
        return clamped, bool(np.any(clamped != db))

    rng = np.random.default_rng(0)
    ordinary = rng.uniform(0.01, 9.0, (50, 12))
    edges = np.array([[0.0, -0.5, math.nan, 30.0, 1000.0, 1e-30, -0.0, 1e-9, 5.0, 2.0,
                       0.3, 7.0]])
    for y in np.vstack([ordinary, edges]):
        got, got_clamped = energy_db_of(y.tolist())
        want, want_clamped = reference(y)
        np.testing.assert_allclose(np.reshape(got, (3, 4)), want, rtol=1e-12, atol=0)
        assert got_clamped == want_clamped
    assert not energy_db_of(ordinary[0].tolist())[1] and energy_db_of(edges[0].tolist())[1]
    got = energy_db_of(edges[0].tolist())[0]
    assert got[0] == got[1] == got[2] == DB_MIN and got[3] == got[4] == DB_MAX


def test_a_histogram_snapshot_counts_what_its_bins_hold_even_mid_record():
    hist = LatencyHistogram()
    for s in (0.0004, 0.0011, 0.0011, 0.02):
        hist.record(s)
    hist.counts[int(np.searchsorted(hist.edges_s, 0.003, side="right"))] += 1  # a record
    # caught between its bin and its count, as the API thread can see the cycle's
    snap = hist.snapshot()
    assert snap.count == sum(c for _, _, c in snap.nonzero_bins()) == 5
    assert hist.count == 4  # the live histogram is left as it was
    snap.record(0.5)
    assert hist.count == 4 and snap.count == 6  # and is not shared
