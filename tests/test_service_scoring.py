"""Online scoring: each prediction paired with the stream's band energy over its horizon,
exactly the offline causal-CWT figure, and the running scores over the window."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.canbus.codec import Codec
from hil.canbus.contract import load_contract
from hil.canbus.drive_frames import decoded_signals, sensor_frames
from hil.canbus.factory import kernel_filters
from hil.canbus.replay import ReplayBus
from hil.clock import ManualClock
from hil.model.features import FeatureConfig, band_sums, input_modes, power_map
from service.config import DaemonConfig
from service.daemon import INPUT_MESSAGES, Daemon, open_runner
from service.scoring import CHANNELS, OnlineScorer, ScoreConfig

CODEC = Codec(load_contract())


def test_a_prediction_matures_when_its_horizon_has_arrived_and_pairs_with_its_mean():
    f = FeatureConfig()
    scorer = OnlineScorer(f, 0.010, ScoreConfig(min_pairs=1))
    h, d = scorer.horizon, scorer.delay
    assert (h, d) == (250, 20)
    power = np.zeros((400, 3, 4))
    power[:, 0, 1] = np.arange(400)  # heave 3-8 Hz ramps, the rest is 0
    scorer.push_band_power(99, power[:100])
    scorer.add_prediction(99, 1.0, np.full(12, 0.5))
    scorer.push_band_power(99 + d + h - 1, power[100:99 + d + h])
    scorer.mature()
    assert not scorer.pairs  # one sample short
    scorer.push_band_power(99 + d + h, power[99 + d + h:100 + d + h])
    scorer.mature()
    (t_s, y, realised), = scorer.pairs
    want = np.zeros(12)
    want[1] = math.log1p(np.mean(np.arange(100 + d, 100 + d + h)))
    np.testing.assert_allclose(realised, want, rtol=1e-12)
    assert t_s == 1.0 and y[0] == 0.5
    # A gap in the samples (the next push does not follow on) drops what is waiting.
    scorer.add_prediction(400, 2.0, np.zeros(12))
    scorer.push_band_power(500, power[:10])
    scorer.mature()
    assert scorer.dropped == {"active": 1} and len(scorer.pairs) == 1


@pytest.mark.slow
def test_the_daemons_scores_are_the_offline_causal_energy_of_the_horizon():
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    record = simulate(load_scenario("track_b").with_overrides(
        speed_kmh=60, total_mass_kg=5500, duration_s=10.0))
    frames = list(sensor_frames(record, CODEC, start_s=100.0))
    runner = open_runner(DaemonConfig(interface="virtual"))
    clock = ManualClock(100.0 - 0.005)
    bus = ReplayBus(frames, clock, can_filters=kernel_filters(CODEC.contract, INPUT_MESSAGES))
    cfg = DaemonConfig(interface="virtual", duration_s=10.1, status_every_s=0)
    daemon = Daemon(cfg, runner, open_bus=lambda: bus, clock=clock, wall=clock.now,
                    history=2000)
    assert daemon.run() == 0
    scorer = daemon.scorer
    valid = [o for o in daemon.recent if o.valid]
    # Every valid prediction whose horizon lies inside the drive was scored; those of the
    # last 0.54 s still wait for theirs when the run ends 0.1 s after the data (a silence
    # that short restarts no window, so none was dropped).
    inside = [o for o in valid if o.newest_sample + scorer.delay + scorer.horizon < 5000]
    assert scorer.scored["active"] == len(inside) > 600
    assert scorer.dropped.get("active", 0) == 0
    assert scorer.waiting() == len(valid) - len(inside) > 0
    # The realised energy is the offline causal CWT's band power over the horizon.
    accel, rate, _ = decoded_signals(frames, CODEC)
    band = band_sums(power_map(input_modes(accel, rate, runner.features), runner.features)
                     .astype(np.float64), runner.features).reshape(-1, 12)
    for (_, _y, realised), out in zip(scorer.pairs, inside, strict=False):
        k = out.newest_sample
        lo = k + scorer.delay + 1
        want = np.log1p(band[lo:lo + scorer.horizon].mean(axis=0))
        np.testing.assert_allclose(realised, want, rtol=1e-6, atol=1e-9)
    score = scorer.score(clock.now())
    assert score["pairs"] == scorer.scored["active"] and set(score["pearson_r"]) == set(CHANNELS)
    assert all(-1.0 <= v <= 1.0 for v in score["pearson_r"].values() if math.isfinite(v))
    assert score["drift"] in (True, False)
    print("online R on 10 s of Track B:", {k: round(v, 2) for k, v in
                                           score["pearson_r"].items()})
