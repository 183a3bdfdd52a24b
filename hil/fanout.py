"""Independent cases fanned out: in this process, on a local Ray, or on a Ray cluster.

A sweep is a list of :class:`Task`: a name, a module-level function with its arguments, and
optionally the index of another task whose result it takes as its last argument (the oracle
takes its skyhook run's record). :func:`fan_out` runs them and hands each result over as it
finishes. Every path runs the same function on the same arguments, so the results do not
depend on where they ran.

With a :class:`ResultStore`, each result is written as soon as it arrives, under a key made
of the task's identity and a fingerprint of the installed code: running the same sweep again
loads what finished instead of redoing it, and any change to the code (or the bundled model)
starts afresh. A task that raises is retried once, then reported by name; the others go on.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import pickle
import socket
import sys
import tempfile
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from hil.errors import HilError

#: How many times a failed task is run again before it is reported.
RETRIES = 1
_PACKAGES = ("hil", "service", "sim_ecu")


@dataclass(frozen=True)
class Task:
    label: str  # for progress lines and failure reports
    fn: Callable[..., Any]  # importable by name on every worker: a module-level function
    args: tuple[Any, ...] = ()
    #: What makes two tasks the same computation (a repr of the case and its settings).
    identity: str = ""
    #: Index of the task whose result is passed as the last argument.
    needs: int | None = None

    def key(self) -> str:
        text = "\n".join((self.fn.__module__, self.fn.__qualname__, self.identity,
                          code_fingerprint()))
        return hashlib.sha256(text.encode()).hexdigest()[:24]


@dataclass(frozen=True)
class Failure:
    label: str
    error: str  # the exception's last line

    def __str__(self) -> str:
        return f"{self.label}: {self.error}"


@dataclass
class Outcome:
    values: list[Any]  # in task order; None where the task failed
    failures: list[Failure] = field(default_factory=list)
    resumed: int = 0  # results loaded from the store instead of run

    def finished(self, what: str) -> list[Any]:
        """The values of the tasks that finished, in task order; the failures as one
        error when none did."""
        values = [v for v in self.values if v is not None]
        if not values:
            self.raise_failures(what)
        return values

    def raise_failures(self, what: str) -> None:
        if self.failures:
            raise HilError(f"{what}: {len(self.failures)} of {len(self.values)} failed: "
                           + "; ".join(str(f) for f in self.failures))


@dataclass(frozen=True)
class FanoutOptions:
    """Where the tasks run: ``jobs`` 1 and no address is this process; more jobs start a
    local Ray with that many CPUs; an address (or ``RAY_ADDRESS``) joins a cluster."""

    jobs: int = 1
    ray_address: str | None = None
    store: Path | None = None  # where finished results are kept (None: nowhere)
    fresh: bool = False  # ignore what the store holds (and overwrite it)

    @property
    def address(self) -> str | None:
        return self.ray_address or os.environ.get("RAY_ADDRESS") or None

    def describe(self, tasks: int | None = None) -> str:
        """Where ``tasks`` tasks will run (one runs in this process unless on a cluster)."""
        if self.address:
            return f"on the Ray cluster at {self.address}"
        if self.jobs > 1 and (tasks is None or tasks > 1):
            return f"on a local Ray, {min(self.jobs, os.cpu_count() or 1)} workers"
        return "in this process"


class ResultStore:
    """One pickle per finished task, written atomically (a killed sweep leaves no half
    file). A cache of this machine's own runs, not an exchange format."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)

    def _path(self, key: str) -> Path:
        return self.folder / f"{key}.pkl"

    def has(self, key: str) -> bool:
        return self._path(key).is_file()

    def load(self, key: str) -> Any:
        with self._path(key).open("rb") as fh:
            return pickle.load(fh)

    def save(self, key: str, value: Any) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.folder, suffix=".part")
        try:
            with os.fdopen(fd, "wb") as fh:
                pickle.dump(value, fh, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(tmp, self._path(key))
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def discard(self, keys: Sequence[str]) -> None:
        """Remove these results (and any half-written file), and the folder once empty:
        for a sweep whose results, once combined, are kept elsewhere (hil dataset)."""
        for key in keys:
            self._path(key).unlink(missing_ok=True)
        if self.folder.is_dir():
            for part in self.folder.glob("*.part"):
                part.unlink(missing_ok=True)
            with contextlib.suppress(OSError):  # not empty: other files are not ours
                self.folder.rmdir()


def files_fingerprint(*paths: str | Path) -> str:
    """Name, size and modification time of each file (a folder's files, recursively): a
    task's input files in its identity, so that a changed input is run again."""
    digest = hashlib.sha256()
    for path in map(Path, paths):
        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        for f in files:
            try:
                st = f.stat()
            except OSError:
                digest.update(f"{f}\0missing\n".encode())
                continue
            digest.update(f"{f}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return digest.hexdigest()[:16]


@cache
def code_fingerprint() -> str:
    """A hash of every file of the three packages (sources, DBC, bundled model)."""
    import importlib.util

    digest = hashlib.sha256()
    for name in _PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.submodule_search_locations:
            continue
        root = Path(next(iter(spec.submodule_search_locations)))
        for path in sorted(root.rglob("*")):
            if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc":
                digest.update(str(path.relative_to(root)).encode())
                digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


OnResult = Callable[[int, Any, bool], None]  # task index, value, resumed from the store


def fan_out(tasks: Sequence[Task], options: FanoutOptions | None = None,
            on_result: OnResult | None = None, *, keep: bool = True) -> Outcome:
    """Run every task (its ``needs`` first); results in task order. ``keep`` False: each
    result only goes to ``on_result`` (and the store), and ``values`` holds None for it,
    for results too big to hold all at once (a task another needs is kept until the end)."""
    options = options or FanoutOptions()
    for i, t in enumerate(tasks):
        if t.needs is not None and not (0 <= t.needs < len(tasks) and t.needs != i
                                        and tasks[t.needs].needs is None):
            raise ValueError(f"task {t.label!r} needs task {t.needs}: it must be another "
                             "task, one that needs none")
    store = ResultStore(options.store) if options.store is not None else None
    keys = [t.key() for t in tasks] if store is not None else [""] * len(tasks)
    outcome = Outcome([None] * len(tasks))
    done: set[int] = set()
    needed = {t.needs for t in tasks if t.needs is not None}

    def finished(i: int, value: Any, resumed: bool = False) -> None:
        outcome.values[i] = value
        done.add(i)
        if store is not None and not resumed:
            store.save(keys[i], value)
        if on_result is not None:
            on_result(i, value, resumed)
        if not keep and i not in needed:
            outcome.values[i] = None

    if store is not None and not options.fresh:
        for i, key in enumerate(keys):
            if store.has(key):
                try:
                    value = store.load(key)
                except Exception:  # a file from elsewhere or damaged: run the task again
                    continue
                outcome.resumed += 1
                finished(i, value, resumed=True)
    todo = [i for i in _dependency_order(tasks) if i not in done]
    if todo:
        # One task gains nothing from a local Ray's start-up.
        ray = options.address is not None or (options.jobs > 1 and len(todo) > 1)
        run = _run_on_ray if ray else _run_here
        run(tasks, todo, outcome, finished, done, options)
    return outcome


def _dependency_order(tasks: Sequence[Task]) -> list[int]:
    first = [i for i, t in enumerate(tasks) if t.needs is None]
    return first + [i for i, t in enumerate(tasks) if t.needs is not None]


def _needed(tasks: Sequence[Task], i: int, outcome: Outcome) -> tuple[Any, ...]:
    j = tasks[i].needs
    return () if j is None else (outcome.values[j],)


def _run_here(tasks: Sequence[Task], todo: list[int], outcome: Outcome,
              finished: Callable[..., None], done: set[int], options: FanoutOptions) -> None:
    failed: set[int] = set()
    for i in todo:
        task = tasks[i]
        if task.needs is not None and task.needs in failed:
            outcome.failures.append(Failure(task.label, f"needs {tasks[task.needs].label}, "
                                                        "which failed"))
            failed.add(i)
            continue
        for attempt in range(RETRIES + 1):
            try:
                value = task.fn(*task.args, *_needed(tasks, i, outcome))
            except Exception as exc:
                if attempt == RETRIES:
                    outcome.failures.append(Failure(task.label, _last_line(exc)))
                    failed.add(i)
            else:
                finished(i, value)
                break


def _last_line(exc: BaseException) -> str:
    # A HilError is the user's, and says it all (docs/architecture.md, principle 6); any
    # other exception is named by its type.
    text = str(exc) if isinstance(exc, HilError) else traceback.format_exception_only(exc)[-1]
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return lines[-1].strip() if lines else type(exc).__name__


# ------------------------------------------------------------------ Ray
def _run_on_ray(tasks: Sequence[Task], todo: list[int], outcome: Outcome,
                finished: Callable[..., None], done: set[int], options: FanoutOptions
                ) -> None:
    ray = _import_ray()
    started = connect(options)
    remote = ray.remote(num_cpus=1, max_retries=RETRIES, retry_exceptions=True)(_call)
    needed = {t.needs for t in tasks if t.needs is not None}
    refs: dict[int, Any] = {}  # finished results another task needs, left in the store
    pending: dict[Any, int] = {}
    waiting = list(todo)
    failed: set[int] = set()
    try:
        while waiting or pending:
            # A task that needs another goes when that one has finished; its result then
            # travels from the object store to the worker, not through this process.
            for i in list(waiting):
                j = tasks[i].needs
                if j is not None and j in failed:
                    waiting.remove(i)
                    failed.add(i)
                    outcome.failures.append(Failure(tasks[i].label, f"needs {tasks[j].label},"
                                                                    " which failed"))
                    continue
                if j is not None and j not in done:
                    continue
                extra = () if j is None else (refs[j] if j in refs
                                              else ray.put(outcome.values[j]),)
                waiting.remove(i)
                # Top-level arguments: Ray resolves an ObjectRef there, not inside a tuple.
                ref = remote.options(name=tasks[i].label[:100]).remote(tasks[i].fn,
                                                                        tasks[i].args, *extra)
                pending[ref] = i
            if not pending:
                continue
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                i = pending.pop(ref)
                try:
                    value = ray.get(ref)
                except Exception as exc:
                    failed.add(i)
                    cause = getattr(exc, "cause", None)
                    outcome.failures.append(Failure(tasks[i].label, _last_line(
                        cause if isinstance(cause, BaseException) else exc)))
                else:
                    if i in needed:
                        refs[i] = ref
                    finished(i, value)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


def _call(fn: Callable[..., Any], args: tuple[Any, ...], *extra: Any) -> Any:
    return fn(*args, *extra)


def _import_ray():  # type: ignore[no-untyped-def]
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError:
        raise HilError("this needs Ray (--jobs above 1 or --ray-address), which this install "
                       "leaves out: pip install 'pigcnn-hil[ray]'") from None
    return ray


def connect(options: FanoutOptions) -> bool:
    """Join the cluster at the options' address, or start a local Ray; True when this call
    started (and so must shut down) the Ray runtime. Workers run one compute thread each."""
    ray = _import_ray()
    if ray.is_initialized():
        return False
    quiet = {"logging_level": logging.WARNING, "log_to_driver": False,
             "runtime_env": {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                                          "TQDM_DISABLE": "1"}}}
    address = options.address
    if address:
        check_address(address)
        try:
            with _neutral_cwd():
                ray.init(address=address, **quiet)
        except Exception as exc:
            raise HilError(f"--ray-address {address}: cannot join a Ray cluster there "
                           f"({_last_line(exc)})") from None
        return True
    cpus = os.cpu_count() or 1
    if options.jobs > cpus:
        print(f"hil: --jobs {options.jobs} on {cpus} CPUs: the local Ray gets {cpus}",
              file=sys.stderr)
    # "local": a Ray of our own, even where this machine runs a cluster (``ray start``
    # leaves its address in /tmp/ray, and a plain ray.init() would join it).
    with _neutral_cwd():
        ray.init(address="local", num_cpus=min(options.jobs, cpus), include_dashboard=False,
                 object_store_memory=_object_store_bytes(), **quiet)
    return True


_WORKER_CWD: list[tempfile.TemporaryDirectory] = []


@contextlib.contextmanager
def _neutral_cwd() -> Iterator[None]:
    """Ray puts the driver's working folder first on its workers' import path: a folder
    there named like a package (a ``hil/`` that ``hil export --out hil/model/bundled``
    made) would shadow the installed one. So ray.init runs from an empty folder of its own
    (which a local Ray's workers then run in), and the tasks carry absolute paths."""
    if not _WORKER_CWD:
        _WORKER_CWD.append(tempfile.TemporaryDirectory(prefix="hil-ray-"))
    here = os.getcwd()
    os.chdir(_WORKER_CWD[0].name)
    try:
        yield
    finally:
        os.chdir(here)


def _object_store_bytes() -> int:
    # Ray's default takes 30 % of the memory as shared memory; the results here are tens
    # of MB.
    return 512 * 1024 ** 2


def check_address(address: str) -> None:
    """A one-line error when nothing listens at ``host:port`` (Ray itself retries for
    minutes before it gives up on a wrong address)."""
    if address == "auto":
        return
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise HilError(f"--ray-address {address!r}: expected HOST:PORT (the head's GCS "
                       "address, e.g. 10.0.0.5:6379) or auto")
    try:
        with socket.create_connection((host, int(port)), timeout=5.0):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise HilError(f"--ray-address {address}: no Ray cluster answers there "
                       f"({reason})") from None
