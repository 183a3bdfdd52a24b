"""Full-vehicle ride model: 7 degrees of freedom, integrated exactly between samples.

Degrees of freedom ``q = [z, pitch, roll, zu_FL, zu_FR, zu_RL, zu_RR]``: sprung-body heave
(up), pitch (nose down positive, ISO 8855) and roll (left side up positive) about the
sprung centre of mass, and the four unsprung masses (up). All are measured from the static
equilibrium of the loading case, so gravity and the static preloads cancel.

The model is linear (springs, passive dampers, anti-roll bars, tyre stiffness and damping)
plus three nonlinear forces: tyre lift-off (a tyre pulls no load), bump stops and rebound
stops. The linear part is discretised exactly with the matrix exponential, the road taken
as piecewise linear between substeps (first-order hold, so tyre damping sees the road's
slope). The external damper forces and the pitch moment are held over one substep
(zero-order hold); the nonlinear contact forces are averaged over the step's start and its
predicted end (Heun). With no contact loss and no stop contact the result is exact up to
round-off; see ``docs/simulator.md`` for the measured accuracy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.sim.expm import expm
from hil.sim.params import VehicleParams

N_DOF = 7
N_STATE = 2 * N_DOF
#: Zero-order-hold inputs: road slope dzr/dt (4), external damper force (4), pitch moment
#: (1), nonlinear suspension force (4), nonlinear tyre force (4).
_W_ZR_DOT = slice(0, 4)
_W_EXT = slice(4, 8)
_W_PITCH = 8
_W_NL_SUSP = slice(9, 13)
_W_NL_TYRE = slice(13, 17)
_N_W = 17


@dataclass(frozen=True)
class RideMatrices:
    """Second-order form ``M q'' + C q' + K q = Kr zr + Cr zr' + B w``."""

    mass: np.ndarray  # (7, 7)
    damping: np.ndarray  # (7, 7)
    stiffness: np.ndarray  # (7, 7)
    #: Suspension deflection (extension positive) d = D q, per corner.
    deflection: np.ndarray  # (4, 7)
    road_stiffness: np.ndarray  # (7, 4)
    road_damping: np.ndarray  # (7, 4)
    #: Generalised force of a per-corner extension force (body up, wheel down).
    corner_force: np.ndarray  # (7, 4)
    wheel_force: np.ndarray  # (7, 4)

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``x' = A x + Br zr + Bw w`` with ``x = [q, q']`` and the ZOH inputs ``w``."""
        m_inv = np.linalg.inv(self.mass)
        a = np.zeros((N_STATE, N_STATE))
        a[:N_DOF, N_DOF:] = np.eye(N_DOF)
        a[N_DOF:, :N_DOF] = -m_inv @ self.stiffness
        a[N_DOF:, N_DOF:] = -m_inv @ self.damping
        br = np.zeros((N_STATE, 4))
        br[N_DOF:] = m_inv @ self.road_stiffness
        forces = np.zeros((N_DOF, _N_W))
        forces[:, _W_ZR_DOT] = self.road_damping
        forces[:, _W_EXT] = self.corner_force
        forces[1, _W_PITCH] = 1.0
        forces[:, _W_NL_SUSP] = self.corner_force
        forces[:, _W_NL_TYRE] = self.wheel_force
        bw = np.zeros((N_STATE, _N_W))
        bw[N_DOF:] = m_inv @ forces
        return a, br, bw


def ride_matrices(p: VehicleParams) -> RideMatrices:
    x, y = np.array(p.corner_x_m), np.array(p.corner_y_m)
    # Body displacement at each corner: z - x·pitch + y·roll (small angles).
    body_at_corner = np.column_stack([np.ones(4), -x, y])
    deflection = np.hstack([body_at_corner, -np.eye(4)])

    k_corner = np.diag(p.spring_n_per_m)
    for k_arb, (left, right), track in (
        (p.anti_roll_front_nm_per_rad, (0, 1), p.track_front_m),
        (p.anti_roll_rear_nm_per_rad, (2, 3), p.track_rear_m),
    ):
        # A bar resists the difference of left and right deflection: roll of body vs axle.
        k = k_arb / track**2
        k_corner[left, left] += k
        k_corner[right, right] += k
        k_corner[left, right] -= k
        k_corner[right, left] -= k
    c_corner = np.diag(p.damper_ns_per_m)
    kt, ct = np.diag(p.tyre_stiffness_n_per_m), np.diag(p.tyre_damping_ns_per_m)
    wheel = np.zeros((N_DOF, 4))
    wheel[3:, :] = np.eye(4)

    mass = np.diag([p.sprung_mass_kg, p.pitch_inertia_kgm2, p.roll_inertia_kgm2,
                    *p.unsprung_mass_kg])
    return RideMatrices(
        mass=mass,
        damping=deflection.T @ c_corner @ deflection + wheel @ ct @ wheel.T,
        stiffness=deflection.T @ k_corner @ deflection + wheel @ kt @ wheel.T,
        deflection=deflection,
        road_stiffness=wheel @ kt,
        road_damping=wheel @ ct,
        corner_force=deflection.T,
        wheel_force=wheel,
    )


def natural_frequencies_hz(p: VehicleParams) -> np.ndarray:
    """Undamped natural frequencies of the linear model, ascending (7 values)."""
    m = ride_matrices(p)
    eig = np.linalg.eigvals(np.linalg.solve(m.mass, m.stiffness))
    return np.sort(np.sqrt(eig.real)) / (2 * np.pi)


class RideModel:
    """The integrator. ``substep`` advances ``substep_s``; the state is public for loggers.

    The closed loop calls :meth:`substep` with the road under each wheel at the start and
    end of the step and the damper forces its ECU commands; offline runs use
    :func:`hil.sim.run.simulate`, which drives the same method.
    """

    def __init__(self, params: VehicleParams, substep_s: float = 0.0005) -> None:
        if substep_s <= 0:
            raise ValueError("substep_s must be positive")
        self.params = params
        self.substep_s = substep_s
        self.matrices = ride_matrices(params)
        a, br, bw = self.matrices.state_space()
        self._a, self._br, self._bw = a, br, bw
        self._phi, self._gamma_r0, self._gamma_r1, self._gamma_w = _discretise(a, br, bw, substep_s)
        self._m_inv = np.linalg.inv(self.matrices.mass)
        self._d = self.matrices.deflection
        self._kt = np.array(params.tyre_stiffness_n_per_m)
        self._ct = np.array(params.tyre_damping_ns_per_m)
        self._tyre_static_n = np.array(params.static_tyre_load_n())
        self._bump_m = np.array(params.bump_stop_clearance_m)
        self._rebound_m = np.array(params.rebound_clearance_m)
        self._k_stop = params.bump_stop_n_per_m
        # The road enters through its values at both ends of the step and its slope.
        slope = self._gamma_w[:, _W_ZR_DOT] / substep_s
        self._road0 = self._gamma_r0 - self._gamma_r1 - slope
        self._road1 = self._gamma_r1 + slope
        self._gamma_ext = self._gamma_w[:, _W_EXT]
        self._gamma_pitch = self._gamma_w[:, _W_PITCH]
        self._gamma_nl = self._gamma_w[:, _W_NL_SUSP.start:]
        self.x = np.zeros(N_STATE)

    # -- the nonlinear forces -----------------------------------------------------------
    def _contact(self, x: np.ndarray, zr_m: np.ndarray, zr_dot_mps: np.ndarray) -> np.ndarray:
        """The 8 contact forces (4 stop forces, 4 lift-off corrections) for one state."""
        d = self._d @ x[:N_DOF]
        out = np.empty(8)
        # Bump stop when compressed past its clearance, rebound stop when extended past it.
        out[:4] = self._k_stop * (
            np.maximum(-d - self._bump_m, 0.0) - np.maximum(d - self._rebound_m, 0.0)
        )
        tyre = (self._tyre_static_n + self._kt * (zr_m - x[3:N_DOF])
                + self._ct * (zr_dot_mps - x[N_DOF + 3:]))
        # A tyre cannot pull: cancel the linear tyre force wherever the total would be < 0.
        np.maximum(-tyre, 0.0, out=out[4:])
        return out

    def contact_forces(
        self, x: np.ndarray, zr_m: np.ndarray, zr_dot_mps: np.ndarray
    ) -> np.ndarray:
        """:meth:`_contact` for many states at once: (..., 14), (..., 4), (..., 4) -> (..., 8)."""
        d = x[..., :N_DOF] @ self._d.T
        stop = self._k_stop * (
            np.maximum(-d - self._bump_m, 0.0) - np.maximum(d - self._rebound_m, 0.0)
        )
        tyre = (self._tyre_static_n + self._kt * (zr_m - x[..., 3:N_DOF])
                + self._ct * (zr_dot_mps - x[..., N_DOF + 3:]))
        return np.concatenate([stop, np.maximum(-tyre, 0.0)], axis=-1)

    def output_inputs(
        self, w: np.ndarray, x: np.ndarray, zr_m: np.ndarray
    ) -> np.ndarray:
        """The input vectors of substeps ``w`` with the contact forces re-evaluated at the
        states ``x`` themselves, for outputs (accelerations, loads) at those instants; the
        integration used the step's trapezoidal average instead."""
        out = np.array(w, copy=True)
        out[..., _W_NL_SUSP.start:] = self.contact_forces(x, zr_m, w[..., _W_ZR_DOT])
        return out

    def substep(
        self,
        zr0_m: np.ndarray,
        zr1_m: np.ndarray,
        external_force_n: np.ndarray | None = None,
        pitch_moment_nm: float = 0.0,
    ) -> np.ndarray:
        """Advance one substep; return the ZOH input vector used (for output reconstruction).

        The contact forces (stops, lift-off) are averaged over the step's start and its
        predicted end (Heun): holding them at the start value gains or loses energy at
        every contact change.
        """
        zr_dot = (zr1_m - zr0_m) / self.substep_s
        linear = self._phi @ self.x + self._road0 @ zr0_m + self._road1 @ zr1_m
        if pitch_moment_nm:
            linear += self._gamma_pitch * pitch_moment_nm
        if external_force_n is not None:
            linear += self._gamma_ext @ external_force_n
        nl = self._contact(self.x, zr0_m, zr_dot)
        started = nl.any()
        predicted = linear + self._gamma_nl @ nl if started else linear
        nl_end = self._contact(predicted, zr1_m, zr_dot)
        if started or nl_end.any():
            nl = 0.5 * (nl + nl_end)
            self.x = linear + self._gamma_nl @ nl
        else:
            self.x = linear
        w = np.zeros(_N_W)
        w[_W_ZR_DOT] = zr_dot
        if external_force_n is not None:
            w[_W_EXT] = external_force_n
        w[_W_PITCH] = pitch_moment_nm
        w[_W_NL_SUSP.start:] = nl
        return w

    def run(self, zr_m: np.ndarray, pitch_moment_nm: np.ndarray | None = None,
            external_force_n: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`substep` over a road ``zr_m`` (n + 1, 4), with pitch moments (n,) and
        external forces (4,) or (n, 4): the state before each substep (n, 14) and its input
        vector (n, 17); :attr:`x` advanced.

        On the compiled plant kernel where it loads (:mod:`hil.sim.kernel`, one call for the
        whole block), else this loop of :meth:`substep`.
        """
        from hil.sim import kernel as plant_kernel

        compiled = plant_kernel.active()
        if compiled is not None:
            return compiled.run(self, zr_m, pitch_moment_nm, external_force_n)
        n = len(zr_m) - 1
        ext = None if external_force_n is None else np.asarray(external_force_n, dtype=float)
        states, inputs = np.empty((n, N_STATE)), np.empty((n, _N_W))
        for j in range(n):
            states[j] = self.x
            inputs[j] = self.substep(
                zr_m[j], zr_m[j + 1], None if ext is None else (ext if ext.ndim == 1 else ext[j]),
                0.0 if pitch_moment_nm is None else pitch_moment_nm[j])
        return states, inputs

    def substep_many(self, x: np.ndarray, zr0_m: np.ndarray, zr1_m: np.ndarray,
                     pitch_moment_nm: np.ndarray | None = None,
                     external_force_n: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`substep` for many independent states at once, (R, 14) with roads (R, 4)
        (or one (4,) for all), pitch moments (R,) and external per-corner forces (R, 4):
        the new states and the input vectors (R, 17).

        The same step (exact linear part, Heun-averaged contact forces); it leaves
        :attr:`x` alone. Offline predictors that re-run the plant from many start states
        (hil.model.ceiling, passive) and the clairvoyant controller's candidate plans
        (hil.harness.loop.mpc, with the MR dampers' forces) use it instead of R Python loops.
        """
        zr_dot = (zr1_m - zr0_m) / self.substep_s
        linear = x @ self._phi.T + zr0_m @ self._road0.T + zr1_m @ self._road1.T
        if pitch_moment_nm is not None:
            linear += pitch_moment_nm[:, None] * self._gamma_pitch
        if external_force_n is not None:
            linear += external_force_n @ self._gamma_ext.T
        nl = self.contact_forces(x, zr0_m, zr_dot)
        started = nl.any(axis=1)
        predicted = linear + np.where(started[:, None], nl @ self._gamma_nl.T, 0.0)
        nl_end = self.contact_forces(predicted, zr1_m, zr_dot)
        averaged = np.where((started | nl_end.any(axis=1))[:, None], 0.5 * (nl + nl_end), nl)
        new_x = linear + averaged @ self._gamma_nl.T
        w = np.zeros((len(x), _N_W))
        w[:, _W_ZR_DOT] = zr_dot
        if external_force_n is not None:
            w[:, _W_EXT] = external_force_n
        if pitch_moment_nm is not None:
            w[:, _W_PITCH] = pitch_moment_nm
        w[:, _W_NL_SUSP.start:] = averaged
        return new_x, w

    def accelerations(self, x: np.ndarray, zr_m: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Generalised accelerations q'' for states (..., 14), road (..., 4), inputs (..., 17)."""
        xd = x @ self._a.T + zr_m @ self._br.T + w @ self._bw.T
        return xd[..., N_DOF:]

    def suspension_deflection_m(self, x: np.ndarray) -> np.ndarray:
        """Per-corner deflection from static, extension positive, for states (..., 14)."""
        return x[..., :N_DOF] @ self._d.T

    def suspension_velocity_mps(self, x: np.ndarray) -> np.ndarray:
        return x[..., N_DOF:] @ self._d.T

    def tyre_load_n(self, x: np.ndarray, zr_m: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Total vertical tyre load (static plus dynamic, never negative)."""
        zu, zu_dot = x[..., 3:N_DOF], x[..., N_DOF + 3:]
        zr_dot = w[..., _W_ZR_DOT]
        load = self._tyre_static_n + self._kt * (zr_m - zu) + self._ct * (zr_dot - zu_dot)
        return np.maximum(load, 0.0)

    def passive_damper_force_n(self, x: np.ndarray) -> np.ndarray:
        """Force of the passive dampers per corner, extension positive on the body."""
        return -self.suspension_velocity_mps(x) * np.array(self.params.damper_ns_per_m)

    def energy_j(self, x: np.ndarray, zr_m: np.ndarray | None = None) -> np.ndarray:
        """Kinetic plus potential energy about the equilibrium, for states (..., 14).

        Includes the nonlinear parts: a lifted tyre stores no more energy once its preload
        is gone (the potential grows only linearly, with the wheel's weight), and a stop
        stores ½·k·penetration².
        """
        q, qd = x[..., :N_DOF], x[..., N_DOF:]
        m, k = self.matrices.mass, self.matrices.stiffness
        zr = np.zeros(4) if zr_m is None else zr_m
        zu = q[..., 3:]
        # q'Kq counts each tyre as ½·kt·zu²; with a road it stores ½·kt·(zu − zr)².
        energy = (
            0.5 * np.einsum("...i,ij,...j->...", qd, m, qd)
            + 0.5 * np.einsum("...i,ij,...j->...", q, k, q)
            + 0.5 * np.sum(self._kt * ((zu - zr) ** 2 - zu**2), axis=-1)
        )
        lift_m = np.maximum(zu - zr - self._tyre_static_n / self._kt, 0.0)
        energy = energy - 0.5 * np.sum(self._kt * lift_m**2, axis=-1)
        d = q @ self._d.T
        pen = np.maximum(-d - self._bump_m, 0.0) + np.maximum(d - self._rebound_m, 0.0)
        return energy + 0.5 * self._k_stop * np.sum(pen**2, axis=-1)


def _discretise(
    a: np.ndarray, br: np.ndarray, bw: np.ndarray, h: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact discretisation: ZOH for ``w``, first-order hold for the road ``zr``."""
    n, nr, nw = a.shape[0], br.shape[1], bw.shape[1]
    size = n + 2 * nr + nw
    block = np.zeros((size, size))
    block[:n, :n] = a
    block[:n, n : n + nr] = br
    # The road ramps from zr0 to zr1 over the step: d(zr)/dt = (zr1 - zr0) / h.
    block[n : n + nr, n + nr : n + 2 * nr] = np.eye(nr) / h
    block[:n, n + 2 * nr :] = bw
    e = expm(block * h)
    phi = e[:n, :n]
    gamma_r0 = e[:n, n : n + nr]
    gamma_r1 = e[:n, n + nr : n + 2 * nr]
    gamma_w = e[:n, n + 2 * nr :]
    return phi, gamma_r0, gamma_r1, gamma_w
