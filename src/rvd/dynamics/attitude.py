"""Modified Rodrigues parameters (MRP) and their conversions.

Conventions (used everywhere in the project):

* ``sigma`` is the MRP of the pursuer body frame ``pursuer_body`` (pb) relative
  to the target frame ``target_lvlh`` (tb); the paper's sigma of eq. (1).
* ``mrp_to_dcm(sigma)`` is the paper's R_t^p of eq. (3): it maps *tb components*
  to *pb components*, ``x_pb = R @ x_tb`` (a passive rotation matrix, the
  "[BN]" of Schaub & Junkins).
* Quaternions are ``[x, y, z, w]`` (ROS ``geometry_msgs/Quaternion`` order), of
  the same rotation: a unit quaternion q of pb relative to tb, with
  ``sigma = q_vec / (1 + q_w)``. As an active rotation (the ROS/tf reading),
  ``q`` rotates tb axes onto pb axes, so its rotation matrix is ``R.T``.

All functions are numba-compiled and also callable from plain Python.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def skew(x):
    """S(x) of §2.1: S(x) @ y == cross(x, y)."""
    return np.array([[0.0, -x[2], x[1]],
                     [x[2], 0.0, -x[0]],
                     [-x[1], x[0], 0.0]])


@njit(cache=True)
def mrp_G(sigma):
    """G(sigma) of eq. (2): sigma_dot = G(sigma) @ omega."""
    s2 = sigma @ sigma
    return 0.25 * ((1.0 - s2) * np.eye(3) + 2.0 * skew(sigma) + 2.0 * np.outer(sigma, sigma))


@njit(cache=True)
def mrp_G_dot(sigma, sigma_dot):
    """dG/dt along sigma_dot (D9)."""
    return 0.25 * (-2.0 * (sigma @ sigma_dot) * np.eye(3) + 2.0 * skew(sigma_dot)
                   + 2.0 * (np.outer(sigma_dot, sigma) + np.outer(sigma, sigma_dot)))


@njit(cache=True)
def mrp_to_dcm(sigma):
    """R_t^p of eq. (3): maps target_lvlh components to pursuer_body components."""
    s2 = sigma @ sigma
    S = skew(sigma)
    d = (1.0 + s2) ** 2
    return np.eye(3) - 4.0 * (1.0 - s2) / d * S + 8.0 / d * (S @ S)


@njit(cache=True)
def mrp_dcm_entries(s0, s1, s2):
    """The nine entries (row by row) of R_t^p (3) of sigma = (s0, s1, s2), in scalars (no array).

    I + 8/d S S - 4 (1 - |sigma|^2)/d S with S S = sigma sigma^T - |sigma|^2 I, d = (1 + |sigma|^2)^2:
    the kernels' form of :func:`mrp_to_dcm`.
    """
    ss = s0 * s0 + s1 * s1 + s2 * s2
    dd = (1.0 + ss) * (1.0 + ss)
    a = 4.0 * (1.0 - ss) / dd
    b = 8.0 / dd
    return (1.0 + b * (s0 * s0 - ss), a * s2 + b * s0 * s1, -a * s1 + b * s0 * s2,
            -a * s2 + b * s1 * s0, 1.0 + b * (s1 * s1 - ss), a * s0 + b * s1 * s2,
            a * s1 + b * s2 * s0, -a * s0 + b * s2 * s1, 1.0 + b * (s2 * s2 - ss))


@njit(cache=True)
def mrp_shadow(sigma):
    """The shadow set -sigma/|sigma|^2 (same attitude)."""
    return -sigma / (sigma @ sigma)


@njit(cache=True)
def mrp_to_short(sigma):
    """Return the MRP with |sigma| <= 1 (switch to the shadow set when |sigma| > 1)."""
    if sigma @ sigma > 1.0:
        return mrp_shadow(sigma)
    return sigma.copy()


@njit(cache=True)
def mrp_to_quat(sigma):
    """MRP -> unit quaternion [x, y, z, w] with w >= 0."""
    s2 = sigma @ sigma
    q = np.empty(4)
    q[0:3] = 2.0 * sigma / (1.0 + s2)
    q[3] = (1.0 - s2) / (1.0 + s2)
    if q[3] < 0.0:
        q = -q
    return q


@njit(cache=True)
def quat_to_mrp(q):
    """Quaternion [x, y, z, w] (any norm > 0, either sign) -> MRP with |sigma| <= 1."""
    qn = q / np.sqrt(q @ q)
    if qn[3] < 0.0:
        qn = -qn
    return qn[0:3] / (1.0 + qn[3])


@njit(cache=True)
def dcm_to_mrp_into(C, out):
    """Passive DCM (as mrp_to_dcm returns) -> MRP with |sigma| <= 1 into out (3,) (Shepperd's method)."""
    tr = C[0, 0] + C[1, 1] + C[2, 2]
    b20, b21, b22, b23 = ((1.0 + tr) / 4.0, (1.0 + 2.0 * C[0, 0] - tr) / 4.0,
                          (1.0 + 2.0 * C[1, 1] - tr) / 4.0, (1.0 + 2.0 * C[2, 2] - tr) / 4.0)
    i = 0                                       # np.argmax: the first of the largest
    m = b20
    if b21 > m:
        i, m = 1, b21
    if b22 > m:
        i, m = 2, b22
    if b23 > m:
        i, m = 3, b23
    if i == 0:                                  # [w, x, y, z] Euler parameters
        w = np.sqrt(b20)
        q = 4.0 * w
        x, y, z = (C[1, 2] - C[2, 1]) / q, (C[2, 0] - C[0, 2]) / q, (C[0, 1] - C[1, 0]) / q
    elif i == 1:
        x = np.sqrt(b21)
        w, y, z = (
            (C[1, 2] - C[2, 1]) / (4.0 * x),
            (C[0, 1] + C[1, 0]) / (4.0 * x),
            (C[2, 0] + C[0, 2]) / (4.0 * x),
        )
    elif i == 2:
        y = np.sqrt(b22)
        w, x, z = (
            (C[2, 0] - C[0, 2]) / (4.0 * y),
            (C[0, 1] + C[1, 0]) / (4.0 * y),
            (C[1, 2] + C[2, 1]) / (4.0 * y),
        )
    else:
        z = np.sqrt(b23)
        w, x, y = (
            (C[0, 1] - C[1, 0]) / (4.0 * z),
            (C[2, 0] + C[0, 2]) / (4.0 * z),
            (C[1, 2] + C[2, 1]) / (4.0 * z),
        )
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    out[0], out[1], out[2] = x / (1.0 + w), y / (1.0 + w), z / (1.0 + w)


@njit(cache=True)
def dcm_to_mrp(C):
    """Passive DCM (as mrp_to_dcm returns) -> MRP with |sigma| <= 1 (Shepperd's method)."""
    out = np.empty(3)
    dcm_to_mrp_into(C, out)
    return out


@njit(cache=True)
def quat_to_dcm(q):
    """Quaternion [x, y, z, w] -> the passive DCM of the same rotation (== mrp_to_dcm)."""
    return mrp_to_dcm(quat_to_mrp(q))


