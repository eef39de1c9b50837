"""PD rendezvous law with orbital and gyroscopic feedforward, on the wire quantities only.

Pure Python + NumPy, no ROS and no ``rvd``: everything here is derived from the documented
message contents (the wire interface, ``docs/interfaces.md`` of the main project).

Inputs (what the messages carry)
--------------------------------
``/rvd/relative/estimate`` (nav_msgs/Odometry, frame ``target_lvlh``, child ``pursuer_body``):

* ``position_tb`` [m]   pursuer CoM relative to target CoM, target_lvlh components;
* ``quat_xyzw``  [-]    attitude of pursuer_body relative to target_lvlh, [x, y, z, w];
  MRP ``sigma = q_vec / (1 + q_w)``;
* ``v_pb``       [m/s]  inertial relative velocity C_pb<-eci (V_p - V_t), pursuer_body
  components (not the derivative of the position);
* ``omega_pb``   [rad/s] body rate of pursuer_body relative to target_lvlh, pb components.

``/rvd/target/odom`` (nav_msgs/Odometry, frame ``eci``, child ``target_lvlh``):
``r_t = |pose.position|`` [m], ``r_dot = twist.linear.x`` [m/s], ``nu_dot = twist.angular.z``
[rad/s]. For a Keplerian orbit the angular momentum r_t^2 nu_dot is constant, so
``nu_ddot = -2 r_dot nu_dot / r_t`` [rad/s^2].

The law (all vectors in pursuer_body components, R = C_pb<-tb from sigma)
-------------------------------------------------------------------------
Translation, written in the rotating target frame (rate w = R [0, 0, nu_dot]):

    r       = R position_tb                       relative position
    r_dot   = v - w x r                           rate of r seen from target_lvlh
    r_p     = r + R [r_t, 0, 0]                   pursuer position from the Earth's centre
    g       = -mu r_p / |r_p|^3 + R [mu / r_t^2, 0, 0]   differential gravity (relative accel.)
    f       = -kp_r r - kd_r r_dot
              + m_hat (-g + 2 w x r_dot + w_dot x r + w x (w x r))     (feedforward)

so that with m_hat = m the relative motion in target_lvlh is the linear system
m r'' + kd_r r' + kp_r r = disturbance. The gains are scalars, which makes the feedback
independent of the frame it is written in (the same law in target_lvlh or in pursuer_body).

Attitude (Schaub & Junkins' MRP feedback with the target frame as reference):

    w_p     = omega + w                           pursuer inertial rate
    tau     = -kp_sigma sigma - kd_omega omega
              + w_p x (J_hat w_p) - J_hat (omega x w) + J_hat w_dot    (feedforward)

which, with J_hat = J, leaves J omega' = -kp_sigma sigma - kd_omega omega + disturbance.
Both outputs are limited in norm (direction kept) to ``max_force_N`` / ``max_torque_Nm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

#: Earth's gravitational parameter [m^3/s^2] (the scenario's value).
MU_EARTH = 3.986e14


@dataclass
class PDParams:
    """Gains and model estimates of the PD law (names as the ROS parameters)."""

    kp_r: float = 10.0  # [N/m]     position stiffness
    kd_r: float = 45.0  # [N s/m]   translational damping
    kp_sigma: float = 40.0  # [N m]     attitude stiffness on the MRP
    kd_omega: float = 12.0  # [N m s]   attitude damping
    mass_hat_kg: float = 60.0  # [kg]      mass used by the feedforward
    inertia_hat_kgm2: list = field(
        default_factory=lambda: [4.35, 4.337, 3.664]
    )  # [kg m^2] diag (3) or row-major (9)
    mu_m3ps2: float = MU_EARTH  # [m^3/s^2]
    max_force_N: float = 40.0  # [N]       norm limit of the force (<= 0: none)
    max_torque_Nm: float = 10.0  # [N m]     norm limit of the torque (<= 0: none)
    orbital_feedforward: bool = True  # differential gravity, Coriolis, centrifugal, Euler terms
    gyroscopic_feedforward: bool = True  # w_p x J w_p and the reference-frame terms

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the field if a value is unusable."""
        for name in ("kp_r", "kd_r", "kp_sigma", "kd_omega", "mass_hat_kg", "mu_m3ps2"):
            val = getattr(self, name)
            if (
                isinstance(val, bool)
                or not isinstance(val, (int, float))
                or not math.isfinite(val)
                or val <= 0.0
            ):
                raise ValueError(f"{name}: must be a finite number > 0, got {val!r}")
        for name in ("max_force_N", "max_torque_Nm"):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, float)) or math.isnan(val):
                raise ValueError(
                    f"{name}: must be a number (<= 0 disables the limit), got {val!r}"
                )
        J = self.inertia_matrix()
        if (
            not np.all(np.isfinite(J))
            or not np.allclose(J, J.T)
            or np.linalg.eigvalsh(J).min() <= 0.0
        ):
            raise ValueError(
                "inertia_hat_kgm2: must be symmetric positive definite, "
                f"got {self.inertia_hat_kgm2!r}"
            )

    def inertia_matrix(self) -> np.ndarray:
        J = np.asarray(self.inertia_hat_kgm2, dtype=float).ravel()
        if J.size == 3:
            return np.diag(J)
        if J.size == 9:
            return J.reshape(3, 3)
        raise ValueError(
            f"inertia_hat_kgm2: needs 3 (diagonal) or 9 (row-major) values, got {J.size}"
        )

    @classmethod
    def names(cls):
        return [f.name for f in fields(cls)]


@dataclass(frozen=True)
class TargetRates:
    """The target as ``/rvd/target/odom`` gives it: r_t [m], r_dot [m/s], nu_dot [rad/s]."""

    r_t: float
    r_dot: float
    nu_dot: float

    @property
    def nu_ddot(self) -> float:
        """[rad/s^2] from the constant angular momentum of a Kepler orbit."""
        return -2.0 * self.r_dot * self.nu_dot / self.r_t

    @classmethod
    def from_odometry(cls, position_eci, twist_linear, twist_angular) -> "TargetRates":
        """From the target odometry fields (pose.position, twist.linear, twist.angular)."""
        r_t = float(np.linalg.norm(np.asarray(position_eci, dtype=float)))
        return cls(r_t, float(twist_linear[0]), float(twist_angular[2]))


def skew(x) -> np.ndarray:
    """S(x): S(x) @ y == cross(x, y)."""
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


def quat_to_mrp(q_xyzw) -> np.ndarray:
    """Quaternion [x, y, z, w] (any norm > 0, either sign) -> MRP, |sigma| <= 1 (short
    rotation)."""
    q = np.asarray(q_xyzw, dtype=float)
    n = float(np.sqrt(q @ q))
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"quaternion must be finite and non-zero, got {q_xyzw!r}")
    q = q / n
    if q[3] < 0.0:
        q = -q
    return q[0:3] / (1.0 + q[3])


def mrp_to_dcm(sigma) -> np.ndarray:
    """Passive DCM R mapping target_lvlh components to pursuer_body components."""
    s = np.asarray(sigma, dtype=float)
    s2 = float(s @ s)
    S = skew(s)
    d = (1.0 + s2) ** 2
    return np.eye(3) - 4.0 * (1.0 - s2) / d * S + 8.0 / d * (S @ S)


def saturate(u: np.ndarray, limit: float) -> np.ndarray:
    """Scale u down to norm ``limit`` keeping its direction (limit <= 0: unchanged)."""
    if limit > 0.0:
        n = float(np.linalg.norm(u))
        if n > limit:
            return u * (limit / n)
    return u


def pd_wrench(
    position_tb, quat_xyzw, v_pb, omega_pb, target: TargetRates | None, p: PDParams
) -> np.ndarray:
    """The wrench [f (N), tau (N m)] (6,) in pursuer_body components for one estimate.

    ``target`` None (no target odometry yet) drops the terms that need it (orbital rate and
    differential gravity): a pure PD with the gyroscopic term of the body rate.
    Raises ValueError if an input or the result is not finite.
    """
    pos = np.asarray(position_tb, dtype=float)
    v = np.asarray(v_pb, dtype=float)
    omega = np.asarray(omega_pb, dtype=float)
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(v)) and np.all(np.isfinite(omega))):
        raise ValueError("estimate has non-finite position, velocity or rate")
    sigma = quat_to_mrp(quat_xyzw)
    R = mrp_to_dcm(sigma)
    r = R @ pos
    m = float(p.mass_hat_kg)
    J = p.inertia_matrix()

    if target is not None:
        vals = (target.r_t, target.r_dot, target.nu_dot)
        if not all(math.isfinite(x) for x in vals) or target.r_t <= 0.0:
            raise ValueError(f"target odometry unusable: {target!r}")
        w = R[:, 2] * target.nu_dot  # target_lvlh rate, pb components
        w_dot = R[:, 2] * target.nu_ddot
    else:
        w = np.zeros(3)
        w_dot = np.zeros(3)

    # --- translation
    r_dot = v - np.cross(w, r)
    f = -p.kp_r * r - p.kd_r * r_dot
    if p.orbital_feedforward and target is not None:
        mu = float(p.mu_m3ps2)
        x_t = R[:, 0]  # radial unit vector of the target, pb components
        r_p = r + x_t * target.r_t
        rp = float(np.sqrt(r_p @ r_p))
        g = -mu * r_p / rp**3 + x_t * (mu / target.r_t**2)
        f = f + m * (
            -g + 2.0 * np.cross(w, r_dot) + np.cross(w_dot, r) + np.cross(w, np.cross(w, r))
        )

    # --- attitude
    tau = -p.kp_sigma * sigma - p.kd_omega * omega
    if p.gyroscopic_feedforward:
        w_p = omega + w
        tau = tau + np.cross(w_p, J @ w_p) - J @ np.cross(omega, w) + J @ w_dot

    u = np.concatenate([saturate(f, float(p.max_force_N)), saturate(tau, float(p.max_torque_Nm))])
    if not np.all(np.isfinite(u)):
        raise ValueError("wrench is not finite")
    return u
