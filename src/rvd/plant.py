"""The plant: target orbit plus relative dynamics, fixed-step RK4 with a zero-order-hold input.

The plant holds the *true* mass, inertia and disturbances. Its state is the
relative state of :mod:`rvd.relative_dynamics`; the target follows the Kepler
solution of :mod:`rvd.orbit` exactly (no integration error on the target).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .attitude import mrp_to_short
from .orbit import KeplerOrbit, TargetState, target_kinematics
from .relative_dynamics import disturbance, relative_derivative


@njit(cache=True)
def _deriv(x, t, u, m, J, J_inv, orb, dist_n, dist_amp):
    _, nu_dot, nu_ddot, r_t = target_kinematics(t, orb[0], orb[1], orb[2], orb[3])
    return relative_derivative(x, u, disturbance(t, dist_n, dist_amp), m, J, J_inv, r_t, nu_dot, nu_ddot, orb[0])


@njit(cache=True)
def rk4_propagate(x, t0, u, h, n_steps, m, J, J_inv, orb, dist_n, dist_amp):
    """Integrate n_steps RK4 steps of size h [s] from t0 with u held constant.

    ``orb`` = [mu, a, e, M0]. After each step sigma is switched to its shadow
    set when |sigma| > 1 (NOTES item 16). Returns the new state.
    """
    x = x.copy()
    t = t0
    for _ in range(n_steps):
        k1 = _deriv(x, t, u, m, J, J_inv, orb, dist_n, dist_amp)
        k2 = _deriv(x + 0.5 * h * k1, t + 0.5 * h, u, m, J, J_inv, orb, dist_n, dist_amp)
        k3 = _deriv(x + 0.5 * h * k2, t + 0.5 * h, u, m, J, J_inv, orb, dist_n, dist_amp)
        k4 = _deriv(x + h * k3, t + h, u, m, J, J_inv, orb, dist_n, dist_amp)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        x[3:6] = mrp_to_short(x[3:6])
        t = t + h
    return x


class Plant:
    """True relative dynamics of the scenario, stepped one control period at a time."""

    def __init__(self, cfg):
        """``cfg`` is a :class:`rvd.config.ScenarioConfig`."""
        self.cfg = cfg
        self.orbit = KeplerOrbit.from_config(cfg.orbit)
        self._orb = np.array([self.orbit.mu, self.orbit.a, self.orbit.e, self.orbit.M0])
        self._m = float(cfg.spacecraft.mass_kg)
        self._J = np.array(cfg.spacecraft.inertia_matrix(), dtype=float)
        self._J_inv = np.linalg.inv(self._J)
        self._dist_amp = np.concatenate([cfg.disturbance.force_amplitude_N, cfg.disturbance.torque_amplitude_Nm]).astype(float)
        self._dist_n = self.orbit.mean_motion * cfg.disturbance.frequency_scale
        self.h = float(cfg.timing.plant_step_s)
        self.reset()

    def reset(self) -> None:
        """Back to the initial state of the scenario at t = 0."""
        ic = self.cfg.initial_state
        self.x = np.concatenate([ic.r_m, ic.sigma, ic.v_mps, ic.omega_radps]).astype(float)
        self.x[3:6] = mrp_to_short(self.x[3:6])
        self.k = 0
        self.t = 0.0

    def substeps(self, dt: float) -> int:
        n = int(round(dt / self.h))
        if n < 1 or abs(n * self.h - dt) > 1e-9 * max(dt, 1.0):
            raise ValueError(f"period {dt} s is not a whole number of plant steps of {self.h} s")
        return n

    def step(self, u, dt: float) -> np.ndarray:
        """Advance by dt [s] (a whole number of plant steps) holding u (6,) constant."""
        n = self.substeps(dt)
        self.x = rk4_propagate(self.x, self.t, np.asarray(u, dtype=float), self.h, n, self._m, self._J, self._J_inv,
                               self._orb, self._dist_n, self._dist_amp)
        self.k += n
        self.t = self.k * self.h
        return self.x

    def target_eci(self):
        """Target position [m] and velocity [m/s] in ``eci`` at the current time."""
        return self.orbit.eci_state(self.t)

    def target_state(self) -> TargetState:
        """The target as the controller sees it, derived from the ECI state (as on the wire)."""
        r, v = self.target_eci()
        return TargetState.from_eci(r, v, self.orbit.mu)

    def disturbance(self, t: float) -> np.ndarray:
        """The true [f_d; tau_d] at time t [s]."""
        return disturbance(float(t), self._dist_n, self._dist_amp)
