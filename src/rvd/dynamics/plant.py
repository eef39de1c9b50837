"""The plant: target orbit plus relative dynamics, fixed-step RK4 with a zero-order-hold input.

The plant holds the *true* mass, inertia and disturbances. Its state is the
relative state of :mod:`rvd.dynamics.relative`; the target follows the Kepler
solution of :mod:`rvd.dynamics.orbit` exactly (no integration error on the target).
The RK4 kernel :func:`rk4_steps` works in place on preallocated buffers; the
in-process loop (:mod:`rvd.sim.compiled`) and :class:`Plant` (the ROS node) call the same one.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from rvd.dynamics.attitude import mrp_to_short
from rvd.dynamics.orbit import KeplerOrbit, TargetState, target_array_into, target_kinematics, target_params
from rvd.dynamics.relative import derivative_into, disturbance


class PlantParams(NamedTuple):
    """The true model of a scenario, as the RK4 kernel takes it (numba accepts this tuple)."""
    m: float                # [kg] true mass
    J: np.ndarray           # (3, 3) [kg m^2] true inertia, pb
    J_inv: np.ndarray       # (3, 3) J^-1
    orb: np.ndarray         # (4,) [mu, a, e, M0] of the target orbit
    dist_n: float           # [rad/s] disturbance frequency (D15)
    dist_amp: np.ndarray    # (6,) [N, N m] disturbance amplitudes, pb
    h: float                # [s] RK4 step


def plant_params(cfg) -> PlantParams:
    """The true model of :class:`rvd.params.scenario.ScenarioConfig` ``cfg``."""
    orbit = KeplerOrbit.from_config(cfg.orbit)
    J = np.array(cfg.spacecraft.inertia_matrix(), dtype=float)
    amp = np.concatenate([cfg.disturbance.force_amplitude_N, cfg.disturbance.torque_amplitude_Nm]).astype(
        float
    )
    return PlantParams(
        float(cfg.spacecraft.mass_kg),
        J,
        np.linalg.inv(J),
        np.array([orbit.mu, orbit.a, orbit.e, orbit.M0]),
        orbit.mean_motion * cfg.disturbance.frequency_scale,
        amp,
        float(cfg.timing.plant_step_s),
    )


def rk4_work() -> np.ndarray:
    """The work buffer of :func:`rk4_steps`: k1..k4, the stage state, the disturbance."""
    return np.empty((6, 12))


@njit(cache=True)
def _stage(x, u, p, kin, work, k_out):
    """k_out = x_dot(x) with kin = (nu_dot, nu_ddot, r_t, disturbance factor) at the stage's time."""
    dist = work[5]
    for i in range(6):
        dist[i] = kin[3] * p.dist_amp[i]
    derivative_into(x, u, dist, p.m, p.J, p.J_inv, kin[2], kin[0], kin[1], p.orb[0], k_out)


@njit(cache=True)
def _kin_into(t, p, kin):
    """Target kinematics and the disturbance factor 1 + sin nt + cos nt (D15) at t, into kin (4,)."""
    _, nu_dot, nu_ddot, r_t = target_kinematics(t, p.orb[0], p.orb[1], p.orb[2], p.orb[3])
    kin[0], kin[1], kin[2] = nu_dot, nu_ddot, r_t
    kin[3] = 1.0 + np.sin(p.dist_n * t) + np.cos(p.dist_n * t)


@njit(cache=True)
def rk4_steps(x, t0, u, n_steps, p, work, kin):
    """Integrate n_steps RK4 steps of size p.h [s] from t0 with u held constant, x (12,) in place.

    After each step sigma is switched to its shadow set when |sigma| > 1 (D16). The target
    kinematics are evaluated once per distinct time (t, t + h/2, t + h; the end of a step is the
    start of the next). ``work`` from :func:`rk4_work`, ``kin`` (3, 4) scratch.
    """
    h = p.h
    k1, k2, k3, k4, xs = work[0], work[1], work[2], work[3], work[4]
    t = t0
    _kin_into(t, p, kin[0])
    for _ in range(n_steps):
        _kin_into(t + 0.5 * h, p, kin[1])
        _kin_into(t + h, p, kin[2])
        _stage(x, u, p, kin[0], work, k1)
        for i in range(12):
            xs[i] = x[i] + 0.5 * h * k1[i]
        _stage(xs, u, p, kin[1], work, k2)
        for i in range(12):
            xs[i] = x[i] + 0.5 * h * k2[i]
        _stage(xs, u, p, kin[1], work, k3)
        for i in range(12):
            xs[i] = x[i] + h * k3[i]
        _stage(xs, u, p, kin[2], work, k4)
        for i in range(12):
            x[i] = x[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        ss = x[3] * x[3] + x[4] * x[4] + x[5] * x[5]
        if ss > 1.0:  # shadow set -sigma/|sigma|^2 (D16)
            for i in range(3, 6):
                x[i] = -x[i] / ss
        t = t + h
        kin[0, :] = kin[2, :]


@njit(cache=True)
def rk4_propagate(x, t0, u, h, n_steps, m, J, J_inv, orb, dist_n, dist_amp):
    """n_steps RK4 steps of size h [s] (may be negative) from t0 with u held: the new state (a copy)."""
    y = x.copy()
    rk4_steps(
        y,
        t0,
        u,
        n_steps,
        PlantParams(m, J, J_inv, orb, dist_n, dist_amp, h),
        np.empty((6, 12)),
        np.empty((3, 4)),
    )
    return y


class Plant:
    """True relative dynamics of the scenario, stepped one control period at a time."""

    def __init__(self, cfg):
        """``cfg`` is a :class:`rvd.params.scenario.ScenarioConfig`."""
        self.cfg = cfg
        self.orbit = KeplerOrbit.from_config(cfg.orbit)
        self.params = plant_params(cfg)
        self._orb, self._m, self._J, self._J_inv = (
            self.params.orb,
            self.params.m,
            self.params.J,
            self.params.J_inv,
        )
        self._dist_amp, self._dist_n = self.params.dist_amp, self.params.dist_n
        self._target = target_params(self.orbit)
        self.h = self.params.h
        self._work, self._kin, self._tgt = rk4_work(), np.empty((3, 4)), np.empty(6)
        self.reset()

    def reset(self) -> None:
        """Back to the initial state of the scenario at t = 0."""
        self.x = initial_state(self.cfg)
        self.k = 0
        self.t = 0.0

    def substeps(self, dt: float) -> int:
        n = int(round(dt / self.h))
        if n < 1 or abs(n * self.h - dt) > 1e-9 * max(dt, 1.0):
            raise ValueError(f"period {dt} s is not a whole number of plant steps of {self.h} s")
        return n

    def step(self, u, dt: float) -> np.ndarray:
        """Advance by dt [s] (a whole number of plant steps) holding u (6,) constant; the new state."""
        n = self.substeps(dt)
        x = np.array(self.x, dtype=float)  # a new array: callers may keep the old one
        rk4_steps(x, self.t, np.asarray(u, dtype=float), n, self.params, self._work, self._kin)
        self.x = x
        self.k += n
        self.t = self.k * self.h
        return self.x

    def target_eci(self):
        """Target position [m] and velocity [m/s] in ``eci`` at the current time."""
        return self.orbit.eci_state(self.t)

    def target_state(self) -> TargetState:
        """The target as the controller sees it, derived from the ECI state (as on the wire)."""
        target_array_into(self.t, self._target, self._tgt)
        return TargetState.from_array(self._tgt)

    def disturbance(self, t: float) -> np.ndarray:
        """The true [f_d; tau_d] at time t [s]."""
        return disturbance(float(t), self._dist_n, self._dist_amp)


def initial_state(cfg) -> np.ndarray:
    """x(0) (12,) of the scenario, sigma in its short set (D16)."""
    ic = cfg.initial_state
    x = np.concatenate([ic.r_m, ic.sigma, ic.v_mps, ic.omega_radps]).astype(float)
    x[3:6] = mrp_to_short(x[3:6])
    return x
