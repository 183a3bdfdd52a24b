"""The suite's accelerator section: the daemon's CWT and the bundled model on a torch device.

The CWT is the daemon's own operator (:func:`hil.model.features.power_columns`: the newest
samples times the kernel matrix, real and imaginary halves, weighted squares) as one float32
matrix product on the device, for one whole input window; its result is compared with the
float64 CPU path. Inference is the bundled network in PyTorch eager on the device: one map at
a time, then batches. Each timing includes the copy to the device and the result's way back
(``.cpu()``, which also waits for the device), as a daemon would pay them. ONNX Runtime is
timed on the device where its build has the CUDA provider.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hil.harness.bench_suite import call_times, percentiles


def device_name(device: str) -> str:
    import torch

    if device.startswith("cuda"):
        return str(torch.cuda.get_device_name(torch.device(device)))
    return f"{device} (torch {torch.__version__})"


def _timed(fn: Callable[[], Any], n: int) -> dict[str, float]:
    return percentiles(call_times(fn, n, warmup=10))


def bench_device_cwt(device: str, calls: int) -> dict[str, Any]:
    """One input window's power map (3 channels, every scale, the model's columns)."""
    import torch

    from hil.model.bundled import default_model_card
    from hil.model.card import read_card
    from hil.model.features import FeatureConfig, kernel_matrix, power_columns

    cfg = FeatureConfig.from_dict(read_card(default_model_card())["features"])
    kernels = kernel_matrix(cfg)  # (longest kernel, S) complex
    matrix = np.concatenate([kernels.real, kernels.imag], axis=1)
    weights = cfg.cwt.scale_weights()
    length, n_scales = kernels.shape
    n = (cfg.n_columns - 1) * cfg.column_step + 1  # consecutive columns spanning the window
    rng = np.random.default_rng(0)
    recent = rng.normal(size=(3, n + length - 1))
    m_dev = torch.as_tensor(matrix, dtype=torch.float32, device=device)
    w_dev = torch.as_tensor(weights, dtype=torch.float32, device=device)
    x32 = recent.astype(np.float32)

    def window_map() -> np.ndarray:
        seg = torch.as_tensor(x32, device=device)
        w = seg.unfold(1, length, 1) @ m_dev  # (C, n, 2S)
        power = w_dev * (w[..., :n_scales] ** 2 + w[..., n_scales:] ** 2)
        return power[:, ::cfg.column_step, :].transpose(1, 2).cpu().numpy()

    ref = power_columns(recent, n, cfg)[:, :, ::cfg.column_step]
    got = window_map()
    assert got.shape == ref.shape, (got.shape, ref.shape)
    rel = float(np.max(np.abs(got - ref)) / np.max(np.abs(ref)))
    return {"per_window": _timed(window_map, calls), "columns": int(got.shape[-1]),
            "max_rel_diff_vs_cpu": rel}


def bench_device_inference(device: str, calls: int, batch: int) -> dict[str, Any]:
    import torch

    from hil.model.bundled import default_model_card
    from hil.model.runner import ModelRunner

    card = default_model_card()
    cpu = ModelRunner(card, backend="torch")
    width = cpu.energy_width
    model = ModelRunner(card, backend="torch")._model.eval().to(device)
    rng = np.random.default_rng(0)

    def inputs(b: int) -> tuple[np.ndarray, ...]:
        return (rng.normal(size=(b, 3, 60, 32)).astype(np.float32),
                np.full(b, 15.0, np.float32), np.ones((b, width), np.float32))

    x1, xb = inputs(1), inputs(batch)
    with torch.no_grad():
        got = model(*[torch.as_tensor(a, device=device) for a in x1]).cpu().numpy()
    # A second runner: .to(device) moved the first one's network in place.
    ref = cpu.predict(*x1)  # the CPU's own eager result
    rel = float(np.max(np.abs(got - ref)) / np.max(np.abs(ref)))

    def run(x: tuple[np.ndarray, ...]) -> Callable[[], Any]:
        def once() -> Any:
            with torch.no_grad():
                t = [torch.as_tensor(a, device=device) for a in x]
                return [o.cpu() for o in _outputs(model(*t))]
        return once

    one = _timed(run(x1), calls)
    many = _timed(run(xb), max(5, calls // 20))
    out: dict[str, Any] = {"torch_eager": one, "max_rel_diff_vs_cpu": rel, "batch": batch,
                           "batch_windows_per_s": {"torch_eager": batch / many["p50_s"]}}
    out["onnxruntime"] = _ort_on_device(card, device, x1, calls)
    return out


def _outputs(result: Any) -> list[Any]:
    return list(result) if isinstance(result, (tuple, list)) else [result]


def _ort_on_device(card: Any, device: str, x1: tuple[np.ndarray, ...], calls: int
                   ) -> dict[str, Any]:
    import onnxruntime as ort

    if not device.startswith("cuda") or "CUDAExecutionProvider" not in \
            ort.get_available_providers():
        return {"available": False,
                "note": f"this onnxruntime build has no provider for {device} "
                        f"({', '.join(ort.get_available_providers())})"}
    from hil.model.card import read_card

    onnx = card.parent / read_card(card).get("onnx", {}).get("file", "model.onnx")
    session = ort.InferenceSession(str(onnx), providers=["CUDAExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    feed = dict(zip(names, x1, strict=True))
    return {"available": True, **_timed(lambda: session.run(["band_energy"], feed), calls)}


def bench_device(device: str, calls: int = 300, batch: int = 64) -> dict[str, Any]:
    return {"available": True, "device": device, "name": device_name(device),
            "cwt": bench_device_cwt(device, calls),
            "inference": bench_device_inference(device, calls, batch)}
