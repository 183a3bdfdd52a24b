"""Shadow mode: a candidate model runs beside the active one on the same inputs, on its own
thread, so it never delays a cycle.

After sending its frames, the cycle offers the inputs it just used (the CWT maps, speed and
gate energy, with the sample index) to the shadow's one-slot queue: a newer offer replaces one
the shadow has not taken yet (counted as skipped). The shadow thread runs the candidate (ONNX
Runtime releases the interpreter while it runs), times it, and leaves the prediction for the
cycle thread, which scores it like the active one's (:mod:`service.scoring`, label "shadow").
Promotion (:meth:`service.model_swap.ModelSlot`) hands the candidate to the next cycle; it is
refused when the shadow's p99 latency does not fit the budget.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import numpy as np

from hil.histogram import LatencyHistogram
from service.model_swap import LoadedModel


class ShadowRunner:
    def __init__(self, model: LoadedModel) -> None:
        self.model = model
        self.latency = LatencyHistogram()
        self.offered = 0
        self.skipped = 0
        self.errors = 0
        self.last_error = ""
        self._inbox: deque[tuple[int, float, tuple[np.ndarray, ...]]] = deque(maxlen=1)
        self.results: deque[tuple[int, float, np.ndarray]] = deque(maxlen=1024)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hil-shadow", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ cycle side
    def offer(self, sample_index: int, t_s: float, inputs: tuple[np.ndarray, ...]) -> None:
        if self._inbox:
            self.skipped += 1
        self._inbox.append((sample_index, t_s, inputs))
        self.offered += 1
        self._wake.set()

    # ----------------------------------------------------------------- its thread
    def _run(self) -> None:
        runner = self.model.runner
        while not self._stop.is_set():
            self._wake.wait(0.2)
            self._wake.clear()
            while True:
                try:
                    k, t_s, (maps, speed, energy) = self._inbox.popleft()
                except IndexError:
                    break
                t0 = time.perf_counter()
                try:
                    y = runner.predict(maps, speed, energy)
                except Exception as exc:  # a candidate must never take the daemon down
                    self.errors += 1
                    self.last_error = f"{type(exc).__name__}: {str(exc)[:120]}"
                    continue
                self.latency.record(time.perf_counter() - t0)
                self.results.append((k, t_s, np.asarray(y[0], dtype=np.float64)))

    def stop(self, wait: bool = True) -> None:
        self._stop.set()
        self._wake.set()
        if wait:
            self._thread.join(timeout=2)

    def describe(self) -> dict[str, Any]:
        lat = self.latency.summary()
        return {**self.model.describe(), "offered": self.offered, "skipped": self.skipped,
                "errors": self.errors, "last_error": self.last_error or None,
                "latency_ms": {k: (None if not lat["count"] else lat[k] * 1e3)
                               for k in ("p50_s", "p99_s", "max_s")},
                "runs": lat["count"]}
