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
    """dG/dt along sigma_dot (NOTES item 9)."""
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
def dcm_to_mrp(C):
    """Passive DCM (as mrp_to_dcm returns) -> MRP with |sigma| <= 1 (Shepperd's method)."""
    tr = C[0, 0] + C[1, 1] + C[2, 2]
    b = np.empty(4)  # [w, x, y, z] Euler parameters
    b2 = np.array([(1.0 + tr) / 4.0, (1.0 + 2.0 * C[0, 0] - tr) / 4.0,
                   (1.0 + 2.0 * C[1, 1] - tr) / 4.0, (1.0 + 2.0 * C[2, 2] - tr) / 4.0])
    i = np.argmax(b2)
    if i == 0:
        b[0] = np.sqrt(b2[0])
        b[1] = (C[1, 2] - C[2, 1]) / (4.0 * b[0])
        b[2] = (C[2, 0] - C[0, 2]) / (4.0 * b[0])
        b[3] = (C[0, 1] - C[1, 0]) / (4.0 * b[0])
    elif i == 1:
        b[1] = np.sqrt(b2[1])
        b[0] = (C[1, 2] - C[2, 1]) / (4.0 * b[1])
        b[2] = (C[0, 1] + C[1, 0]) / (4.0 * b[1])
        b[3] = (C[2, 0] + C[0, 2]) / (4.0 * b[1])
    elif i == 2:
        b[2] = np.sqrt(b2[2])
        b[0] = (C[2, 0] - C[0, 2]) / (4.0 * b[2])
        b[1] = (C[0, 1] + C[1, 0]) / (4.0 * b[2])
        b[3] = (C[1, 2] + C[2, 1]) / (4.0 * b[2])
    else:
        b[3] = np.sqrt(b2[3])
        b[0] = (C[0, 1] - C[1, 0]) / (4.0 * b[3])
        b[1] = (C[2, 0] + C[0, 2]) / (4.0 * b[3])
        b[2] = (C[1, 2] + C[2, 1]) / (4.0 * b[3])
    if b[0] < 0.0:
        b = -b
    return b[1:4] / (1.0 + b[0])


@njit(cache=True)
def quat_to_dcm(q):
    """Quaternion [x, y, z, w] -> the passive DCM of the same rotation (== mrp_to_dcm)."""
    return mrp_to_dcm(quat_to_mrp(q))


def mrp_angle(sigma) -> float:
    """Principal rotation angle [rad] of an MRP: 4 atan(|sigma|) for |sigma| <= 1."""
    return float(4.0 * np.arctan(np.linalg.norm(mrp_to_short(np.asarray(sigma, dtype=float)))))
