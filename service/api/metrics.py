"""``/metrics``: the daemon's figures in Prometheus' text format (prometheus-client), read
at scrape time from the same views as ``/stats``."""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    Metric,
)

from service.api import views
from service.latency import STAGES

if TYPE_CHECKING:
    from service.daemon import Daemon

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
#: Histogram bucket bounds for the stage latencies (seconds), a subset of the daemon's bins.
BUCKETS_S = (50e-6, 100e-6, 200e-6, 500e-6, 1e-3, 2e-3, 5e-3, 10e-3, 20e-3, 50e-3, 0.1)


class DaemonCollector:
    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon

    def collect(self) -> Iterator[Metric]:
        d = self.daemon
        s = views.stats(d, histograms=False)
        ready, _ = views.health(d)
        yield GaugeMetricFamily("hil_ready", "1 when every readiness check passes",
                                value=float(ready))
        yield CounterMetricFamily("hil_cycles", "control cycles run", value=s["cycles"])
        yield CounterMetricFamily("hil_valid_cycles", "cycles with a valid prediction",
                                  value=s["valid_cycles"])
        yield CounterMetricFamily("hil_missed_cycles", "deadlines skipped by a late cycle",
                                  value=s["missed_cycles"])
        for name, help_text, key in (
                ("hil_frames_in", "input frames stored, by message", "frames_in"),
                ("hil_frames_out", "frames sent, by message", "frames_out"),
                ("hil_decode_errors", "rejected frames, by kind", "decode_errors"),
                ("hil_input_faults", "input faults, by kind", "input_faults")):
            label = "kind" if "errors" in key or "faults" in key else "message"
            fam = CounterMetricFamily(name, help_text, labels=[label])
            for k, v in sorted(s[key].items()):
                fam.add_metric([k], v)
            yield fam
        yield GaugeMetricFamily("hil_bus_load_percent", "received input frames' share of the "
                                "bitrate since start", value=s["bus_load_pct"])
        yield GaugeMetricFamily("hil_bus_up", "1 while the bus works", value=float(s["bus"]["up"]))
        if s["input_age_s"] is not None:
            yield GaugeMetricFamily("hil_input_age_seconds", "age of the newest input sample",
                                    value=s["input_age_s"])
        yield CounterMetricFamily("hil_model_swaps", "models swapped in", value=s["model_swaps"])
        yield GaugeMetricFamily("hil_model_version", "ModelVersion of the active model",
                                value=float(d.encoder.model_version))
        score = s["online_score"]
        if score["pearson_r"] is not None:
            r = GaugeMetricFamily("hil_online_pearson_r", "prediction vs the stream's band "
                                  "energy 0.5 s later, over the score window", labels=["channel"])
            mae = GaugeMetricFamily("hil_online_mae", "mean absolute error, log(1+E), over the "
                                    "score window", labels=["channel"])
            for ch, v in score["pearson_r"].items():
                r.add_metric([ch], v)
                mae.add_metric([ch], score["mae"][ch])
            yield r
            yield mae
        yield GaugeMetricFamily("hil_drift_warning", "1 when the mean online R is below the "
                                "configured level", value=float(bool(score["drift"])))
        fam = HistogramMetricFamily("hil_stage_latency_seconds",
                                    "per-stage latency of the cycle since start",
                                    labels=["stage"])
        for stage in STAGES:
            hist = d.latency.stages[stage].snapshot()  # count and bins of one moment
            bins = hist.nonzero_bins()
            buckets = [(f"{b:g}", float(sum(c for _, hi, c in bins if hi <= b)))
                       for b in BUCKETS_S]
            buckets.append(("+Inf", float(hist.count)))
            fam.add_metric([stage], buckets, sum_value=hist.total_s)
        yield fam


def metrics_text(daemon: Daemon) -> bytes:
    registry = CollectorRegistry(auto_describe=False)
    registry.register(DaemonCollector(daemon))  # type: ignore[arg-type]
    return generate_latest(registry)
