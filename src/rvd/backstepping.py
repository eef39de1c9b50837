"""Robust adaptive backstepping RBFNN controller (10)-(23) and its baselines.

Every controller has the interface of :class:`Controller`::

    ctrl.reset()
    u = ctrl.compute(t, x, target)   # u = [f, tau] (6,), N and N m, pursuer_body

with ``x`` the measured relative state of :mod:`rvd.relative_dynamics` and
``target`` a :class:`rvd.orbit.TargetState`. The same object runs in the
in-process loop (:mod:`rvd.simulation`) and inside the ROS node.

Variants: ``full`` (switching h of :mod:`rvd.switching`), ``robust`` (h = 1),
``nn`` (h = 0), ``nominal`` (backstepping without network and robust term).
K1, K2 are diagonal (the paper's are).

Adaptation (23) is integrated over each control period exactly for the inputs
held at their sampled values (zero-order hold, like the wrench): per node i,
W_i(t+T) = e^{-g_i theta T} W_i + (1 - e^{-g_i theta T}) / theta * B_i with
B = (1 - h) Phi z2^T. ``compute`` first advances (Ŵ, Θ̂) from the previous
call to ``t`` with the previous inputs, then evaluates u(t); so irregular call
times (real-time mode, dropped messages) are integrated correctly.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np
from numba import njit

from .attitude import mrp_G, mrp_G_dot
from .config import VARIANTS, ScenarioConfig
from .orbit import TargetState
from .rbfnn import RBFNetwork, rbf_phi
from .relative_dynamics import model_terms
from .switching import h_region, h_tilde

VARIANT_CODE = {name: i for i, name in enumerate(VARIANTS)}  # full 0, robust 1, nn 2, nominal 3
DIAG_FIELDS = (["h", "W_norm", "phi_max"] + [f"nn_out_{i}" for i in range(6)]
               + [f"robust_{i}" for i in range(6)] + [f"Theta_hat_{i}" for i in range(12)])


@njit(cache=True)
def backstepping_terms(x, tgt, m, J, K1):
    """z1, z2 (10)-(11), C^T, D, N1 (15) for model mass m and inertia J. tgt = [r_t, nu, nu_dot, nu_ddot, mu]."""
    A, C, M, D, N, _ = model_terms(x, m, J, tgt[0], tgt[2], tgt[3], tgt[4])
    CT = np.ascontiguousarray(C.T)
    z1 = x[0:6]                                    # (10)
    CTz1 = CT @ z1
    alpha = -K1 * CTz1                             # alpha = -K1 C^T z1
    z2 = x[6:12] - alpha                           # (11)
    Cdot = np.zeros((6, 6))                        # NOTES item 9
    Cdot[3:6, 3:6] = mrp_G_dot(x[3:6], mrp_G(x[3:6]) @ x[9:12])
    inner = np.ascontiguousarray(Cdot.T) @ z1 + CT @ (A @ z1 + C @ z2 - C @ (K1 * CTz1))  # Lambda = A (NOTES 8)
    N1 = M @ (K1 * inner) + N                      # (15)
    return z1, z2, CT, D, N1


@njit(cache=True)
def alpha_dot(x, tgt, K1):
    """Analytic d(alpha)/dt along the flow (8): -K1 (C_dot^T z1 + C^T (A z1 + C x2))."""
    A, C, M, D, N, _ = model_terms(x, 1.0, np.eye(3), tgt[0], tgt[2], tgt[3], tgt[4])
    z1 = x[0:6]
    Cdot = np.zeros((6, 6))
    Cdot[3:6, 3:6] = mrp_G_dot(x[3:6], mrp_G(x[3:6]) @ x[9:12])
    return -K1 * (np.ascontiguousarray(Cdot.T) @ z1 + np.ascontiguousarray(C.T) @ (A @ z1 + C @ x[6:12]))


@njit(cache=True)
def controller_step(x, tgt, dt, m_hat, J_hat, K1, K2, variant, sw_mode, sw_bounds, sw_order, lit_ab,
                    centres, inv_eta2, iota, chi_eps, varpi, g1, g2, vartheta,
                    W_hat, Theta_hat, held, diag):
    """One controller evaluation; updates W_hat, Theta_hat, held and diag in place, returns u (6,).

    ``held`` = [has_prev, h_prev, z2_prev(6), phi_prev(l)]: the inputs of the
    previous call, over which (23) is integrated for dt [s] first.
    """
    l = centres.shape[0]
    # --- (23) over the last period, inputs held ------------------------------
    if held[0] > 0.0 and dt > 0.0 and variant != 3:
        h_p = held[1]
        z2_p = held[2:8]
        phi_p = held[8:8 + l]
        for i in range(l):
            k = g1[i] * vartheta * dt
            dec = np.exp(-k)
            gain = (1.0 - dec) / vartheta if vartheta > 0.0 else g1[i] * dt
            c = (1.0 - h_p) * phi_p[i] * gain
            for j in range(6):
                W_hat[i, j] = dec * W_hat[i, j] + c * z2_p[j]
        for j in range(12):
            dec = np.exp(-g2[j] * vartheta * dt)
            gain = (1.0 - dec) / vartheta if vartheta > 0.0 else g2[j] * dt
            th = np.tanh(z2_p[j % 6] / varpi) * z2_p[j % 6]
            psi = (1.0 - h_p) * th if j < 6 else h_p * th             # Psi of (22)
            Theta_hat[j] = dec * Theta_hat[j] + gain * psi

    # --- (20) -----------------------------------------------------------------
    z1, z2, CT, D, N1 = backstepping_terms(x, tgt, m_hat, J_hat, K1)
    u = -CT @ z1 - K2 * z2 - D @ x[6:12] - N1
    diag[:] = 0.0
    if variant == 3:                                   # nominal
        return u
    if variant == 1:
        h = 1.0
    elif variant == 2:
        h = 0.0
    else:
        chi_n = np.sqrt(x @ x + tgt[1] * tgt[1])
        if sw_mode == 0:                               # region form (NOTES item 3)
            h = h_region(np.sqrt(x[0:3] @ x[0:3]), np.sqrt(x[6:9] @ x[6:9]), np.sqrt(x[3:6] @ x[3:6]),
                         np.sqrt(x[9:12] @ x[9:12]), abs(tgt[1]), sw_bounds, sw_order)
        else:                                          # literal h(y), |y| = iota
            h = h_tilde(iota if chi_n > chi_eps else 0.0, lit_ab[0], lit_ab[1], sw_order)
    th = np.tanh(z2 / varpi)                           # Tanh(z2 / varpi), NOTES item 7
    nn_out = np.zeros(6)
    phi = np.zeros(l)
    if h < 1.0:                                        # the network is only evaluated where it acts
        chi = np.empty(13)                             # chi = [x1, x2, nu]
        chi[0:12] = x
        chi[12] = tgt[1]
        chi_n = np.sqrt(chi @ chi)
        y = iota * chi / max(chi_n, chi_eps)           # NOTES item 21
        phi = rbf_phi(y, centres, inv_eta2)
        nn_out = W_hat.T @ phi
    alpha_an = -nn_out - th * Theta_hat[0:6]
    alpha_r = -th * Theta_hat[6:12]
    u = u + (1.0 - h) * alpha_an + h * alpha_r
    held[0] = 1.0
    held[1] = h
    held[2:8] = z2
    held[8:8 + l] = phi
    diag[0] = h
    diag[1] = np.sqrt(np.sum(W_hat * W_hat))
    diag[2] = phi.max() if l > 0 else 0.0
    diag[3:9] = nn_out
    diag[9:15] = (1.0 - h) * alpha_an + h * alpha_r
    diag[15:27] = Theta_hat
    return u


class Controller(Protocol):
    """What the loop and the ROS node need of a controller."""

    def reset(self) -> None: ...

    def compute(self, t: float, x: np.ndarray, target: TargetState) -> np.ndarray: ...


class BacksteppingController:
    """The paper's controller (variant ``full``) and its baselines, with their adaptive state."""

    def __init__(self, cfg: ScenarioConfig, variant: str | None = None):
        self.cfg = cfg
        self.variant = variant or cfg.controller.variant
        if self.variant not in VARIANT_CODE:
            raise ValueError(f"unknown controller variant {self.variant!r}")
        self._code = VARIANT_CODE[self.variant]
        self.K1, self.K2 = cfg.controller.gain_diagonals()
        self.m_hat = float(cfg.estimate.mass_kg)
        self.J_hat = cfg.estimate.inertia_matrix()
        self.network = RBFNetwork.from_config(cfg.network)
        nc, sc = cfg.network, cfg.switching
        self._g1 = nc.gamma1_per_node()
        self._g2 = nc.gamma2_diag()
        self._sw_mode = 0 if sc.mode == "region" else 1
        self._sw_bounds = sc.bounds()
        self._lit_ab = np.asarray(sc.literal_ab, float)
        self.reset()

    def reset(self) -> None:
        """Ŵ(0) = 0, Θ̂(0) = 0 (NOTES item 6); forget the held adaptation inputs."""
        l = self.network.nodes
        self.W_hat = np.zeros((l, 6))
        self.Theta_hat = np.zeros(12)
        self._held = np.zeros(8 + l)
        self._t_last = None
        self.diag = np.zeros(len(DIAG_FIELDS))

    def compute(self, t: float, x, target: TargetState) -> np.ndarray:
        """Wrench [f (N), tau (N m)] in pursuer_body for state x at time t [s]."""
        dt = 0.0 if self._t_last is None else max(0.0, float(t) - self._t_last)
        self._t_last = float(t)
        nc = self.cfg.network
        return controller_step(np.asarray(x, dtype=float), target.as_array(), dt, self.m_hat, self.J_hat,
                               self.K1, self.K2, self._code, self._sw_mode, self._sw_bounds,
                               self.cfg.switching.order, self._lit_ab, self.network.centres,
                               self.network.inv_eta2, nc.iota, nc.chi_epsilon, nc.varpi, self._g1, self._g2,
                               nc.vartheta, self.W_hat, self.Theta_hat, self._held, self.diag)

    def diagnostics(self) -> dict:
        """Named values of the last step (h, |Ŵ|, network output, robust term, Θ̂)."""
        return dict(zip(DIAG_FIELDS, self.diag.tolist()))


def d_star(x, target: TargetState, cfg: ScenarioConfig, d_true) -> np.ndarray:
    """The lumped uncertainty d* = d - D~ x2 - N~1 of (16), from the true and estimated models."""
    K1, _ = cfg.controller.gain_diagonals()
    tg = target.as_array()
    _, _, _, D, N1 = backstepping_terms(x, tg, cfg.spacecraft.mass_kg, cfg.spacecraft.inertia_matrix(), K1)
    _, _, _, Dh, N1h = backstepping_terms(x, tg, cfg.estimate.mass_kg, cfg.estimate.inertia_matrix(), K1)
    return d_true - (Dh - D) @ x[6:12] - (N1h - N1)


def make_controller(cfg: ScenarioConfig, variant: str | None = None) -> BacksteppingController:
    """The controller the configuration names (variant override optional)."""
    return BacksteppingController(cfg, variant)
