"""The numbers of the wire: rvd's relative state and target state <-> message fields.

Relative state x (12,) = [r, sigma, v, omega] <-> the fields of a ``/rvd/relative/*``
nav_msgs/Odometry (frame ``target_lvlh``, child ``pursuer_body``):
position = R^T r (tb components, R = mrp_to_dcm(sigma) maps tb -> pb), orientation =
mrp_to_quat(sigma) [x, y, z, w], twist.linear = v and twist.angular = omega (pb components).
Target ECI state <-> the fields of ``/rvd/target/odom`` (frame ``eci``, child ``target_lvlh``).
"""
from __future__ import annotations

import numpy as np

from rvd.dynamics.attitude import dcm_to_mrp, mrp_to_dcm, mrp_to_quat, quat_to_mrp
from rvd.dynamics.orbit import TargetState, lvlh_dcm, lvlh_rates_from_eci


def relative_state_fields(x):
    """x (12,) -> (position in tb (3,), quaternion [x, y, z, w] (4,), v in pb (3,), omega in pb (3,))."""
    x = np.asarray(x, dtype=float)
    sigma = np.ascontiguousarray(x[3:6])
    return mrp_to_dcm(sigma).T @ x[0:3], mrp_to_quat(sigma), x[6:9], x[9:12]


def relative_state_from_fields(position, orientation, linear, angular) -> np.ndarray:
    """Inverse of :func:`relative_state_fields` (sigma with |sigma| <= 1)."""
    q = np.array(orientation, dtype=float)
    if not np.all(np.isfinite(q)) or q @ q <= 0.0:
        raise ValueError(f"orientation {q.tolist()} is not a rotation")
    sigma = quat_to_mrp(q)
    x = np.empty(12)
    x[0:3] = mrp_to_dcm(sigma) @ np.array(position, dtype=float)
    x[3:6] = sigma
    x[6:9] = linear
    x[9:12] = angular
    return x


def target_fields(r_eci, v_eci):
    """Target ECI state -> (position (3,), quaternion tb wrt eci (4,), twist.linear (3,), twist.angular (3,)).

    Uses :func:`rvd.dynamics.orbit.lvlh_rates_from_eci`, so the receiver rebuilds the same
    TargetState as ``TargetState.from_eci``.
    """
    r_eci = np.asarray(r_eci, dtype=float)
    v_eci = np.asarray(v_eci, dtype=float)
    r_t, r_dot, nu_dot = lvlh_rates_from_eci(r_eci, v_eci)
    q = mrp_to_quat(dcm_to_mrp(lvlh_dcm(r_eci, v_eci)))
    return r_eci, q, (r_dot, r_t * nu_dot, 0.0), (0.0, 0.0, nu_dot)


def target_from_fields(position, linear, angular, mu: float) -> TargetState:
    """TargetState.from_lvlh_rates(|position|, linear.x, angular.z, mu)."""
    r = np.array(position, dtype=float)
    r_t = float(np.sqrt(r @ r))             # the expression of lvlh_rates_from_eci
    return TargetState.from_lvlh_rates(r_t, float(linear[0]), float(angular[2]), mu)
