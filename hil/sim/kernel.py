"""The plant's compiled kernel: ``_plant_kernel.c`` as a shared library, loaded with ctypes.

The ride model's substeps, contact forces, MR dampers, the IMU's kinematics and low-pass
and the sensor models cost a few microseconds in C, where numpy's per-call overhead on
arrays of 4-17 elements made a closed-loop plant cycle cost over half a millisecond. One
ctypes call does a whole plant cycle (:class:`PlantCycle`), a whole block of open-loop
substeps (:meth:`Kernel.passive_block`, for :func:`hil.sim.run.simulate`) or a whole batch
of re-runs (:meth:`Kernel.passive_rows`, for :mod:`hil.model.ceiling`).

C, not a JIT: the same small library runs unchanged in the software-emulated VM of the
vcan suite, where compiling a JIT's code would take minutes. ``scripts/setup.sh`` builds it
(``python -m hil.sim.kernel build``), as does a wheel build where a compiler is there
(setup.py, an optional extension). The library embeds the SHA-256 of the source it was
built from and is used only while that matches the source beside it, so an edited kernel
never runs stale.

``HIL_PLANT_KERNEL`` selects the path: ``auto`` (the default: C where the library loads,
else numpy), ``c`` (C or a one-line error) or ``numpy`` (today's numpy code, unchanged).
The C code mirrors the numpy code operation by operation (``-ffp-contract=off``: no fused
multiply-adds); the two differ only by the summation order inside numpy's matrix products
and its vectorised sin/cos/tanh, a few units in the last place per substep
(tests/test_sim_kernel.py states the tolerances). The sensors' noise is numpy's own draws,
passed in, so the recorded readings are the same.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
from collections import deque
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hil.errors import HilError
from hil.sim.mr_damper import MRDamper
from hil.units import DEG_PER_RAD, GRAVITY_MPS2

if TYPE_CHECKING:
    from hil.sim.mr_damper import MRDamperParams
    from hil.sim.semi_active import SemiActiveRide
    from hil.sim.sensors import SensorConfig
    from hil.sim.vehicle import RideModel

ENV = "HIL_PLANT_KERNEL"
MODES = ("auto", "c", "numpy")
SOURCE = Path(__file__).with_name("_plant_kernel.c")
#: Where ``python -m hil.sim.kernel build`` puts the library (setup.py's extension is
#: found too: ``_plant_kernel.cpython-*.so``).
LIBRARY = Path(__file__).with_name("_plant_kernel.so")
#: Flags for every build: no -march (the same binary runs in the VM and in containers),
#: no fused multiply-add (numpy rounds each product).
CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off")
ABI = 2

NQ, NX, NW, NC, MAX_SECTIONS = 7, 14, 17, 4, 4
NOISE_PER_SAMPLE = 10
PENDING_WIDTH = 5
#: The plant cycle's sample row (``ROW_*`` in the C source): name -> (offset, width).
ROW = {"x": (0, 14), "zr": (14, 4), "w": (18, 17), "qdd": (35, 7), "speed": (42, 1),
       "force": (43, 3), "rate": (46, 3), "imu_accel": (49, 3), "imu_rate": (52, 3),
       "wheel": (55, 4), "cmd": (59, 4), "eff": (63, 4), "damper_force": (67, 4),
       "travel_mm": (71, 4)}
ROW_WIDTH = 75
#: The same as slices of a row.
SLICE = {name: slice(start, start + width) for name, (start, width) in ROW.items()}

_D = ctypes.c_double


class _Model(ctypes.Structure):
    _fields_ = [
        ("phi", _D * NX * NX), ("road0", _D * NC * NX), ("road1", _D * NC * NX),
        ("gamma_ext", _D * NC * NX), ("gamma_pitch", _D * NX),
        ("gamma_nl", _D * (2 * NC) * NX), ("defl", _D * NQ * NC),
        ("kt", _D * NC), ("ct", _D * NC), ("tyre_static", _D * NC), ("bump", _D * NC),
        ("rebound", _D * NC), ("k_stop", _D), ("h", _D),
        ("acc_a", _D * NX * NQ), ("acc_br", _D * NC * NQ), ("acc_bw", _D * NW * NQ),
        ("c0", _D), ("c_growth", _D), ("yield0", _D), ("yield_max", _D), ("i_sat", _D),
        ("v_smooth", _D), ("i_min", _D), ("i_max", _D), ("lag", _D),
        ("imu_offset", _D * 3), ("gravity", _D), ("deg_per_rad", _D),
        ("sos", _D * 6 * MAX_SECTIONS), ("zi_unit", _D * 2 * MAX_SECTIONS),
        ("accel_bias", _D * 3), ("accel_noise", _D), ("accel_lsb", _D),
        ("gyro_bias_dps", _D * 3), ("gyro_noise_dps", _D), ("gyro_lsb_dps", _D),
        ("wheel_noise", _D), ("wheel_lsb", _D), ("rolling_radius", _D),
        ("radius_share", _D), ("n_sections", ctypes.c_int), ("pad_", ctypes.c_int),
    ]


class _State(ctypes.Structure):
    _fields_ = [
        ("x", _D * NX), ("damper_time", _D), ("target", _D * NC), ("effective", _D * NC),
        ("commanded", _D * NC), ("zi_force", _D * 3 * 2 * MAX_SECTIONS),
        ("zi_rate", _D * 3 * 2 * MAX_SECTIONS), ("filter_started", _D),
    ]


def _view(field: ctypes.Array) -> np.ndarray:  # type: ignore[type-arg]
    """A numpy array on a ctypes field's memory (no copy)."""
    return np.ctypeslib.as_array(field)


def _ptr(a: np.ndarray) -> int:
    if a.dtype != np.float64 or not a.flags.c_contiguous:
        raise ValueError("the plant kernel takes C-contiguous float64 arrays")
    return a.ctypes.data


# --------------------------------------------------------------------------- the library
def source_sha256() -> str:
    return hashlib.sha256(SOURCE.read_bytes()).hexdigest()


def build(out: Path = LIBRARY, compiler: str | None = None) -> Path:
    """Compile the kernel into ``out`` (a temporary file, then renamed: a process that has
    the old one loaded keeps it). Raises HilError with the compiler's message on failure."""
    cc = compiler or os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if not cc:
        raise HilError("plant kernel: no C compiler (gcc or cc) on PATH")
    out = Path(out)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    cmd = [cc, *CFLAGS, f'-DHIL_KERNEL_SHA256="{source_sha256()}"', "-o", str(tmp),
           str(SOURCE), "-lm"]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if done.returncode:
            last = (done.stderr or done.stdout).strip().splitlines()[-1:]
            raise HilError(f"plant kernel: {' '.join(cmd)} failed: {''.join(last)}")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def _candidates() -> list[Path]:
    here = SOURCE.parent
    return [LIBRARY, *sorted(here.glob("_plant_kernel.cpython-*.so")),
            *sorted(here.glob("_plant_kernel.*.pyd"))]


def _open(path: Path) -> ctypes.CDLL:
    """Load one library and check it is this source's build, with these structs."""
    lib = ctypes.CDLL(str(path))
    lib.hil_kernel_abi.restype = ctypes.c_int
    lib.hil_kernel_source_sha256.restype = ctypes.c_char_p
    if lib.hil_kernel_abi() != ABI:
        raise OSError(f"ABI {lib.hil_kernel_abi()}, expected {ABI}")
    built_from = lib.hil_kernel_source_sha256().decode()
    if SOURCE.exists() and built_from != source_sha256():
        raise OSError("built from another version of _plant_kernel.c (stale)")
    sizes = (ctypes.c_long * 4)()
    lib.hil_kernel_sizes(sizes)
    want = (ctypes.sizeof(_Model), ctypes.sizeof(_State), ROW_WIDTH, NOISE_PER_SAMPLE)
    if tuple(sizes) != want:
        raise OSError(f"struct sizes {tuple(sizes)}, expected {want}")
    v, i = ctypes.c_void_p, ctypes.c_int
    lib.hil_plant_cycle.argtypes = [v, v, i, v, v, v, v, v, i, v, v]
    lib.hil_plant_cycle.restype = i
    lib.hil_passive_block.argtypes = [v, v, i, v, v, v, i, v, v]
    lib.hil_passive_block.restype = None
    lib.hil_passive_rows.argtypes = [v, i, i, v, v, v, i, v]
    lib.hil_passive_rows.restype = None
    return lib


@cache
def _load() -> tuple[ctypes.CDLL | None, str]:
    """The library and its path, or None and why not (once per process)."""
    reasons = []
    for path in _candidates():
        if not path.exists():
            continue
        try:
            return _open(path), str(path)
        except OSError as exc:
            reasons.append(f"{path.name}: {exc}")
    if not reasons:
        return None, f"no compiled kernel beside {SOURCE.name}"
    return None, "; ".join(reasons)


def mode() -> str:
    value = os.environ.get(ENV, "auto").strip().lower() or "auto"
    if value not in MODES:
        raise HilError(f"{ENV}={value!r}: use one of {', '.join(MODES)}")
    return value


def active() -> Kernel | None:
    """The kernel to use now (``HIL_PLANT_KERNEL``), or None for the numpy path."""
    chosen = mode()
    if chosen == "numpy":
        return None
    lib, where = _load()
    if lib is None:
        if chosen == "c":
            raise HilError(f"{ENV}=c but the plant kernel does not load ({where}); build it "
                           "with `python -m hil.sim.kernel build` (scripts/setup.sh does)")
        return None
    return Kernel(lib, where)


def describe() -> str:
    """One line for a user: which path the plant runs on, and why."""
    try:
        chosen = mode()
    except HilError as exc:
        return str(exc)
    if chosen == "numpy":
        return f"plant kernel: numpy ({ENV}=numpy)"
    lib, where = _load()
    if lib is not None:
        return f"plant kernel: C ({where})"
    return (f"plant kernel: numpy fallback, 2-3x slower plant ({where}; scripts/setup.sh "
            "or `python -m hil.sim.kernel build` builds it)")


def fallback_note() -> str | None:
    """:func:`describe` where the C kernel was wanted (auto) but does not load; else None."""
    try:
        if mode() != "auto":
            return None
    except HilError as exc:
        return str(exc)
    return None if _load()[0] is not None else describe()


# --------------------------------------------------------------------------- the model
def model_struct(model: RideModel, damper: MRDamperParams | None = None,
                 sensors: SensorConfig | None = None, rate_hz: float | None = None,
                 imu_offset_from_cg_m: np.ndarray | None = None) -> _Model:
    """The C model of a ride model (and, for a plant cycle, its dampers and sensors)."""
    from hil.iir import butter2_lowpass_sos, sosfilt_zi

    m = _Model()
    _view(m.phi)[:] = model._phi
    _view(m.road0)[:] = model._road0
    _view(m.road1)[:] = model._road1
    _view(m.gamma_ext)[:] = model._gamma_ext
    _view(m.gamma_pitch)[:] = model._gamma_pitch
    _view(m.gamma_nl)[:] = model._gamma_nl
    _view(m.defl)[:] = model._d
    _view(m.kt)[:] = model._kt
    _view(m.ct)[:] = model._ct
    _view(m.tyre_static)[:] = model._tyre_static_n
    _view(m.bump)[:] = model._bump_m
    _view(m.rebound)[:] = model._rebound_m
    m.k_stop = float(model._k_stop)
    m.h = float(model.substep_s)
    _view(m.acc_a)[:] = model._a[NQ:]
    _view(m.acc_br)[:] = model._br[NQ:]
    _view(m.acc_bw)[:] = model._bw[NQ:]
    if damper is not None:
        m.c0, m.c_growth = damper.viscous_ns_per_m, damper.viscous_growth_ns_per_m_per_a
        m.yield0, m.yield_max = damper.yield_zero_n, damper.yield_max_n
        m.i_sat, m.v_smooth = damper.yield_saturation_a, damper.smoothing_velocity_mps
        m.i_min, m.i_max, m.lag = damper.current_min_a, damper.current_max_a, damper.lag_s
    m.gravity, m.deg_per_rad = GRAVITY_MPS2, DEG_PER_RAD
    if imu_offset_from_cg_m is not None:
        _view(m.imu_offset)[:] = imu_offset_from_cg_m
    if sensors is not None:
        if rate_hz is None:
            raise ValueError("the sensors' low-pass needs the rate it runs at")
        if sensors.bandwidth_hz:
            sos = butter2_lowpass_sos(sensors.bandwidth_hz, rate_hz)
            _view(m.sos)[:len(sos)] = sos
            _view(m.zi_unit)[:len(sos)] = sosfilt_zi(sos)
            m.n_sections = len(sos)
        _view(m.accel_bias)[:] = sensors.accel_bias_mps2
        _view(m.gyro_bias_dps)[:] = sensors.gyro_bias_dps
        m.accel_noise, m.accel_lsb = sensors.accel_noise_mps2, sensors.accel_lsb_mps2
        m.gyro_noise_dps, m.gyro_lsb_dps = sensors.gyro_noise_dps, sensors.gyro_lsb_dps
        m.wheel_noise, m.wheel_lsb = sensors.wheel_speed_noise_mps, sensors.wheel_speed_lsb_mps
        m.rolling_radius = model.params.rolling_radius_m
        m.radius_share = sensors.rolling_radius_deflection_share
    return m


def compiled(model: RideModel) -> _Model:
    """The C model of a ride model, made once per model (its matrices never change)."""
    m = model.__dict__.get("_kernel_model")
    if m is None:
        m = model.__dict__["_kernel_model"] = model_struct(model)
    return m


class Kernel:
    """The loaded library's entry points."""

    def __init__(self, lib: ctypes.CDLL, path: str) -> None:
        self.lib = lib
        self.path = path

    def run(self, model: RideModel, zr: np.ndarray, moment: np.ndarray | None,
            external_force_n: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`RideModel.run` in C: ``len(zr) - 1`` substeps, ``model.x`` advanced."""
        n = len(zr) - 1
        zr = np.ascontiguousarray(zr, dtype=np.float64)
        if zr.shape != (n + 1, NC) or n < 0:
            raise ValueError(f"run: the road must be (n + 1, 4), got {zr.shape}")
        if moment is not None:
            moment = np.ascontiguousarray(moment, dtype=np.float64)
            if moment.shape[0] < n:
                raise ValueError("run: one pitch moment per substep")
        stride = 0
        if external_force_n is not None:
            external_force_n = np.ascontiguousarray(external_force_n, dtype=np.float64)
            if external_force_n.shape == (NC,):
                stride = 0
            elif external_force_n.ndim == 2 and external_force_n.shape[0] >= n:
                stride = NC
            else:
                raise ValueError("run: external forces (4,) or one row of 4 per substep")
        states, inputs = np.empty((n, NX)), np.empty((n, NW))
        x = np.array(model.x, dtype=np.float64)
        self.lib.hil_passive_block(
            ctypes.addressof(compiled(model)), _ptr(x), n, _ptr(zr),
            None if moment is None else _ptr(moment),
            None if external_force_n is None else _ptr(external_force_n), stride,
            _ptr(states), _ptr(inputs))
        model.x = x
        return states, inputs

    def passive_rows(self, model: RideModel, x0: np.ndarray, zr: np.ndarray,
                     moment: np.ndarray | None, n_sub: int) -> np.ndarray:
        """hil.model.ceiling's re-runs: states ``x0`` (R, 14) over ``steps`` substeps on
        roads ``zr`` (R, steps + 1, 4) and moments (R, >= steps + 1) -> the body truth (R, 3,
        steps // n_sub) at every n_sub-th substep's start from the n_sub-th."""
        rows, width = zr.shape[0], zr.shape[1]
        steps = width - 1
        x0 = np.ascontiguousarray(x0, dtype=np.float64)
        zr = np.ascontiguousarray(zr, dtype=np.float64)
        if moment is not None:
            moment = np.ascontiguousarray(moment[:, :width], dtype=np.float64)
            if moment.shape != (rows, width):
                raise ValueError("passive_rows: one moment per road sample")
        modes = np.empty((rows, 3, steps // n_sub))
        self.lib.hil_passive_rows(ctypes.addressof(compiled(model)), rows, steps, _ptr(x0),
                                  _ptr(zr), None if moment is None else _ptr(moment), n_sub,
                                  _ptr(modes))
        return modes

    def plant(self, ride: SemiActiveRide, sensors: SensorConfig, rate_hz: float,
              imu_offset_from_cg_m: np.ndarray, rng: np.random.Generator) -> PlantCycle:
        return PlantCycle(self, ride, sensors, rate_hz, imu_offset_from_cg_m, rng)


def _shared_array(field: str) -> property:
    """A damper array attribute kept in the kernel's state: read as its view, assigned in
    place, so the C cycle and ``MRDamper``'s own code see one array."""

    def get(self: SharedStateDamper) -> np.ndarray:
        return self._views[field]

    def set_(self: SharedStateDamper, value: np.ndarray) -> None:
        self._views[field][:] = value

    return property(get, set_)


class SharedStateDamper(MRDamper):
    """:class:`MRDamper` whose time, set-points and effective currents live in the kernel's
    state, so the C cycle steps the very damper ``command`` sets; ``step`` (numpy) still
    works on it."""

    def __init__(self, params: MRDamperParams | None, state: _State) -> None:
        self._state = state
        self._views = {name: _view(getattr(state, name))
                       for name in ("target", "effective", "commanded")}
        super().__init__(params)

    @property  # type: ignore[override]
    def time_s(self) -> float:
        return self._state.damper_time

    @time_s.setter
    def time_s(self, value: float) -> None:
        self._state.damper_time = value

    _target = _shared_array("target")  # type: ignore[assignment]
    _effective = _shared_array("effective")  # type: ignore[assignment]
    _commanded = _shared_array("commanded")  # type: ignore[assignment]


class PlantCycle:
    """A closed-loop plant's cycles in C. Takes over ``ride``: its damper becomes a
    :class:`SharedStateDamper` and ``ride.model.x`` a view of the kernel's state. Keeps the
    sample rows of the track (``keep``) in blocks, for the record."""

    BLOCK_ROWS = 4096
    NOISE_SAMPLES = 512

    def __init__(self, kernel: Kernel, ride: SemiActiveRide, sensors: SensorConfig,
                 rate_hz: float, imu_offset_from_cg_m: np.ndarray,
                 rng: np.random.Generator) -> None:
        self._fn = kernel.lib.hil_plant_cycle
        self._model = model_struct(ride.model, ride.damper.params, sensors, rate_hz,
                                   imu_offset_from_cg_m)
        self._state = _State()
        self._model_addr = ctypes.addressof(self._model)
        self._state_addr = ctypes.addressof(self._state)
        x = _view(self._state.x)
        x[:] = ride.model.x
        ride.model.x = x
        old = ride.damper
        ride.damper = damper = SharedStateDamper(old.params, self._state)
        damper._target = old._target
        damper._effective = old._effective
        damper._commanded = old._commanded
        damper.time_s = old.time_s
        damper._pending = old._pending
        damper.clamp_count = old.clamp_count
        self.damper: SharedStateDamper = damper
        self._rng = rng
        self._noise = np.empty(0)
        self._noise_addr = 0
        self._noise_next = 0
        self._pending = np.empty((8, PENDING_WIDTH))
        self._scratch = np.zeros(ROW_WIDTH)
        self._scratch_addr = self._scratch.ctypes.data
        self._blocks: list[np.ndarray] = []
        self._block_addr = 0
        self.rows = 0  # sample rows kept
        self._chunk: tuple[np.ndarray, ...] = ()
        self._chunk_addr = (0, 0, 0, 0)

    def set_chunk(self, zr: np.ndarray, speed: np.ndarray, accel: np.ndarray,
                  moment: np.ndarray) -> None:
        """The road (n + 1, 4), speeds, accelerations and pitch moments the next cycles
        read from (kept referenced here)."""
        self._chunk = tuple(np.ascontiguousarray(a, dtype=np.float64)
                            for a in (zr, speed, accel, moment))
        self._chunk_addr = tuple(_ptr(a) for a in self._chunk)  # type: ignore[assignment]

    def cycle(self, offset: int, n: int, sample: bool, keep: bool) -> np.ndarray:
        """``n`` substeps from chunk row ``offset``; ``sample``: read the sensors (draws
        their noise); ``keep``: store the row for the record. Returns the row."""
        if keep:
            i = self.rows % self.BLOCK_ROWS
            if i == 0:
                self._blocks.append(np.empty((self.BLOCK_ROWS, ROW_WIDTH)))
                self._block_addr = self._blocks[-1].ctypes.data
            row_addr = self._block_addr + 8 * ROW_WIDTH * i
        else:
            row_addr = self._scratch_addr
        noise = None
        if sample:
            if self._noise_next == len(self._noise):
                # Numpy's normal(0, s, size) is 0 + s * standard_normal, draw for draw, so
                # a block of standard normals is the same stream the numpy path takes.
                self._noise = self._rng.standard_normal(NOISE_PER_SAMPLE * self.NOISE_SAMPLES)
                self._noise_addr = self._noise.ctypes.data
                self._noise_next = 0
            noise = self._noise_addr + 8 * self._noise_next
            self._noise_next += NOISE_PER_SAMPLE
        pending: deque = self.damper._pending  # type: ignore[type-arg]
        n_pending, pend_addr = len(pending), None
        if n_pending:
            if n_pending > len(self._pending):
                self._pending = np.empty((2 * n_pending, PENDING_WIDTH))
            for j, (at, currents) in enumerate(pending):
                self._pending[j, 0] = at
                self._pending[j, 1:] = currents
            pend_addr = self._pending.ctypes.data
        zr, speed, accel, moment = self._chunk_addr
        used = self._fn(self._model_addr, self._state_addr, n, zr + 32 * offset,
                        speed + 8 * offset, accel + 8 * offset, moment + 8 * offset,
                        pend_addr, n_pending, noise, row_addr)
        for _ in range(used):
            pending.popleft()
        if keep:
            self.rows += 1
            return self._blocks[-1][i]
        return self._scratch

    def kept(self, field: str | None = None) -> np.ndarray:
        """The sample rows kept so far, (rows, ROW_WIDTH), or one field of them (rows,
        width; speed (rows,)): a copy, from any thread (rows counted are complete)."""
        rows, blocks = self.rows, list(self._blocks)
        cols = slice(None) if field is None else SLICE[field]
        if not rows:
            return np.zeros((0, ROW_WIDTH))[:, cols]
        out = np.concatenate([b[:, cols] for b in blocks])[:rows]
        return out[:, 0].copy() if field == "speed" else out

    def kept_since(self, field: str, start: int) -> np.ndarray:
        """One field (rows, width) of the sample rows kept from row ``start`` on: a copy of
        those rows only, for an observer that reads the newest every few cycles."""
        rows, blocks, size = self.rows, list(self._blocks), self.BLOCK_ROWS
        cols = SLICE[field]
        out = [blocks[b][max(start - b * size, 0):min(rows - b * size, size), cols]
               for b in range(max(start, 0) // size, -(-rows // size))]
        return np.concatenate(out) if out else np.zeros((0, cols.stop - cols.start))

    @staticmethod
    def field(rows: np.ndarray, name: str) -> np.ndarray:
        """One field of :meth:`kept` rows (a copy)."""
        out = rows[:, SLICE[name]]
        return (out[:, 0] if name == "speed" else out).copy()


def main(argv: list[str] | None = None) -> int:
    """``python -m hil.sim.kernel build [--if-needed] | status``."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["build"]:
        if "--if-needed" in args and _load()[0] is not None:
            print(f"plant kernel: up to date ({_load()[1]})")
            return 0
        try:
            path = build()
        except HilError as exc:
            print(exc, file=sys.stderr)
            return 1
        _load.cache_clear()
        lib, where = _load()
        if lib is None:
            print(f"plant kernel: built {path} but it does not load: {where}", file=sys.stderr)
            return 1
        print(f"plant kernel: built {path}")
        return 0
    if args[:1] == ["status"]:
        print(describe())
        return 0 if _load()[0] is not None else 1
    print("usage: python -m hil.sim.kernel build [--if-needed] | status", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
