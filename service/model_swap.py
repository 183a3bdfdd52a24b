"""Safe model swapping: validate a candidate off the real-time path, swap it in between two
cycles, keep the previous one for a rollback.

A candidate is a model card (``model.json``) and the ONNX graph it names. Nothing that can
execute code is ever loaded: the card is JSON, the graph is an ONNX protobuf run by ONNX
Runtime; the project's PyTorch weights (``model.pt``) are a pickle and are refused. The
checks, all in the caller's thread (the API's), before the cycle sees anything:

1. the card parses and names an ONNX file whose SHA-256 matches (the runner's own check);
2. the graph loads in ONNX Runtime and takes the CWT maps of the running feature config
   (input shapes against it), so the daemon's incremental features carry over unchanged;
3. a smoke run on a fixed reference input gives 12 finite outputs (and a gate in [0, 1]);
4. its latency over a few runs is measured (p99), for the caller to compare with the budget.

The swap itself is one reference handed to the cycle thread (:meth:`ModelSlot.take`), which
the daemon applies at the start of a cycle: no lock, no allocation, no I/O on the cycle.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import HilError
from hil.model.runner import ModelRunner

SMOKE_RUNS = 30


class ModelRejected(HilError):
    """A candidate that failed validation; the message says which check and why."""


@dataclass
class LoadedModel:
    runner: ModelRunner
    card_path: Path
    sha256: str  # of the ONNX graph
    loaded_at_s: float  # Unix time
    source: str  # "start", "upload", "rollback"
    p99_latency_s: float | None = None

    @property
    def version(self) -> int:
        return int(self.sha256[:2], 16)

    def describe(self) -> dict[str, Any]:
        card = self.runner.card
        return {"name": card.get("name"), "version": self.version,
                "sha256": self.sha256, "card": str(self.card_path),
                "parameters": card.get("parameters"), "features": card.get("features"),
                "metrics": card.get("metrics"), "backend": self.runner.backend,
                "loaded_at_unix_s": self.loaded_at_s, "source": self.source,
                "smoke_p99_latency_ms": None if self.p99_latency_s is None
                else self.p99_latency_s * 1e3}


def onnx_sha256(runner: ModelRunner) -> str:
    onnx = runner.card.get("onnx") or {}
    return str(onnx.get("sha256") or runner.card.get("weights_sha256") or "00")


def validate_candidate(card_path: Path, active: ModelRunner, *, threads: int = 1
                       ) -> tuple[ModelRunner, float]:
    """The checks above; the runner and its smoke-run p99 latency, or :class:`ModelRejected`."""
    folder = str(card_path.parent) + "/"  # the store's path stays on the server

    try:
        runner = ModelRunner(card_path, backend="onnxruntime", threads=threads)
    except HilError as exc:
        raise ModelRejected(str(exc).replace(folder, "")) from None
    except Exception as exc:  # ONNX Runtime's own errors on a malformed graph
        first = str(exc).splitlines()[0].replace(folder, "")[:200]
        raise ModelRejected(f"the ONNX graph does not load: {type(exc).__name__}: "
                            f"{first}") from None
    if runner.input_kind != "cwt":
        raise ModelRejected(f"a {runner.card['network']['kind']} model takes raw windows; the "
                            "daemon runs models on CWT maps")
    if runner.features != active.features:
        raise ModelRejected("its feature config differs from the running model's: the "
                            "daemon's incremental CWT would have to restart (swap only "
                            "models trained on the same features)")
    f = runner.features
    want = (1, 3, f.n_scales, f.n_columns)
    got = runner.input_shapes().get("maps")
    if got is None or len(got) != 4 or any(isinstance(g, int) and g != w
                                           for g, w in zip(got[1:], want[1:], strict=True)):
        raise ModelRejected(f"its input maps are {got}, the features give (batch, {want[1]}, "
                            f"{want[2]}, {want[3]})")
    rng = np.random.default_rng(0)
    x = rng.standard_normal(want).astype(np.float32)
    speed = np.array([15.0], dtype=np.float32)
    energy = np.abs(rng.standard_normal((1, runner.energy_width))).astype(np.float32)
    times = []
    try:
        for _ in range(SMOKE_RUNS):
            t0 = time.perf_counter()
            if runner.has_gate:
                y, g = runner.predict_with_gate(x, speed, energy)
            else:
                y, g = runner.predict(x, speed, energy), None
            times.append(time.perf_counter() - t0)
    except Exception as exc:
        raise ModelRejected(f"the smoke run failed: {type(exc).__name__}: "
                            f"{str(exc).splitlines()[0][:200]}") from None
    y = np.asarray(y)
    if y.shape != (1, 12):
        raise ModelRejected(f"it gives {y.shape} outputs, the bus carries (1, 12)")
    if not np.all(np.isfinite(y)):
        raise ModelRejected("the smoke run gives non-finite outputs (NaN or inf)")
    if g is not None and not (np.all(np.isfinite(g)) and np.all((g >= 0) & (g <= 1))):
        raise ModelRejected("the smoke run gives a gate outside [0, 1]")
    return runner, float(np.percentile(times, 99))


def is_pickle(data: bytes) -> bool:
    """Whether ``data`` starts as a binary pickle (protocol 2 to 5: PyTorch's legacy
    ``.pt``, and what ``pickle.dumps`` writes) or a zip (PyTorch's ``.pt`` since 1.6).
    Read as bytes, never loaded. (A protocol 0 or 1 pickle is text; ONNX Runtime refuses
    it as a graph that does not load.)"""
    return (data[:1] == b"\x80" and data[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05")) \
        or data[:4] == b"PK\x03\x04"


def external_data(onnx_bytes: bytes) -> list[str]:
    """The locations of the tensors an ONNX graph keeps in other files ("external data":
    paths, relative to the model's folder or not, that ONNX Runtime would open); empty for a
    self-contained graph, and for bytes that are no ONNX protobuf (ONNX Runtime then says
    why it does not load)."""
    import onnx
    from google.protobuf.message import Message

    try:
        model = onnx.ModelProto.FromString(onnx_bytes)
    except Exception:
        return []
    found: list[str] = []
    stack: list[Message] = [model]
    while stack:  # every message in the graph: initializers, attributes, subgraphs, ...
        msg = stack.pop()
        if isinstance(msg, onnx.TensorProto) and (
                msg.data_location == onnx.TensorProto.EXTERNAL or len(msg.external_data)):
            found.append(next((e.value for e in msg.external_data if e.key == "location"),
                              msg.name))
        for fd, value in msg.ListFields():
            if isinstance(value, Message):
                stack.append(value)
            elif fd.type == fd.TYPE_MESSAGE:
                stack.extend(value)
    return found


@dataclass
class ModelSlot:
    """The active model, the previous one, and a validated candidate waiting for a cycle."""

    active: LoadedModel
    previous: LoadedModel | None = None
    store_dir: Path | None = None  # where uploads are kept (None: a temporary folder)
    max_upload_bytes: int = 64 * 1024 * 1024
    #: Uploads kept in ``store_dir`` besides those in use (active, previous, waiting, the
    #: last shadow); older ones are deleted after each accepted upload.
    keep_uploads: int = 8
    swaps: int = 0
    rejected: int = 0
    _pending: deque[LoadedModel] = field(default_factory=lambda: deque(maxlen=1))
    _lock: threading.Lock = field(default_factory=threading.Lock)  # API threads only
    _shadow_dir: Path | None = None

    # ----------------------------------------------------------- API side (any thread)
    def install_upload(self, card_bytes: bytes, onnx_bytes: bytes, *, threads: int = 1
                       ) -> LoadedModel:
        """Validate an uploaded card and graph and queue it for the next cycle."""
        model = self.prepare_upload(card_bytes, onnx_bytes, threads=threads)
        self._pending.append(model)  # replaces one still waiting
        return model

    def request(self, model: LoadedModel) -> None:
        """Queue an already validated model (a promoted shadow) for the next cycle."""
        self._pending.append(model)

    def prepare_upload(self, card_bytes: bytes, onnx_bytes: bytes, *, threads: int = 1,
                       source: str = "upload") -> LoadedModel:
        """Write an uploaded card and graph under our own names and validate them; nothing
        from the request names a path. The model is not queued. Every refusal counts in
        ``rejected``, those before anything is written (a pickle, not JSON) too."""
        try:
            return self._prepare(card_bytes, onnx_bytes, threads, source)
        except BaseException:
            with self._lock:
                self.rejected += 1
            raise

    def _prepare(self, card_bytes: bytes, onnx_bytes: bytes, threads: int, source: str
                 ) -> LoadedModel:
        if len(card_bytes) + len(onnx_bytes) > self.max_upload_bytes:
            raise ModelRejected(f"upload of {len(card_bytes) + len(onnx_bytes)} bytes is over "
                                f"the limit of {self.max_upload_bytes}")
        if is_pickle(onnx_bytes):
            raise ModelRejected("that is a pickle (PyTorch weights), not an ONNX graph: "
                                "pickles can run code and are never loaded; export with "
                                "hil export")
        external = external_data(onnx_bytes)
        if external:
            raise ModelRejected(f"the graph keeps tensor data in other files ({external[0]!r}"
                                f"{', ...' if len(external) > 1 else ''}): an upload is one "
                                "self-contained graph, and nothing it names is opened")
        try:
            card = json.loads(card_bytes.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ModelRejected(f"the card is not JSON: {exc}") from None
        if not isinstance(card, dict) or not isinstance(card.get("onnx"), dict):
            raise ModelRejected("the card names no ONNX graph (an 'onnx' entry with 'file' "
                                "and 'sha256', as hil export writes)")
        digest = hashlib.sha256(onnx_bytes).hexdigest()
        if card["onnx"].get("sha256") != digest:
            raise ModelRejected(f"the graph's SHA-256 {digest[:12]}… is not the card's")
        card["onnx"]["file"] = "model.onnx"
        with self._lock:
            root = self.store_dir or Path(tempfile.gettempdir()) / "hil-models"
            root.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=".upload-", dir=root))
            try:
                (tmp / "model.onnx").write_bytes(onnx_bytes)
                (tmp / "model.json").write_text(json.dumps(card, indent=1), encoding="utf-8")
                runner, p99 = validate_candidate(tmp / "model.json", self.active.runner,
                                                 threads=threads)
                final = root / digest[:16]
                if final.exists():
                    shutil.rmtree(final)
                tmp.rename(final)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
            runner.card_path = final / "model.json"
            if source == "shadow":
                self._shadow_dir = final
            self._prune(root, keep=final)
            return LoadedModel(runner, final / "model.json", digest, time.time(), source, p99)

    def _prune(self, root: Path, keep: Path) -> None:
        """Delete the oldest uploads beyond ``keep_uploads``, never one in use."""
        in_use = {keep, self._shadow_dir}
        for m in (self.active, self.previous, self.pending):
            if m is not None:
                in_use.add(m.card_path.parent)
        stored = [d for d in root.iterdir() if d.is_dir() and not d.name.startswith(".")
                  and d not in in_use and len(d.name) == 16]
        stored.sort(key=lambda d: d.stat().st_mtime, reverse=True)
        for old in stored[self.keep_uploads:]:
            shutil.rmtree(old, ignore_errors=True)

    def request_rollback(self) -> LoadedModel:
        with self._lock:
            if self.previous is None:
                raise ModelRejected("no previous model to roll back to")
            back = self.previous
            model = LoadedModel(back.runner, back.card_path, back.sha256, time.time(),
                                "rollback", back.p99_latency_s)
            self._pending.append(model)
            return model

    @property
    def pending(self) -> LoadedModel | None:
        return self._pending[0] if self._pending else None

    # -------------------------------------------------------------- the cycle's side
    def take(self) -> LoadedModel | None:
        """The candidate to swap in now, if any (called by the cycle thread at a cycle's
        start; one attribute read and write)."""
        try:
            model = self._pending.popleft()  # atomic: an upload racing it waits a cycle
        except IndexError:
            return None
        self.previous, self.active = self.active, model
        self.swaps += 1
        return model
