"""``hil bench suite``: every benchmark in one run, against its anchor (short settings here;
the figures are the benchmark's, not asserted)."""

from __future__ import annotations

import dataclasses
import json

import pytest

from hil.cli import main
from hil.model.bundled import default_model_card
from hil.model.card import read_card


@pytest.mark.slow
def test_the_suite_measures_every_line_and_writes_json_and_markdown(tmp_path, monkeypatch,
                                                                    capsys):
    import hil.harness.bench_suite as suite

    small = suite.SuiteConfig(daemon_s=3.0, drive_s=8.0, inference_calls=30, cwt_cycles=40,
                              batch=8)
    monkeypatch.setattr(suite, "SuiteConfig",
                        lambda **kw: dataclasses.replace(small, device=kw["device"]))
    md, js = tmp_path / "benchmarks.md", tmp_path / "suite.json"
    # --device cpu: the accelerator section's code, on the CPU (no GPU here)
    assert main(["bench", "suite", "--markdown", str(md), "--json", str(js),
                 "--device", "cpu"]) == 0
    r = json.loads(js.read_text())
    assert r["config"]["daemon_s"] == 3.0
    assert r["cwt"]["incremental_per_cycle_s"] > 0 and r["cwt"]["max_rel_diff_vs_offline"] < 1e-3
    assert r["cwt"]["pywt_cwt_conv_per_window_s"] > 0
    for backend in ("onnxruntime", "torch_eager", "torchscript"):
        assert 0 < r["inference"][backend]["p50_s"] <= r["inference"][backend]["p99_s"] < 1
        assert r["inference"]["batch_windows_per_s"][backend] > 0
    assert r["model"]["parameters"] == read_card(default_model_card())["parameters"]
    for key in ("daemon", "ingest"):
        assert r[key]["cycles"] > 100 and r[key]["not_received"] == 0
        assert r[key]["peak_rss_bytes"] > 50 * 2**20  # a daemon with torch and ORT loaded
    assert r["ingest"]["generator_fps"] > 2 * r["daemon"]["generator_fps"]  # full load
    off = r["offline"]
    assert off["windows"] > 0 and off["times_real_time"] > 0
    assert off["backend"] == "onnxruntime"
    tr = r["trace"]
    assert tr["recording"]["frames"] > 1000 and tr["eval_s"] > 0
    assert tr["peak_rss_bytes"] > 50 * 2**20 and "frames read" in tr["first_line"]
    page = md.read_text()
    for anchor in ("pywt.cwt fft", "pywt.cwt conv", "seed's CWT on a RTX 4070 Laptop GPU",
                   "PyTorch eager", "seed's CNN", "seed's prediction", "seed 0.10 M",
                   "Offline evaluation throughput", "peak resident memory",
                   "`hil eval --trace` of a 8 s bench recording"):
        assert anchor in page, anchor
    assert r["gpu"]["available"] and r["gpu"]["device"] == "cpu"
    for row in ("CWT of a whole window on cpu", "Inference, batch 1, PyTorch eager on cpu",
                "Batch 8, PyTorch eager on cpu", "Accelerator: cpu (torch "):
        assert row in page, row
    assert page.startswith("# Benchmarks") and "`hil bench suite" in page
    assert "| measure | ours | anchor | anchor ÷ ours |" in capsys.readouterr().out


def test_the_accelerator_section_says_why_it_is_absent():
    import torch

    import hil.harness.bench_suite as suite

    skipped = suite._accelerator(suite.SuiteConfig(device="none"), print)
    assert skipped == {"available": False, "note": "accelerator section skipped (--device none)"}
    auto = suite._accelerator(suite.SuiteConfig(device="auto"), print)
    if not torch.cuda.is_available():
        assert auto == {"available": False, "note": "no GPU on this machine: CPU figures only"}
    else:
        assert auto["available"] and auto["device"] == "cuda"
