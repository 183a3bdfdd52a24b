"""The causal ceiling: how well the next 0.5 s of band energy can be known at time t.

A generous but causal predictor, per condition of ``hil eval``. At each scored sample t
it re-runs the simulator's own plant (:meth:`hil.sim.vehicle.RideModel.substep_many`,
the matrices and contact forces of the run) from the **true full state at t** (body and
wheels, positions and velocities) and predicts the body motion of the next
``horizon_s + tail_s``. What it knows, exactly:

* the vehicle (its parameters, mass, wheelbase L) and the run's speed profile ahead;
* the body truth (the noise-free modes) up to and including t, and the state at t;
* the road only where the **front axle has already been**: every wheel sees the true
  road profile (as the simulator stores it, enveloped over the tyre's contact length) up
  to the last road sample at or behind the front axle's position at t, so the rear axle's road is
  known for the next L/v seconds; beyond that position the road is **held at its last
  known height** per wheel track (no obstacle, no roughness ahead: for an ISO 8608 road,
  whose displacement spectrum falls as n^-2 like a random walk's, holding the last value
  is the best guess of the height ahead; the roughness it misses is not modelled).

Its energy is the target's own definition (:mod:`hil.spectral.targets`): the mean band
power of the same Morlet CWT over samples t+1 … t+H, computed on the spliced signal
(truth up to t, the re-run after t), with the wavelet cut to ``past_s`` of that past and
the re-run's ``horizon_s + tail_s`` (zero beyond). So only the road ahead of the front
axle, the sensor noise and the CWT's far tails separate it from the target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.fft import fft, ifft, next_fast_len

from hil.sim import kernel as plant_kernel
from hil.sim.run import DriveSetup
from hil.sim.vehicle import N_DOF, RideModel
from hil.spectral.cwt import CwtConfig

#: The name the ceiling has in every table.
CEILING = "causal ceiling"


@dataclass(frozen=True)
class CeilingConfig:
    """How often and how far the ceiling re-runs the plant (its cost is about
    rows × (horizon_s + tail_s) × substep rate plant steps, batched ``chunk_rows`` wide)."""

    stride_s: float = 0.05
    horizon_s: float = 0.5
    #: Re-run beyond the horizon, so the CWT's right-hand side sees the predicted motion.
    tail_s: float = 0.5
    #: Truth before t that the CWT's left-hand side sees.
    past_s: float = 1.0
    chunk_rows: int = 256
    cwt: CwtConfig = field(default_factory=CwtConfig)

    def __post_init__(self) -> None:
        for name in ("stride_s", "horizon_s", "past_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ceiling {name} = {getattr(self, name)!r} must be positive")
        if self.tail_s < 0 or self.chunk_rows < 1:
            raise ValueError("ceiling tail_s must be >= 0 and chunk_rows >= 1")

    def samples(self, seconds: float) -> int:
        return round(seconds * self.cwt.sample_rate_hz)

    @cached_property
    def _kernel_spectra(self) -> tuple[np.ndarray, int, int]:
        """FFT of each scale's correlation kernel over the lags the window needs, the FFT
        length and the output offset."""
        past, horizon = self.samples(self.past_s), self.samples(self.horizon_s)
        future = horizon + self.samples(self.tail_s)
        length = past + 1 + future
        # W[n] = a^-1/2 Σ_k x[k] conj(psi((k - n)/a)) for n in past+1 … past+horizon:
        # as a convolution with h[j] = a^-1/2 conj(psi(-j/a)), j in -(future-1) … past+horizon.
        lags = np.arange(-(future - 1), past + horizon + 1)
        n_fft = next_fast_len(length + len(lags) - 1)
        b, c = self.cwt.bandwidth_b, self.cwt.center_c
        spectra = np.empty((self.cwt.n_scales, n_fft), complex)
        for s, a in enumerate(self.cwt.scales()):
            u = -lags / a
            psi = (math.pi * b) ** -0.5 * np.exp(-(u**2) / b) * np.exp(2j * math.pi * c * u)
            spectra[s] = fft(np.conj(psi) / math.sqrt(a), n_fft)
        return spectra, n_fft, future - 1

    def window_energy(self, segments: np.ndarray) -> np.ndarray:
        """Spliced segments (..., past + 1 + future): past_s of truth ending at t, then
        the prediction -> the mean band power over t+1 … t+H, (..., 4)."""
        spectra, n_fft, offset = self._kernel_spectra
        past, horizon = self.samples(self.past_s), self.samples(self.horizon_s)
        spectrum = fft(segments, n_fft, axis=-1)
        weights = self.cwt.band_matrix()
        out = np.zeros((*segments.shape[:-1], weights.shape[0]))
        first = offset + past + 1
        for s in range(self.cwt.n_scales):
            if not weights[:, s].any():
                continue
            w = ifft(spectrum * spectra[s], axis=-1)[..., first:first + horizon]
            power = (w.real**2 + w.imag**2).mean(axis=-1)
            out += power[..., None] * weights[:, s]
        return out


def ceiling_rows(valid_rows: np.ndarray, eval_stride: int, config: CeilingConfig) -> np.ndarray:
    """Positions, within the evaluated rows, of the rows the ceiling scores: every
    ``stride_s``, so the other predictors can be scored on exactly the same rows."""
    step = max(1, round(config.samples(config.stride_s) / eval_stride))
    return np.arange(0, len(valid_rows), step)


def ceiling_energy(setup: DriveSetup, state: np.ndarray, truth_modes: np.ndarray,
                   rows: np.ndarray, config: CeilingConfig | None = None,
                   preview_m: float = 0.0) -> np.ndarray:
    """The ceiling's energy of the next ``horizon_s`` at each sample of ``rows``: (R, 3, 4)
    in SI units². ``state`` (N, 14) is the run's plant state per sample (``simulate(...,
    keep_state=True)``) and ``truth_modes`` (3, N) its body truth (``record.modes()``);
    ``preview_m`` > 0 lets it see that far ahead of the front axle (not causal: tests)."""
    config = config or CeilingConfig()
    if not math.isclose(config.cwt.sample_rate_hz, setup.scenario.sample_rate_hz):
        raise ValueError(f"ceiling CWT at {config.cwt.sample_rate_hz:g} Hz, run at "
                         f"{setup.scenario.sample_rate_hz:g} Hz")
    rows = np.asarray(rows, dtype=int)
    past = config.samples(config.past_s)
    if len(rows) and (rows.min() < past or rows.max() >= len(state)):
        raise ValueError(f"ceiling rows must lie in [{past}, {len(state)}) (the truth it "
                         "splices needs past_s before each)")
    model = RideModel(setup.params, substep_s=setup.h)
    out = np.empty((len(rows), 3, 4))
    for i in range(0, len(rows), config.chunk_rows):
        chunk = rows[i:i + config.chunk_rows]
        future = rerun_modes(setup, model, state[chunk], chunk, config, preview_m)
        back = chunk[:, None] + np.arange(-past, 1)
        segments = np.concatenate([truth_modes[:, back].transpose(1, 0, 2), future], axis=-1)
        out[i:i + len(chunk)] = config.window_energy(segments)
    return out


def rerun_modes(setup: DriveSetup, model: RideModel, x0: np.ndarray, rows: np.ndarray,
                config: CeilingConfig, preview_m: float = 0.0) -> np.ndarray:
    """The body modes (R, 3, F) of samples t+1 … t+F, F = horizon + tail, re-run from the
    states ``x0`` (R, 14) at samples ``rows`` on the road known at each t: up to the
    front axle's position plus ``preview_m`` (0 for the ceiling; inf: the whole road)."""
    n_sub = setup.n_sub
    n_future = config.samples(config.horizon_s) + config.samples(config.tail_s)
    k = setup.n_lead + rows[:, None] * n_sub + np.arange(n_future * n_sub + 2)
    zr, accel = known_road(setup, k, preview_m)  # (R, steps + 2, 4)
    moment = setup.pitch_moment_nm(accel)
    moving = bool(np.any(moment))
    kernel = plant_kernel.active()
    if kernel is not None:  # the same loop in C, one call for all rows
        steps = n_future * n_sub + 1
        return kernel.passive_rows(model, x0, zr[:, :steps + 1],
                                   moment if moving else None, n_sub)
    x = np.array(x0, dtype=float)
    modes = np.empty((len(rows), 3, n_future))
    for j in range(n_future * n_sub + 1):
        x_next, w = model.substep_many(x, zr[:, j], zr[:, j + 1],
                                       moment[:, j] if moving else None)
        if j and j % n_sub == 0:  # an output sample: the state before this substep
            _record(model, modes[:, :, j // n_sub - 1], x, zr[:, j], w)
        x = x_next
    return modes


def known_road(setup: DriveSetup, k: np.ndarray, preview_m: float = 0.0
               ) -> tuple[np.ndarray, np.ndarray]:
    """The road under the wheels (..., 4) at substeps ``k`` (..., steps) as known at the
    first substep of each row (``k[..., :1]``): the true road up to the front axle's
    position then plus ``preview_m`` (``inf``: the whole road), held at its last known
    height per wheel track beyond; and the longitudinal accelerations there."""
    distance, _, accel = setup.kinematics(k)
    front = setup.road_offset_m + distance
    # No road beyond the front axle's position at t: the last road sample at or behind it
    # (interpolating towards the next one would already read the road ahead).
    road = setup.road
    known = road.x_m[0] + np.floor((front[..., :1] + preview_m - road.x_m[0]) / road.dx_m
                                   ) * road.dx_m
    left_f, right_f = road.height_m(np.minimum(front, known))
    left_r, right_r = road.height_m(np.minimum(front - setup.params.wheelbase_m, known))
    return np.stack([left_f, right_f, left_r, right_r], axis=-1), accel


def _record(model: RideModel, into: np.ndarray, x: np.ndarray, zr: np.ndarray,
            w: np.ndarray) -> None:
    """The body truth's three channels at one instant, as hil.sim.run records them."""
    qdd = model.accelerations(x, zr, model.output_inputs(w, x, zr))
    into[:, 0] = qdd[:, 0]
    into[:, 1] = x[:, N_DOF + 1]
    into[:, 2] = x[:, N_DOF + 2]
