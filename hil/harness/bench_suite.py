"""``hil bench suite``: every benchmark in one run, each line against its anchor, as JSON and
a Markdown table (docs/benchmarks.md).

Anchors: the seed's 0.25 ms per prediction (0.03 ms CWT + 0.22 ms CNN, RTX 4070 Laptop GPU)
and its model size (0.10 M parameters, about 1 MB); PyWavelets' own CWT of the same window
(``method="fft"`` and ``"conv"``); PyTorch eager for inference. A ratio above 1 means ours
is faster (or smaller) than the anchor.

The daemon runs are subprocesses (``hil bench daemon``/``ingest``), so their peak resident
memory is the daemon's own and not this process's.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil.child import hil_argv, hil_env
from hil.harness.bench import bench_cwt

SEED_CWT_S = 0.03e-3
SEED_CNN_S = 0.22e-3
SEED_TOTAL_S = 0.25e-3
SEED_PARAMETERS = 0.10e6
SEED_WEIGHTS_BYTES = 1.0e6
SEED_GPU = "RTX 4070 Laptop GPU"


@dataclass(frozen=True)
class SuiteConfig:
    daemon_s: float = 60.0  # each daemon run
    drive_s: float = 915.0  # the offline drive: PVS 9's length
    inference_calls: int = 300
    cwt_cycles: int = 500
    batch: int = 64
    device: str = "auto"  # the accelerator section: "auto" (CUDA if present), "none", a device


def percentiles(times_s: list[float]) -> dict[str, float]:
    t = np.asarray(times_s)
    return {"p50_s": float(np.median(t)), "p99_s": float(np.percentile(t, 99))}


def call_times(fn: Callable[[], Any], n: int, *, warmup: int) -> list[float]:
    """Seconds of each of ``n`` calls of ``fn``, after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def bench_inference_backends(calls: int, batch: int) -> dict[str, Any]:
    """The bundled model on one map, one thread: ONNX Runtime, PyTorch eager, TorchScript;
    then batches of ``batch`` maps on all cores (windows per second)."""
    import torch

    from hil.model.bundled import default_model_card
    from hil.model.runner import ModelRunner

    card = default_model_card()
    rng = np.random.default_rng(0)
    width = ModelRunner(card, backend="onnxruntime", threads=1).energy_width
    x1 = rng.normal(size=(1, 3, 60, 32)).astype(np.float32)
    s1, e1 = np.array([15.0], np.float32), np.ones((1, width), np.float32)
    xb = rng.normal(size=(batch, 3, 60, 32)).astype(np.float32)
    sb, eb = np.full(batch, 15.0, np.float32), np.ones((batch, width), np.float32)

    def timed(fn: Callable[[], Any], n: int) -> list[float]:
        return call_times(fn, n, warmup=20)

    cores = os.cpu_count() or 1
    torch.set_num_threads(1)
    ort1 = ModelRunner(card, backend="onnxruntime", threads=1)
    eager = ModelRunner(card, backend="torch")
    model = eager._model.eval()
    t1 = tuple(map(torch.from_numpy, (x1, s1, e1)))
    with torch.no_grad():
        script = torch.jit.trace(model, t1)
        script = torch.jit.optimize_for_inference(torch.jit.freeze(script))

        def run_script(t: tuple[torch.Tensor, ...] = t1) -> Any:
            return script(*t)

        result: dict[str, Any] = {
            "onnxruntime": percentiles(timed(lambda: ort1.predict(x1, s1, e1), calls)),
            "torch_eager": percentiles(timed(lambda: eager.predict(x1, s1, e1), calls)),
            "torchscript": percentiles(timed(run_script, calls)),
        }
        # Batch throughput, all cores.
        torch.set_num_threads(cores)
        ortn = ModelRunner(card, backend="onnxruntime", threads=cores)
        tb = tuple(map(torch.from_numpy, (xb, sb, eb)))
        reps = max(5, calls // 20)
        ort_b = np.median(timed(lambda: ortn.predict(xb, sb, eb), reps))
        eager_b = np.median(timed(lambda: model(*tb), reps))
        script_b = np.median(timed(lambda: script(*tb), reps))
        torch.set_num_threads(1)
    result["batch"] = batch
    result["cores"] = cores
    result["batch_windows_per_s"] = {"onnxruntime": batch / ort_b,
                                     "torch_eager": batch / eager_b,
                                     "torchscript": batch / script_b}
    return result


def model_size() -> dict[str, Any]:
    from hil.model.bundled import default_model_card
    from hil.model.card import read_card

    card_path = default_model_card()
    card = read_card(card_path)
    onnx = card_path.parent / card.get("onnx", {}).get("file", "model.onnx")
    return {"parameters": int(card["parameters"]),
            "weights_bytes": (card_path.parent / card["weights"]).stat().st_size,
            "onnx_bytes": onnx.stat().st_size if onnx.is_file() else None}


def bench_offline(drive_s: float, progress: Callable[[str], None] | None = None
                  ) -> dict[str, Any]:
    """A simulated drive of ``drive_s`` (PVS 9's length by default) scored offline end to
    end, as ``hil eval`` does (:func:`hil.harness.bench_trace.bench_offline`)."""
    from hil.harness.bench_trace import bench_offline as offline

    return offline(drive_s, progress=progress)


def bench_daemon_subprocess(case: str, duration_s: float) -> dict[str, Any]:
    """``hil bench daemon``/``ingest`` in a child process (its peak memory its own)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "r.json"
        proc = subprocess.run(hil_argv("bench", case, "--duration", f"{duration_s:g}s",
                                       "--json", str(out)), env=hil_env(),
                              capture_output=True, text=True, timeout=duration_s * 5 + 120)
        if proc.returncode != 0:
            raise RuntimeError(f"hil bench {case} failed: {proc.stderr.strip()[-300:]}")
        return json.loads(out.read_text())


def run_suite(config: SuiteConfig, progress: Callable[[str], None] | None = None
              ) -> dict[str, Any]:
    say = progress or (lambda _line: None)
    out: dict[str, Any] = {
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count(), "processor": platform.processor() or None},
        "config": config.__dict__, "started_unix_s": time.time()}
    say("CWT: incremental vs pywt fft and conv")
    out["cwt"] = bench_cwt(config.cwt_cycles, methods=("fft", "conv"))
    say("inference: ONNX Runtime, PyTorch eager, TorchScript")
    out["inference"] = bench_inference_backends(config.inference_calls, config.batch)
    out["model"] = model_size()
    say(f"daemon at nominal load, {config.daemon_s:g} s")
    out["daemon"] = _daemon_brief(bench_daemon_subprocess("daemon", config.daemon_s))
    say(f"daemon at full classic-CAN load, {config.daemon_s:g} s")
    out["ingest"] = _daemon_brief(bench_daemon_subprocess("ingest", config.daemon_s))
    say(f"offline: a {config.drive_s:g} s drive end to end")
    out["offline"] = bench_offline(config.drive_s, say)
    say(f"trace: hil eval --trace of a {config.drive_s:g} s bench recording")
    from hil.harness.bench_trace import bench_trace

    out["trace"] = bench_trace(config.drive_s)
    out["gpu"] = _accelerator(config, say)
    return out


def _daemon_brief(r: dict[str, Any]) -> dict[str, Any]:
    e2e = r["latency_s"].get("end_to_end", {})
    return {"duration_s": r["duration_s"], "cycles": r["cycles"],
            "missed_deadlines": r["missed_deadlines"], "generator_fps": r["generator_fps"],
            "not_received": r["not_received"], "peak_rss_bytes": r.get("peak_rss_bytes"),
            "end_to_end_s": {k: e2e.get(k) for k in ("p50_s", "p99_s", "max_s")},
            "inference_s": {k: r["latency_s"].get("inference", {}).get(k)
                            for k in ("p50_s", "p99_s", "max_s")}}


def _accelerator(config: SuiteConfig, say: Callable[[str], None]) -> dict[str, Any]:
    """The same CWT and inference on an accelerator (hil/harness/bench_device.py), or why not."""
    device = config.device
    if device == "none":
        return {"available": False, "note": "accelerator section skipped (--device none)"}
    if device == "auto":
        try:
            import torch

            cuda = torch.cuda.is_available()
        except Exception:  # a broken CUDA install is no reason to fail the CPU suite
            cuda = False
        if not cuda:
            return {"available": False, "note": "no GPU on this machine: CPU figures only"}
        device = "cuda"
    from hil.harness.bench_device import bench_device

    say(f"accelerator: the CWT and the model on {device}")
    return bench_device(device, config.inference_calls, config.batch)


def _ms(s: float | None) -> str:
    return "—" if s is None else f"{s * 1e3:.3f} ms"


def _ratio(anchor: float, ours: float) -> str:
    return f"{anchor / ours:.2f}×" if ours > 0 else "—"


def markdown(r: dict[str, Any], command: str) -> str:
    c, inf, m, off = r["cwt"], r["inference"], r["model"], r["offline"]
    rows = [
        ("CWT per 10 ms cycle (incremental, 5 new samples)", _ms(c["incremental_per_cycle_s"]),
         f"pywt.cwt fft of the window {_ms(c['pywt_cwt_fft_per_window_s'])}",
         _ratio(c["pywt_cwt_fft_per_window_s"], c["incremental_per_cycle_s"])),
        ("", "", f"pywt.cwt conv of the window {_ms(c['pywt_cwt_conv_per_window_s'])}",
         _ratio(c["pywt_cwt_conv_per_window_s"], c["incremental_per_cycle_s"])),
        ("", "", f"seed's CWT on a {SEED_GPU} {_ms(SEED_CWT_S)}",
         _ratio(SEED_CWT_S, c["incremental_per_cycle_s"])),
        ("CWT max relative difference vs the offline map", f"{c['max_rel_diff_vs_offline']:.1e}",
         "—", "—"),
        ("Inference, batch 1, 1 thread: ONNX Runtime p50", _ms(inf["onnxruntime"]["p50_s"]),
         f"PyTorch eager {_ms(inf['torch_eager']['p50_s'])}",
         _ratio(inf["torch_eager"]["p50_s"], inf["onnxruntime"]["p50_s"])),
        ("", "", f"seed's CNN on a {SEED_GPU} {_ms(SEED_CNN_S)}",
         _ratio(SEED_CNN_S, inf["onnxruntime"]["p50_s"])),
        ("Inference, batch 1, 1 thread: TorchScript p50", _ms(inf["torchscript"]["p50_s"]),
         f"PyTorch eager {_ms(inf['torch_eager']['p50_s'])}",
         _ratio(inf["torch_eager"]["p50_s"], inf["torchscript"]["p50_s"])),
    ]
    bw = inf["batch_windows_per_s"]
    rows.append((f"Batch {inf['batch']} on {inf['cores']} cores: ONNX Runtime",
                 f"{bw['onnxruntime']:.0f} windows/s",
                 f"PyTorch eager {bw['torch_eager']:.0f} windows/s",
                 _ratio(1 / bw["torch_eager"], 1 / bw["onnxruntime"])))
    rows.append((f"Batch {inf['batch']} on {inf['cores']} cores: TorchScript",
                 f"{bw['torchscript']:.0f} windows/s",
                 f"PyTorch eager {bw['torch_eager']:.0f} windows/s",
                 _ratio(1 / bw["torch_eager"], 1 / bw["torchscript"])))
    for key, label in (("daemon", "nominal load"), ("ingest", "full classic-CAN load")):
        d = r[key]
        e = d["end_to_end_s"]
        rows.append((f"Daemon end to end, {label} ({d['generator_fps']:.0f} frames/s), p50 / "
                     "p99 / max", f"{_ms(e['p50_s'])} / {_ms(e['p99_s'])} / {_ms(e['max_s'])}",
                     f"seed's prediction {_ms(SEED_TOTAL_S)}",
                     _ratio(SEED_TOTAL_S, e["p50_s"]) if e["p50_s"] else "—"))
        rows.append((f"Daemon, {label}: missed deadlines", f"{d['missed_deadlines']} of "
                     f"{d['cycles']} cycles ({d['not_received']} frames not received)", "0",
                     "—"))
        if d.get("peak_rss_bytes"):
            rows.append((f"Daemon, {label}: peak resident memory (one process with its "
                         "traffic generator)",
                         f"{d['peak_rss_bytes'] / 2**20:.0f} MiB", "—", "—"))
    rows.append(("Offline evaluation throughput", f"{off['windows_per_s']:.0f} windows/s",
                 "—", "—"))
    rows.append((f"A {off['drive_s']:g} s drive scored end to end (PVS 9's length; its "
                 f"simulation, {off['simulate_s']:.0f} s, not counted)",
                 f"{off['evaluate_s']:.1f} s, {off['times_real_time']:.1f}× real time "
                 f"({off.get('backend', 'torch')})",
                 "real time", f"{off['times_real_time']:.1f}×"))
    tr = r.get("trace")
    if tr:
        peak = tr["peak_rss_bytes"]
        rows.append((f"`hil eval --trace` of a {tr['drive_s']:g} s bench recording (the "
                     "daemon's frames and the sensors'; made first, not counted): wall, "
                     "peak resident memory",
                     f"{tr['eval_s']:.1f} s, {tr['times_real_time']:.1f}× real time, "
                     + (f"{peak / 2**20:.0f} MiB" if peak else "—"), "real time",
                     f"{tr['times_real_time']:.1f}×"))
    rows.append(("Parameters", f"{m['parameters'] / 1e6:.3f} M",
                 f"seed {SEED_PARAMETERS / 1e6:.2f} M",
                 _ratio(SEED_PARAMETERS, m["parameters"])))
    rows.append(("Weights (PyTorch state dict)", f"{m['weights_bytes'] / 1e6:.2f} MB",
                 f"seed about {SEED_WEIGHTS_BYTES / 1e6:.0f} MB",
                 _ratio(SEED_WEIGHTS_BYTES, m["weights_bytes"])))
    rows += _accelerator_rows(r["gpu"], c, inf)
    lines = ["| measure | ours | anchor | anchor ÷ ours |", "|---|---|---|---|"]
    lines += [f"| {a} | {b} | {c_} | {d_} |" for a, b, c_, d_ in rows]
    mach = r["machine"]
    gpu = r["gpu"]
    where = gpu["note"] if not gpu["available"] else f"Accelerator: {gpu['name']}"
    head = (f"Measured with `{command}` on {mach['platform']}, Python {mach['python']}, "
            f"{mach['cpus']} CPUs. {where}. Ratios above 1: ours is faster or "
            "smaller than the anchor. The daemon figures are the process pinned to one core "
            "with its traffic generator (docs/daemon.md).")
    return head + "\n\n" + "\n".join(lines) + "\n"


def _accelerator_rows(g: dict[str, Any], c: dict[str, Any], inf: dict[str, Any]
                     ) -> list[tuple[str, str, str, str]]:
    if not g.get("available"):
        return []
    on = f"on {g['device']}"
    cwt, gi = g["cwt"]["per_window"], g["inference"]
    rows = [(f"CWT of a whole window {on} (float32, copies included) p50",
             _ms(cwt["p50_s"]), f"seed's CWT on a {SEED_GPU} {_ms(SEED_CWT_S)}",
             _ratio(SEED_CWT_S, cwt["p50_s"])),
            ("", "", f"pywt.cwt fft of the window {_ms(c['pywt_cwt_fft_per_window_s'])}",
             _ratio(c["pywt_cwt_fft_per_window_s"], cwt["p50_s"])),
            (f"CWT {on}: max relative difference vs the CPU's float64",
             f"{g['cwt']['max_rel_diff_vs_cpu']:.1e}", "—", "—"),
            (f"Inference, batch 1, PyTorch eager {on} p50", _ms(gi["torch_eager"]["p50_s"]),
             f"seed's CNN on a {SEED_GPU} {_ms(SEED_CNN_S)}",
             _ratio(SEED_CNN_S, gi["torch_eager"]["p50_s"])),
            ("", "", f"PyTorch eager on 1 CPU thread {_ms(inf['torch_eager']['p50_s'])}",
             _ratio(inf["torch_eager"]["p50_s"], gi["torch_eager"]["p50_s"]))]
    if gi["onnxruntime"].get("available"):
        rows.append((f"Inference, batch 1, ONNX Runtime {on} p50",
                     _ms(gi["onnxruntime"]["p50_s"]),
                     f"seed's CNN on a {SEED_GPU} {_ms(SEED_CNN_S)}",
                     _ratio(SEED_CNN_S, gi["onnxruntime"]["p50_s"])))
    bw = gi["batch_windows_per_s"]["torch_eager"]
    cpu_bw = inf["batch_windows_per_s"]["torch_eager"]
    rows.append((f"Batch {gi['batch']}, PyTorch eager {on}", f"{bw:.0f} windows/s",
                 f"PyTorch eager on {inf['cores']} CPU cores {cpu_bw:.0f} windows/s",
                 _ratio(1 / cpu_bw, 1 / bw)))
    return rows


def page(table: str) -> str:
    """docs/benchmarks.md: the table with what it measures and how to read it."""
    return ("# Benchmarks\n\n"
            "Written by `hil bench suite` (hil/harness/bench_suite.py); rerun it to refresh this "
            "page. Each line is one measurement on this machine against its anchor. The seed's "
            "figures are for a laptop GPU and this is a CPU without one: the ratio says how far "
            "a CPU daemon is from them, not which is better. Per-stage detail, the targets and "
            "where the time goes are in docs/daemon.md; the swap benchmark in docs/api.md. Where "
            "torch sees a GPU (or with --device), an accelerator section times the daemon's "
            "own CWT operator and the model on it (hil/harness/bench_device.py); no GPU has run "
            "it yet.\n\n"
            + table)
