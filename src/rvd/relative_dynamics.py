"""Coupled 6-DOF relative dynamics (8)-(9) of the pursuer with respect to the target.

State ``x`` (12,) = [r, sigma, v, omega] = [x1, x2] with
  r      [m]     pursuer CoM relative to target CoM, ``pursuer_body`` components (eq. 5);
  sigma  [-]     MRP of ``pursuer_body`` relative to ``target_lvlh``;
  v      [m/s]   inertial relative velocity C_pb<-eci (V_p - V_t), pb components
                 (NOTES item 12; it is not r_dot);
  omega  [rad/s] omega_p - R omega_t, relative angular velocity in pb components.
Input ``u`` (6,) = [f, tau]: control force [N] and torque [N m] in pb components.
The target enters through (r_t, nu_dot, nu_ddot, mu) (§3.2; v_t_dot per NOTES item 11).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .attitude import mrp_G, mrp_to_dcm, skew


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
    vt_dot = R[:, 0] * (-mu / (r_t * r_t))  # R_t^p v_t_dot (NOTES item 11)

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
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@njit(cache=True)
def relative_derivative(x, u, d, m, J, J_inv, r_t, nu_dot, nu_ddot, mu):
    """x_dot of (8)-(9) with control u and disturbance d (pb components), J_inv = J^-1.

    Written block by block, (1), (4), (6), (7), for speed; it equals the matrix
    form A x1 + C x2, M^-1 (D x2 + N + u + d) of :func:`model_terms` (tested).
    """
    r = x[0:3]
    sigma = x[3:6]
    v = x[6:9]
    omega = x[9:12]
    R = mrp_to_dcm(sigma)
    w_t = R[:, 2] * nu_dot                                     # R_t^p omega_t
    omega_p = omega + w_t
    r_p = r + R[:, 0] * r_t                                    # r + R_t^p r_t
    rp2 = r_p @ r_p
    s2 = sigma @ sigma
    xdot = np.empty(12)
    xdot[0:3] = v - _cross(omega_p, r)                         # (6)
    xdot[3:6] = 0.25 * ((1.0 - s2) * omega + 2.0 * _cross(sigma, omega) + 2.0 * (sigma @ omega) * sigma)  # (1)-(2)
    xdot[6:9] = (-_cross(omega_p, v) - mu * r_p / (rp2 * np.sqrt(rp2))
                 + R[:, 0] * (mu / (r_t * r_t)) + (u[0:3] + d[0:3]) / m)                          # (7)
    # (4): J omega_dot = tau + tau_d - omega_p x J omega_p + J (omega x w_t) - J R omega_t_dot
    Jw = J @ omega_p
    rhs = u[3:6] + d[3:6] - _cross(omega_p, Jw) + J @ (_cross(omega, w_t) - R[:, 2] * nu_ddot)
    xdot[9:12] = J_inv @ rhs
    return xdot


@njit(cache=True)
def disturbance(t, n, amp):
    """§5 disturbances [f_d; tau_d] = (1 + sin nt + cos nt) amp (NOTES item 15)."""
    return (1.0 + np.sin(n * t) + np.cos(n * t)) * amp
