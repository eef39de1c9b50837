"""Robust adaptive backstepping RBFNN controller (10)-(23) and its baselines.

Every controller has the interface of :class:`Controller`::

    ctrl.reset()
    u = ctrl.compute(t, x, target)   # u = [f, tau] (6,), N and N m, pursuer_body

with ``x`` the measured relative state of :mod:`rvd.dynamics.relative` and
``target`` a :class:`rvd.dynamics.orbit.TargetState`. The same object runs in the
in-process loop (:mod:`rvd.sim.closed_loop`) and inside the ROS node.

Variants (:class:`Variant`): ``full`` (switching h of :mod:`rvd.control.switching`), ``robust`` (h = 1),
``nn`` (h = 0), ``nominal`` (backstepping without network and robust term), ``anywhere`` (``full`` with
the orbit phase seen as cos nu, sin nu, centres over the orbit and no |nu| in h: D75-D77).
K1, K2 are diagonal (the paper's are).

Adaptation (23) is integrated over each control period exactly for the inputs
held at their sampled values (zero-order hold, like the wrench): per node i,
W_i(t+T) = e^{-g_i theta T} W_i + (1 - e^{-g_i theta T}) / theta * B_i with
B = (1 - h) Phi z2^T. ``compute`` first advances (Ŵ, Θ̂) from the previous
call to ``t`` with the previous inputs, then evaluates u(t); so irregular call
times (real-time mode, dropped messages) are integrated correctly.

The kernel :func:`controller_step` takes a :class:`ControllerParams` bundle (built once) and a
:class:`ControllerState` (updated in place) and does three named steps: :func:`adapt_23`,
:func:`switching_h` (Definition 1) and (20) (:func:`nominal_20` + :func:`adaptive_20`), in scalar
code without temporaries. :mod:`rvd.sim.compiled` calls the same kernel for a whole run.
"""
from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple, Protocol

import numpy as np
from numba import njit

from rvd.control.rbfnn import RBFNetwork, rbf_phi_into
from rvd.control.switching import h_region, h_tilde
from rvd.dynamics.attitude import mrp_dcm_entries, mrp_G, mrp_G_dot
from rvd.dynamics.orbit import TargetState
from rvd.dynamics.relative import model_terms
from rvd.params.scenario import VARIANTS, ScenarioConfig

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
    Cdot = np.zeros((6, 6))                        # D9
    Cdot[3:6, 3:6] = mrp_G_dot(x[3:6], mrp_G(x[3:6]) @ x[9:12])
    inner = np.ascontiguousarray(Cdot.T) @ z1 + CT @ (A @ z1 + C @ z2 - C @ (K1 * CTz1))  # Lambda = A (D8)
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


class Variant(IntEnum):
    """The controller variants (ints inside the kernels)."""
    FULL = 0        # h of Definition 1 / D3
    ROBUST = 1      # h = 1
    NN = 2          # h = 0
    NOMINAL = 3     # backstepping without network and robust term
    ANYWHERE = 4    # full with the orbit phase as (cos nu, sin nu) and no |nu| in h (D75-D77)


_ROBUST, _NN, _NOMINAL, _ANYWHERE = (int(Variant.ROBUST), int(Variant.NN), int(Variant.NOMINAL),
                                     int(Variant.ANYWHERE))
VARIANT_CODE = {name: int(Variant[name.upper()]) for name in VARIANTS}


class ControllerParams(NamedTuple):
    """Everything the controller kernel needs besides its state (built once per controller)."""
    m_hat: float            # [kg] model mass (D10)
    J_hat: np.ndarray       # (3, 3) [kg m^2] model inertia
    K1: np.ndarray          # (6,) gain diagonals of (10)-(20)
    K2: np.ndarray          # (6,)
    variant: int            # Variant
    sw_mode: int            # 0 region form (D3), 1 literal h(y)
    sw_bounds: np.ndarray   # (2, 5) inner / outer bounds of |r|, |v|, |sigma|, |omega|, |nu|
    sw_order: int           # n of Definition 1
    lit_ab: np.ndarray      # (2,) a, b of the literal h
    centres: np.ndarray     # (l, m) RBF centres mu_i (m = 13; 14 for anywhere)
    inv_eta2: np.ndarray    # (l,) 1 / eta_i^2
    iota: float             # |y| = iota
    chi_eps: float          # guard of chi/|chi| (D21)
    varpi: float            # Tanh(z2 / varpi) (D7)
    g1: np.ndarray          # (l,) Gamma_1 per node (D5)
    g2: np.ndarray          # (12,) Gamma_2 diagonal
    vartheta: float         # sigma-modification of (23)


class ControllerState(NamedTuple):
    """The controller's adaptive state and buffers, updated in place by :func:`controller_step`."""
    W_hat: np.ndarray       # (l, 6)
    Theta_hat: np.ndarray   # (12,) [epsilon_hat (6), gamma_hat (6)]
    held: np.ndarray        # (8 + l,) [has_prev, h, z2 (6), Phi (l)] of the previous call, for (23)
    diag: np.ndarray        # (len(DIAG_FIELDS),)
    work: np.ndarray        # (32,) scratch: z2 [0:6], y [6:6+m], network output [20:26]


def controller_state(nodes: int) -> ControllerState:
    """W_hat(0) = 0, Theta_hat(0) = 0 (D6), nothing held."""
    return ControllerState(
        np.zeros((nodes, 6)), np.zeros(12), np.zeros(8 + nodes), np.zeros(len(DIAG_FIELDS)), np.zeros(32)
    )


@njit(cache=True)
def adapt_23(p, st, dt):
    """(23) over the last period of dt [s], its inputs (h, z2, Phi) held at the previous call's values.

    Exact for the held inputs: per node i, W_i <- e^{-g_i theta dt} W_i + (1 - e^{-g_i theta dt}) / theta
    (1 - h) Phi_i z2^T; Theta_hat likewise with Psi of (22).
    """
    held, W, Th = st.held, st.W_hat, st.Theta_hat
    l = p.centres.shape[0]
    h_p = held[1]
    vt = p.vartheta
    g_prev, dec, gain = np.nan, 0.0, 0.0
    for i in range(l):
        if p.g1[i] != g_prev:  # Gamma_1 is blockwise constant (D5): one exp per block, 5.6 -> 4.5 us/call
            g_prev = p.g1[i]
            dec = np.exp(-(g_prev * vt * dt))
            gain = (1.0 - dec) / vt if vt > 0.0 else g_prev * dt
        c = (1.0 - h_p) * held[8 + i] * gain
        for j in range(6):
            W[i, j] = dec * W[i, j] + c * held[2 + j]
    for j in range(12):
        dec = np.exp(-p.g2[j] * vt * dt)
        gain = (1.0 - dec) / vt if vt > 0.0 else p.g2[j] * dt
        z = held[2 + j % 6]
        th = np.tanh(z / p.varpi) * z
        psi = (1.0 - h_p) * th if j < 6 else h_p * th  # Psi of (22)
        Th[j] = dec * Th[j] + gain * psi


@njit(cache=True)
def switching_h(p, x, tgt):
    """h of the variant: Definition 1 in the region form of D3 (or the literal h(y)); 1 robust, 0 nn."""
    if p.variant == _ROBUST:
        return 1.0
    if p.variant == _NN:
        return 0.0
    rr = x[0] * x[0] + x[1] * x[1] + x[2] * x[2]
    ss = x[3] * x[3] + x[4] * x[4] + x[5] * x[5]
    vv = x[6] * x[6] + x[7] * x[7] + x[8] * x[8]
    ww = x[9] * x[9] + x[10] * x[10] + x[11] * x[11]
    if p.sw_mode == 0:  # region form (D3); anywhere: no |nu| group, the network covers the orbit (D76)
        nu = 0.0 if p.variant == _ANYWHERE else abs(tgt[1])
        return h_region(np.sqrt(rr), np.sqrt(vv), np.sqrt(ss), np.sqrt(ww), nu, p.sw_bounds, p.sw_order)
    chi_n = np.sqrt(rr + ss + vv + ww + tgt[1] * tgt[1])  # literal h(y), |y| = iota
    return h_tilde(p.iota if chi_n > p.chi_eps else 0.0, p.lit_ab[0], p.lit_ab[1], p.sw_order)


@njit(cache=True)
def network_input(p, x, tgt, y):
    """The network's input y = iota chi / |chi| (D21) into y: chi = [x1, x2, nu] (the paper, §4), or for
    ``anywhere`` chi = [x1, x2, cos nu, sin nu] (D75), which stays on one circle along the whole orbit."""
    m = y.shape[0]
    if p.variant == _ANYWHERE:
        c, s = np.cos(tgt[1]), np.sin(tgt[1])
        chi_n = c * c + s * s
    else:
        chi_n = tgt[1] * tgt[1]
    for j in range(12):
        chi_n += x[j] * x[j]
    scale = p.iota / max(np.sqrt(chi_n), p.chi_eps)
    for j in range(12):
        y[j] = scale * x[j]
    if p.variant == _ANYWHERE:
        y[m - 2] = scale * c
        y[m - 1] = scale * s
    else:
        y[12] = scale * tgt[1]


@njit(cache=True)
def nominal_20(p, x, tgt, z2, u):
    """The backstepping part of (20), u = -C^T z1 - K2 z2 - D^ x2 - N^1, and z2 of (11), into u, z2 (6,).

    z1 = x1 (10), alpha = -K1 C^T z1, z2 = x2 - alpha (11); N^1 of (15)-(16) with the model mass and
    inertia (D10), Lambda = A (D8), C_dot = blockdiag(0, G_dot) (D9). Scalar code: no temporaries.
    """
    m, J, K1, K2 = p.m_hat, p.J_hat, p.K1, p.K2
    r_t, nu_dot, nu_ddot, mu = tgt[0], tgt[2], tgt[3], tgt[4]
    r0, r1, r2, s0, s1, s2 = x[0], x[1], x[2], x[3], x[4], x[5]
    v0, v1, v2, w0, w1, w2 = x[6], x[7], x[8], x[9], x[10], x[11]
    ss = s0 * s0 + s1 * s1 + s2 * s2
    # G(sigma) (2) and G_dot along sigma_dot = G omega (D9)
    q = 1.0 - ss
    G00, G01, G02 = (
        0.25 * (q + 2.0 * s0 * s0),
        0.25 * (-2.0 * s2 + 2.0 * s0 * s1),
        0.25 * (2.0 * s1 + 2.0 * s0 * s2),
    )
    G10, G11, G12 = (
        0.25 * (2.0 * s2 + 2.0 * s1 * s0),
        0.25 * (q + 2.0 * s1 * s1),
        0.25 * (-2.0 * s0 + 2.0 * s1 * s2),
    )
    G20, G21, G22 = (
        0.25 * (-2.0 * s1 + 2.0 * s2 * s0),
        0.25 * (2.0 * s0 + 2.0 * s2 * s1),
        0.25 * (q + 2.0 * s2 * s2),
    )
    d0 = G00 * w0 + G01 * w1 + G02 * w2
    d1 = G10 * w0 + G11 * w1 + G12 * w2
    d2 = G20 * w0 + G21 * w1 + G22 * w2
    sd = s0 * d0 + s1 * d1 + s2 * d2
    H00, H01, H02 = (
        0.25 * (-2.0 * sd + 4.0 * d0 * s0),
        0.25 * (-2.0 * d2 + 2.0 * (d0 * s1 + s0 * d1)),
        0.25 * (2.0 * d1 + 2.0 * (d0 * s2 + s0 * d2)),
    )
    H10, H11, H12 = (
        0.25 * (2.0 * d2 + 2.0 * (d1 * s0 + s1 * d0)),
        0.25 * (-2.0 * sd + 4.0 * d1 * s1),
        0.25 * (-2.0 * d0 + 2.0 * (d1 * s2 + s1 * d2)),
    )
    H20, H21, H22 = (
        0.25 * (-2.0 * d1 + 2.0 * (d2 * s0 + s2 * d0)),
        0.25 * (2.0 * d0 + 2.0 * (d2 * s1 + s2 * d1)),
        0.25 * (-2.0 * sd + 4.0 * d2 * s2),
    )
    # C^T z1 = [r; G^T sigma], z2 = x2 + K1 C^T z1 (11)
    g0 = G00 * s0 + G10 * s1 + G20 * s2
    g1 = G01 * s0 + G11 * s1 + G21 * s2
    g2 = G02 * s0 + G12 * s1 + G22 * s2
    z2[0], z2[1], z2[2] = v0 + K1[0] * r0, v1 + K1[1] * r1, v2 + K1[2] * r2
    z2[3], z2[4], z2[5] = w0 + K1[3] * g0, w1 + K1[4] * g1, w2 + K1[5] * g2
    c00, _, c02, c10, _, c12, c20, _, c22 = mrp_dcm_entries(s0, s1, s2)  # columns 0 and 2 of R_t^p (3)
    wt0, wt1, wt2 = c02 * nu_dot, c12 * nu_dot, c22 * nu_dot
    p0, p1, p2 = w0 + wt0, w1 + wt1, w2 + wt2
    rp0, rp1, rp2 = r0 + c00 * r_t, r1 + c10 * r_t, r2 + c20 * r_t
    rpn2 = rp0 * rp0 + rp1 * rp1 + rp2 * rp2
    rp3 = rpn2 * np.sqrt(rpn2)
    # inner = C_dot^T z1 + C^T (A z1 + C z2 - C K1 C^T z1) of (15), A z1 = [-omega_p x r; 0]
    i0 = -(p1 * r2 - p2 * r1) + z2[0] - K1[0] * r0
    i1 = -(p2 * r0 - p0 * r2) + z2[1] - K1[1] * r1
    i2 = -(p0 * r1 - p1 * r0) + z2[2] - K1[2] * r2
    e0, e1, e2 = z2[3] - K1[3] * g0, z2[4] - K1[4] * g1, z2[5] - K1[5] * g2
    b0 = G00 * e0 + G01 * e1 + G02 * e2
    b1 = G10 * e0 + G11 * e1 + G12 * e2
    b2 = G20 * e0 + G21 * e1 + G22 * e2
    i3 = H00 * s0 + H10 * s1 + H20 * s2 + G00 * b0 + G10 * b1 + G20 * b2
    i4 = H01 * s0 + H11 * s1 + H21 * s2 + G01 * b0 + G11 * b1 + G21 * b2
    i5 = H02 * s0 + H12 * s1 + H22 * s2 + G02 * b0 + G12 * b1 + G22 * b2
    # N^1 = M^ K1 inner + N^ (15); N^ = [-m mu r_p/|r_p|^3 - m v_t_dot; -w_t x J w_t - J w_t_dot]
    gt = mu / (r_t * r_t)
    n0 = m * K1[0] * i0 - m * mu * rp0 / rp3 + m * c00 * gt
    n1 = m * K1[1] * i1 - m * mu * rp1 / rp3 + m * c10 * gt
    n2 = m * K1[2] * i2 - m * mu * rp2 / rp3 + m * c20 * gt
    k3, k4, k5 = K1[3] * i3, K1[4] * i4, K1[5] * i5
    jt0 = J[0, 0] * wt0 + J[0, 1] * wt1 + J[0, 2] * wt2
    jt1 = J[1, 0] * wt0 + J[1, 1] * wt1 + J[1, 2] * wt2
    jt2 = J[2, 0] * wt0 + J[2, 1] * wt1 + J[2, 2] * wt2
    a0, a1, a2 = c02 * nu_ddot, c12 * nu_ddot, c22 * nu_ddot  # w_t_dot
    n3 = (
        (J[0, 0] * k3 + J[0, 1] * k4 + J[0, 2] * k5)
        - (wt1 * jt2 - wt2 * jt1)
        - (J[0, 0] * a0 + J[0, 1] * a1 + J[0, 2] * a2)
    )
    n4 = (
        (J[1, 0] * k3 + J[1, 1] * k4 + J[1, 2] * k5)
        - (wt2 * jt0 - wt0 * jt2)
        - (J[1, 0] * a0 + J[1, 1] * a1 + J[1, 2] * a2)
    )
    n5 = (
        (J[2, 0] * k3 + J[2, 1] * k4 + J[2, 2] * k5)
        - (wt0 * jt1 - wt1 * jt0)
        - (J[2, 0] * a0 + J[2, 1] * a1 + J[2, 2] * a2)
    )
    # D^ x2 = [-m omega_p x v; -C_r omega] with (4):
    # C_r omega = J (w_t x omega) + w_t x J omega - (J omega_p) x omega
    x0, x1, x2 = wt1 * w2 - wt2 * w1, wt2 * w0 - wt0 * w2, wt0 * w1 - wt1 * w0
    jw0 = J[0, 0] * w0 + J[0, 1] * w1 + J[0, 2] * w2
    jw1 = J[1, 0] * w0 + J[1, 1] * w1 + J[1, 2] * w2
    jw2 = J[2, 0] * w0 + J[2, 1] * w1 + J[2, 2] * w2
    jp0 = J[0, 0] * p0 + J[0, 1] * p1 + J[0, 2] * p2
    jp1 = J[1, 0] * p0 + J[1, 1] * p1 + J[1, 2] * p2
    jp2 = J[2, 0] * p0 + J[2, 1] * p1 + J[2, 2] * p2
    cr0 = J[0, 0] * x0 + J[0, 1] * x1 + J[0, 2] * x2 + (wt1 * jw2 - wt2 * jw1) - (jp1 * w2 - jp2 * w1)
    cr1 = J[1, 0] * x0 + J[1, 1] * x1 + J[1, 2] * x2 + (wt2 * jw0 - wt0 * jw2) - (jp2 * w0 - jp0 * w2)
    cr2 = J[2, 0] * x0 + J[2, 1] * x1 + J[2, 2] * x2 + (wt0 * jw1 - wt1 * jw0) - (jp0 * w1 - jp1 * w0)
    u[0] = -r0 - K2[0] * z2[0] + m * (p1 * v2 - p2 * v1) - n0
    u[1] = -r1 - K2[1] * z2[1] + m * (p2 * v0 - p0 * v2) - n1
    u[2] = -r2 - K2[2] * z2[2] + m * (p0 * v1 - p1 * v0) - n2
    u[3] = -g0 - K2[3] * z2[3] + cr0 - n3
    u[4] = -g1 - K2[4] * z2[4] + cr1 - n4
    u[5] = -g2 - K2[5] * z2[5] + cr2 - n5


@njit(cache=True)
def adaptive_20(p, st, x, tgt, h, z2, u):
    """Add the adaptive terms of (20) to u: (1 - h)(-W_hat^T Phi - Tanh(z2/varpi) eps_hat) - h Tanh gamma_hat.

    Phi(y) with y = iota chi / |chi| (D21), chi = [x1, x2, nu], is evaluated only where it acts
    (h < 1). Keeps (h, z2, Phi) for the next (23) and fills the diagnostics.
    """
    W, Th, held, diag, wk = st.W_hat, st.Theta_hat, st.held, st.diag, st.work
    l = p.centres.shape[0]
    phi = held[8 : 8 + l]
    nn = wk[20:26]
    for j in range(6):
        nn[j] = 0.0
    if h < 1.0:
        y = wk[6:6 + p.centres.shape[1]]
        network_input(p, x, tgt, y)
        rbf_phi_into(y, p.centres, p.inv_eta2, phi)
        for i in range(l):
            for j in range(6):
                nn[j] += W[i, j] * phi[i]
    else:
        phi[:] = 0.0
    held[0] = 1.0
    held[1] = h
    diag[0] = h
    for j in range(6):
        th = np.tanh(z2[j] / p.varpi)  # Tanh(z2 / varpi), D7
        term = (1.0 - h) * (-nn[j] - th * Th[j]) + h * (-th * Th[6 + j])
        u[j] += term
        held[2 + j] = z2[j]
        diag[3 + j] = nn[j]
        diag[9 + j] = term
    ww = 0.0
    for i in range(l):
        for j in range(6):
            ww += W[i, j] * W[i, j]
    diag[1] = np.sqrt(ww)
    diag[2] = phi.max() if l > 0 else 0.0
    diag[15:27] = Th


@njit(cache=True)
def controller_step(p, st, x, tgt, dt, u):
    """One controller evaluation at state x, target tgt = [r_t, nu, nu_dot, nu_ddot, mu], into u (6,).

    First (23) over the dt [s] since the previous call with that call's inputs held, then h
    (Definition 1, D3) and (20). ``p``: :class:`ControllerParams`; ``st``: :class:`ControllerState`.
    """
    if st.held[0] > 0.0 and dt > 0.0 and p.variant != _NOMINAL:
        adapt_23(p, st, dt)
    z2 = st.work[0:6]
    nominal_20(p, x, tgt, z2, u)
    if p.variant == _NOMINAL:
        st.diag[:] = 0.0
        return
    adaptive_20(p, st, x, tgt, switching_h(p, x, tgt), z2, u)


class Controller(Protocol):
    """What the loop and the ROS node need of a controller."""

    def reset(self) -> None: ...

    def compute(self, t: float, x: np.ndarray, target: TargetState) -> np.ndarray: ...


class BacksteppingController:
    """The paper's controller (variant ``full``) and its baselines, with their adaptive state."""

    def __init__(self, cfg: ScenarioConfig, variant: str | None = None, network: RBFNetwork | None = None):
        """``network``: the RBF network of ``cfg.network`` if built already (a campaign worker caches it)."""
        self.cfg = cfg
        self.variant = variant or cfg.controller.variant
        if self.variant not in VARIANT_CODE:
            raise ValueError(f"unknown controller variant {self.variant!r}")
        self.code = Variant(VARIANT_CODE[self.variant])
        self.K1, self.K2 = cfg.controller.gain_diagonals()
        self.m_hat = float(cfg.estimate.mass_kg)
        self.J_hat = cfg.estimate.inertia_matrix()
        self.network = network if network is not None else RBFNetwork.for_variant(cfg.network, self.variant)
        nc, sc = cfg.network, cfg.switching
        self._g1 = nc.gamma1_per_node(self.variant)
        self._g2 = nc.gamma2_diag()
        self.params = ControllerParams(
            self.m_hat,
            np.ascontiguousarray(self.J_hat, dtype=float),
            self.K1,
            self.K2,
            int(self.code),
            0 if sc.mode == "region" else 1,
            np.ascontiguousarray(sc.bounds()),
            int(sc.order),
            np.asarray(sc.literal_ab, float),
            self.network.centres,
            self.network.inv_eta2,
            float(nc.iota),
            float(nc.chi_epsilon),
            float(nc.varpi),
            self._g1,
            self._g2,
            float(nc.vartheta),
        )
        self.reset()

    def reset(self) -> None:
        """Ŵ(0) = 0, Θ̂(0) = 0 (D6); forget the held adaptation inputs."""
        self.state = controller_state(self.network.nodes)
        self.W_hat, self.Theta_hat, self._held, self.diag = self.state[:4]
        self._t_last = None

    def compute(self, t: float, x, target: TargetState) -> np.ndarray:
        """Wrench [f (N), tau (N m)] in pursuer_body for state x at time t [s]."""
        dt = 0.0 if self._t_last is None else max(0.0, float(t) - self._t_last)
        self._t_last = float(t)
        u = np.empty(6)
        controller_step(self.params, self.state, np.asarray(x, dtype=float), target.as_array(), dt, u)
        return u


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
