"""Coupled 6-DOF relative dynamics (8)-(9) of the pursuer with respect to the target.

State ``x`` (12,) = [r, sigma, v, omega] = [x1, x2] with
  r      [m]     pursuer CoM relative to target CoM, ``pursuer_body`` components (eq. 5);
  sigma  [-]     MRP of ``pursuer_body`` relative to ``target_lvlh``;
  v      [m/s]   inertial relative velocity C_pb<-eci (V_p - V_t), pb components
                 (D12; it is not r_dot);
  omega  [rad/s] omega_p - R omega_t, relative angular velocity in pb components.
Input ``u`` (6,) = [f, tau]: control force [N] and torque [N m] in pb components.
The target enters through (r_t, nu_dot, nu_ddot, mu) (§3.2; v_t_dot per D11).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from rvd.dynamics.attitude import mrp_dcm_entries, mrp_G, mrp_to_dcm, skew


@njit(cache=True)
def model_terms(x, m, J, r_t, nu_dot, nu_ddot, mu):
    """A, C, M, D, N of (8)-(9) and R = R_t^p, for mass m [kg] and inertia J (3x3) [kg m^2]."""
    r = x[0:3]
    sigma = x[3:6]
    omega = x[9:12]
    R = mrp_to_dcm(sigma)
    w_t = R[:, 2] * nu_dot           # R_t^p omega_t, omega_t = [0, 0, nu_dot]
    w_t_dot = R[:, 2] * nu_ddot      # R_t^p omega_t_dot
    omega_p = omega + w_t            # pursuer inertial rate, pb components
    S_wp = skew(omega_p)
    S_wt = skew(w_t)
    r_p = r + R[:, 0] * r_t          # r + R_t^p r_t, r_t = [r_t, 0, 0]
    rp3 = (r_p @ r_p) ** 1.5
    vt_dot = R[:, 0] * (-mu / (r_t * r_t))  # R_t^p v_t_dot (D11)

    A = np.zeros((6, 6))
    A[0:3, 0:3] = -S_wp
    C = np.zeros((6, 6))
    C[0:3, 0:3] = np.eye(3)
    C[3:6, 3:6] = mrp_G(sigma)
    M = np.zeros((6, 6))
    M[0:3, 0:3] = m * np.eye(3)
    M[3:6, 3:6] = J
    C_r = J @ S_wt + S_wt @ J - skew(J @ omega_p)          # eq. (4)
    D = np.zeros((6, 6))
    D[0:3, 0:3] = -m * S_wp
    D[3:6, 3:6] = -C_r
    N = np.empty(6)
    N[0:3] = -m * mu * r_p / rp3 - m * vt_dot
    N[3:6] = -S_wt @ (J @ w_t) - J @ w_t_dot
    return A, C, M, D, N, R


@njit(cache=True)
def derivative_into(x, u, d, m, J, J_inv, r_t, nu_dot, nu_ddot, mu, out):
    """x_dot of (8)-(9) into ``out`` (12,): control u and disturbance d (pb components), J_inv = J^-1.

    Scalar code, block by block, (1), (4), (6), (7) (no temporaries: this is the RK4 inner loop); it
    equals the matrix form A x1 + C x2, M^-1 (D x2 + N + u + d) of :func:`model_terms` (tested).
    """
    r0, r1, r2 = x[0], x[1], x[2]
    s0, s1, s2 = x[3], x[4], x[5]
    v0, v1, v2 = x[6], x[7], x[8]
    w0, w1, w2 = x[9], x[10], x[11]
    c00, _, c02, c10, _, c12, c20, _, c22 = mrp_dcm_entries(s0, s1, s2)   # columns 0 and 2 of R_t^p (3)
    ss = s0 * s0 + s1 * s1 + s2 * s2
    wt0, wt1, wt2 = c02 * nu_dot, c12 * nu_dot, c22 * nu_dot           # R_t^p omega_t
    p0, p1, p2 = w0 + wt0, w1 + wt1, w2 + wt2                          # omega_p
    rp0, rp1, rp2 = r0 + c00 * r_t, r1 + c10 * r_t, r2 + c20 * r_t     # r + R_t^p r_t
    rpn2 = rp0 * rp0 + rp1 * rp1 + rp2 * rp2
    g = mu / (rpn2 * np.sqrt(rpn2))
    gt = mu / (r_t * r_t)                                              # -R_t^p v_t_dot (D11)
    # (6): r_dot = v - omega_p x r
    out[0] = v0 - (p1 * r2 - p2 * r1)
    out[1] = v1 - (p2 * r0 - p0 * r2)
    out[2] = v2 - (p0 * r1 - p1 * r0)
    # (1)-(2): sigma_dot = 1/4 ((1 - |sigma|^2) omega + 2 sigma x omega + 2 (sigma . omega) sigma)
    sw = s0 * w0 + s1 * w1 + s2 * w2
    out[3] = 0.25 * ((1.0 - ss) * w0 + 2.0 * (s1 * w2 - s2 * w1) + 2.0 * sw * s0)
    out[4] = 0.25 * ((1.0 - ss) * w1 + 2.0 * (s2 * w0 - s0 * w2) + 2.0 * sw * s1)
    out[5] = 0.25 * ((1.0 - ss) * w2 + 2.0 * (s0 * w1 - s1 * w0) + 2.0 * sw * s2)
    # (7): v_dot = -omega_p x v - mu r_p / |r_p|^3 - R_t^p v_t_dot + (f + f_d) / m
    out[6] = -(p1 * v2 - p2 * v1) - g * rp0 + c00 * gt + (u[0] + d[0]) / m
    out[7] = -(p2 * v0 - p0 * v2) - g * rp1 + c10 * gt + (u[1] + d[1]) / m
    out[8] = -(p0 * v1 - p1 * v0) - g * rp2 + c20 * gt + (u[2] + d[2]) / m
    # (4): J omega_dot = tau + tau_d - omega_p x J omega_p + J (omega x w_t - R omega_t_dot)
    j0 = J[0, 0] * p0 + J[0, 1] * p1 + J[0, 2] * p2
    j1 = J[1, 0] * p0 + J[1, 1] * p1 + J[1, 2] * p2
    j2 = J[2, 0] * p0 + J[2, 1] * p1 + J[2, 2] * p2
    e0 = (w1 * wt2 - w2 * wt1) - c02 * nu_ddot
    e1 = (w2 * wt0 - w0 * wt2) - c12 * nu_ddot
    e2 = (w0 * wt1 - w1 * wt0) - c22 * nu_ddot
    q0 = u[3] + d[3] - (p1 * j2 - p2 * j1) + J[0, 0] * e0 + J[0, 1] * e1 + J[0, 2] * e2
    q1 = u[4] + d[4] - (p2 * j0 - p0 * j2) + J[1, 0] * e0 + J[1, 1] * e1 + J[1, 2] * e2
    q2 = u[5] + d[5] - (p0 * j1 - p1 * j0) + J[2, 0] * e0 + J[2, 1] * e1 + J[2, 2] * e2
    out[9] = J_inv[0, 0] * q0 + J_inv[0, 1] * q1 + J_inv[0, 2] * q2
    out[10] = J_inv[1, 0] * q0 + J_inv[1, 1] * q1 + J_inv[1, 2] * q2
    out[11] = J_inv[2, 0] * q0 + J_inv[2, 1] * q1 + J_inv[2, 2] * q2


@njit(cache=True)
def relative_derivative(x, u, d, m, J, J_inv, r_t, nu_dot, nu_ddot, mu):
    """x_dot (12,) of (8)-(9): :func:`derivative_into` into a new array."""
    out = np.empty(12)
    derivative_into(x, u, d, m, J, J_inv, r_t, nu_dot, nu_ddot, mu, out)
    return out


@njit(cache=True)
def disturbance(t, n, amp):
    """§5 disturbances [f_d; tau_d] = (1 + sin nt + cos nt) amp (D15)."""
    return (1.0 + np.sin(n * t) + np.cos(n * t)) * amp
