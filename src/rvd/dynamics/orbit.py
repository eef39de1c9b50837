"""The target's Keplerian orbit (paper §3.2) and the target state the controller sees.

Frames: ``eci`` (Earth-centred inertial) and ``target_lvlh`` (tb), the target's
body frame, which coincides with LVLH: x along r_t (radial), z along the orbit
normal, y = z x x (along-track for a circular orbit). Units SI: m, s, rad.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np
from numba import njit

# --- Kepler kernels (numba) -------------------------------------------------

@njit(cache=True)
def mean_to_true_anomaly(M, e):
    """Solve Kepler's equation E - e sin E = M (Newton) and return the true anomaly.

    Continuous in M (no wrapping): nu - M stays bounded, so nu counts revolutions.
    """
    E = M if e < 0.8 else np.pi * np.sign(np.sin(M)) + M - np.sin(M)  # starter
    for _ in range(50):
        f = E - e * np.sin(E) - M
        dE = f / (1.0 - e * np.cos(E))
        E -= dE
        if abs(dE) < 1e-15 * max(1.0, abs(E)):
            break
    beta = e / (1.0 + np.sqrt(1.0 - e * e))
    return E + 2.0 * np.arctan(beta * np.sin(E) / (1.0 - beta * np.cos(E)))


@njit(cache=True)
def true_to_mean_anomaly(nu, e):
    """Inverse of mean_to_true_anomaly for the principal branch plus whole turns."""
    turns = np.floor((nu + np.pi) / (2.0 * np.pi))
    nu_w = nu - 2.0 * np.pi * turns
    E = 2.0 * np.arctan(np.sqrt((1.0 - e) / (1.0 + e)) * np.tan(0.5 * nu_w))
    return E - e * np.sin(E) + 2.0 * np.pi * turns


@njit(cache=True)
def target_kinematics(t, mu, a, e, M0):
    """(nu, nu_dot, nu_ddot, r_t) at time t [s] (§3.2)."""
    n = np.sqrt(mu / a ** 3)
    nu = mean_to_true_anomaly(M0 + n * t, e)
    ec = 1.0 + e * np.cos(nu)
    nu_dot = n * ec ** 2 / (1.0 - e * e) ** 1.5
    nu_ddot = -2.0 * n * n * e * ec ** 3 * np.sin(nu) / (1.0 - e * e) ** 3
    r_t = a * (1.0 - e * e) / ec
    return nu, nu_dot, nu_ddot, r_t


def _rot1(x):
    c, s = np.cos(x), np.sin(x)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def _rot3(x):
    c, s = np.cos(x), np.sin(x)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def cross3(a, b) -> np.ndarray:
    """a x b of two 3-vectors, bit for bit ``np.cross(a, b)`` (the same products and differences).

    np.cross's general machinery costs 23 us a call on this machine, this 1.2 us (timeit, 20,000
    calls, medians of 5, interleaved in one script): the plant encodes the target with three of
    them every step.
    """
    a0, a1, a2 = np.asarray(a, dtype=float).tolist()
    b0, b1, b2 = np.asarray(b, dtype=float).tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def lvlh_dcm(r_eci: np.ndarray, v_eci: np.ndarray) -> np.ndarray:
    """Passive DCM C_lvlh<-eci: rows are the LVLH axes in ECI components."""
    x = r_eci / np.linalg.norm(r_eci)
    hvec = cross3(r_eci, v_eci)
    z = hvec / np.linalg.norm(hvec)
    return np.array([x, cross3(z, x), z])


class TargetParams(NamedTuple):
    """The target orbit as :func:`target_array_into` takes it."""
    mu: float           # [m^3/s^2]
    a: float            # [m]
    e: float            # [-]
    M0: float           # [rad] mean anomaly at t = 0
    Q: np.ndarray       # (3, 3) C_eci<-perifocal


@njit(cache=True)
def target_array_into(t, tp, out):
    """[r_t, nu, nu_dot, nu_ddot, mu, r_dot] (6,) at t [s] into ``out``: what the controller sees.

    The arithmetic of ``TargetState.from_eci(*KeplerOrbit.eci_state(t), mu)`` (the ECI state
    on the wire, then :func:`lvlh_rates_from_eci` and ``TargetState.from_lvlh_rates``), in scalars.
    """
    mu, e = tp.mu, tp.e
    nu, _, _, r = target_kinematics(t, mu, tp.a, e, tp.M0)
    p = tp.a * (1.0 - e ** 2)
    c, s = np.cos(nu), np.sin(nu)
    k = np.sqrt(mu / p)
    x0, x1, y0, y1 = r * c, r * s, -k * s, k * (e + c)
    Q = tp.Q
    r0, r1, r2 = Q[0, 0] * x0 + Q[0, 1] * x1, Q[1, 0] * x0 + Q[1, 1] * x1, Q[2, 0] * x0 + Q[2, 1] * x1
    v0, v1, v2 = Q[0, 0] * y0 + Q[0, 1] * y1, Q[1, 0] * y0 + Q[1, 1] * y1, Q[2, 0] * y0 + Q[2, 1] * y1
    r_t = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    h0, h1, h2 = r1 * v2 - r2 * v1, r2 * v0 - r0 * v2, r0 * v1 - r1 * v0
    r_dot = (r0 * v0 + r1 * v1 + r2 * v2) / r_t
    nu_dot = np.sqrt(h0 * h0 + h1 * h1 + h2 * h2) / (r_t * r_t)
    h = r_t * r_t * nu_dot
    out[0] = r_t
    out[1] = np.arctan2(r_dot * h / mu, h * h / (mu * r_t) - 1.0)
    out[2] = nu_dot
    out[3] = -2.0 * r_dot * nu_dot / r_t
    out[4] = mu
    out[5] = r_dot


def target_params(orbit: "KeplerOrbit") -> TargetParams:
    return TargetParams(float(orbit.mu), float(orbit.a), float(orbit.e), float(orbit.M0),
                        np.ascontiguousarray(orbit.perifocal_to_eci))


# --- Python API -------------------------------------------------------------

@dataclass(frozen=True)
class KeplerOrbit:
    """Elliptic orbit of the target; angles in rad, mu in m^3/s^2, a in m."""

    mu: float
    a: float
    e: float
    nu0: float = 0.0
    raan: float = 0.0
    inclination: float = 0.0
    arg_perigee: float = 0.0

    @classmethod
    def from_config(cls, oc) -> "KeplerOrbit":
        """Build from :class:`rvd.params.scenario.OrbitConfig` (D1: perigee radius = R_E + altitude)."""
        rp = oc.earth_radius_m + oc.perigee_altitude_m
        return cls(mu=oc.mu_m3ps2, a=rp / (1.0 - oc.eccentricity), e=oc.eccentricity,
                   nu0=oc.true_anomaly0_rad, raan=oc.raan_rad, inclination=oc.inclination_rad,
                   arg_perigee=oc.arg_perigee_rad)

    @property
    def mean_motion(self) -> float:
        """n = sqrt(mu/a^3) [rad/s]."""
        return float(np.sqrt(self.mu / self.a ** 3))

    @property
    def period(self) -> float:
        return 2.0 * np.pi / self.mean_motion

    @cached_property
    def M0(self) -> float:
        return float(true_to_mean_anomaly(self.nu0, self.e))

    def kinematics(self, t: float):
        """(nu, nu_dot, nu_ddot, r_t) at time t [s]."""
        return target_kinematics(float(t), self.mu, self.a, self.e, self.M0)

    @cached_property
    def perifocal_to_eci(self) -> np.ndarray:
        """C_eci<-perifocal."""
        return (_rot3(self.arg_perigee) @ _rot1(self.inclination) @ _rot3(self.raan)).T

    def eci_state(self, t: float):
        """Target position [m] and velocity [m/s] in ``eci`` at time t [s]."""
        nu, _, _, r = self.kinematics(t)
        p = self.a * (1.0 - self.e ** 2)
        c, s = np.cos(nu), np.sin(nu)
        k = np.sqrt(self.mu / p)
        r_pf = np.array([r * c, r * s, 0.0])
        v_pf = np.array([-k * s, k * (self.e + c), 0.0])
        Q = self.perifocal_to_eci
        return Q @ r_pf, Q @ v_pf


@dataclass(frozen=True)
class TargetState:
    """What the controller knows of the target (Assumption 1), all in ``target_lvlh``.

    r_t [m], r_dot [m/s] (radial rate), nu [rad] wrapped to (-pi, pi], nu_dot
    [rad/s], nu_ddot [rad/s^2], mu [m^3/s^2]. The paper's vectors follow:
    r_t_tb = [r_t, 0, 0], v_t_dot_tb = -mu r_t_tb / r_t^3 (D11),
    omega_t_tb = [0, 0, nu_dot], omega_t_dot_tb = [0, 0, nu_ddot].
    """

    r_t: float
    r_dot: float
    nu: float
    nu_dot: float
    nu_ddot: float
    mu: float

    @classmethod
    def from_lvlh_rates(cls, r_t: float, r_dot: float, nu_dot: float, mu: float) -> "TargetState":
        """From the radius, radial rate and orbit rate (what ``/rvd/target/odom`` carries).

        For a Keplerian orbit h = r^2 nu_dot, e cos nu = h^2/(mu r) - 1,
        e sin nu = r_dot h / mu, and nu_ddot = -2 r_dot nu_dot / r.
        """
        h = r_t * r_t * nu_dot
        nu = float(np.arctan2(r_dot * h / mu, h * h / (mu * r_t) - 1.0))
        return cls(float(r_t), float(r_dot), nu, float(nu_dot), float(-2.0 * r_dot * nu_dot / r_t), float(mu))

    @classmethod
    def from_eci(cls, r_eci, v_eci, mu: float) -> "TargetState":
        """From the target's ECI position [m] and velocity [m/s]."""
        r_t, r_dot, nu_dot = lvlh_rates_from_eci(np.asarray(r_eci, float), np.asarray(v_eci, float))
        return cls.from_lvlh_rates(r_t, r_dot, nu_dot, mu)

    @classmethod
    def from_array(cls, a) -> "TargetState":
        """From [r_t, nu, nu_dot, nu_ddot, mu, r_dot] (:func:`target_array_into`)."""
        r_t, nu, nu_dot, nu_ddot, mu, r_dot = (float(v) for v in a[:6])
        return cls(r_t, r_dot, nu, nu_dot, nu_ddot, mu)

    def as_array(self) -> np.ndarray:
        """[r_t, nu, nu_dot, nu_ddot, mu] for the numba kernels."""
        return np.array([self.r_t, self.nu, self.nu_dot, self.nu_ddot, self.mu])


def lvlh_rates_from_eci(r_eci: np.ndarray, v_eci: np.ndarray):
    """(r_t, r_dot, nu_dot) of an orbit state: |r|, r.v/|r|, |r x v|/|r|^2."""
    r_t = float(np.sqrt(r_eci @ r_eci))
    h = cross3(r_eci, v_eci)
    return r_t, float(r_eci @ v_eci) / r_t, float(np.sqrt(h @ h)) / (r_t * r_t)
