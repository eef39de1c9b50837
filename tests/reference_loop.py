"""A frozen copy of the kernels and loops of commit e91db4a: the reference the compiled code is tested against.

Copied verbatim (arithmetic unchanged) from ``src/rvd`` before the allocation-free kernels and the
whole-run kernel were written: attitude, Kepler kinematics, the relative dynamics (8)-(9), the RK4
plant, Definition 1, the RBF basis, the controller (10)-(23), ``run_closed_loop`` and
``run_closed_loop_estimated`` with ``EstimatorModel``. Only the command arbiter, ``saturate`` and
``divergence_reason`` are taken from ``rvd`` (their rules, not arithmetic under test). Do not edit:
a change here would move the reference with the code it checks.
"""
from __future__ import annotations

from collections import deque

import numpy as np
from numba import njit

from rvd.control.rbfnn import RBFNetwork
from rvd.dynamics.attitude import dcm_to_mrp
from rvd.dynamics.orbit import KeplerOrbit
from rvd.sim.arbiter import CommandArbiter, StepState, Verdict
from rvd.sim.safety import divergence_reason, saturate
from rvd.sim.stepping import lag_steps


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
def target_kinematics(t, mu, a, e, M0):
    """(nu, nu_dot, nu_ddot, r_t) at time t [s] (§3.2)."""
    n = np.sqrt(mu / a ** 3)
    nu = mean_to_true_anomaly(M0 + n * t, e)
    ec = 1.0 + e * np.cos(nu)
    nu_dot = n * ec ** 2 / (1.0 - e * e) ** 1.5
    nu_ddot = -2.0 * n * n * e * ec ** 3 * np.sin(nu) / (1.0 - e * e) ** 3
    r_t = a * (1.0 - e * e) / ec
    return nu, nu_dot, nu_ddot, r_t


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
    """§5 disturbances [f_d; tau_d] = (1 + sin nt + cos nt) amp (D15)."""
    return (1.0 + np.sin(n * t) + np.cos(n * t)) * amp


@njit(cache=True)
def _deriv(x, t, u, m, J, J_inv, orb, dist_n, dist_amp):
    _, nu_dot, nu_ddot, r_t = target_kinematics(t, orb[0], orb[1], orb[2], orb[3])
    return relative_derivative(x, u, disturbance(t, dist_n, dist_amp), m, J, J_inv, r_t, nu_dot, nu_ddot, orb[0])


@njit(cache=True)
def rk4_propagate(x, t0, u, h, n_steps, m, J, J_inv, orb, dist_n, dist_amp):
    """Integrate n_steps RK4 steps of size h [s] from t0 with u held constant.

    ``orb`` = [mu, a, e, M0]. After each step sigma is switched to its shadow
    set when |sigma| > 1 (D16). Returns the new state.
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


@njit(cache=True)
def h_tilde(x_norm, a, b, n):
    """Definition 1: 0 for |x| <= a, 1 for |x| >= b, C^n in between (argument is |x|)."""
    if x_norm <= a:
        return 0.0
    if x_norm >= b:
        return 1.0
    s = (x_norm * x_norm - a * a) / (b * b - a * a)
    return 1.0 - np.cos(0.5 * np.pi * np.sin(0.5 * np.pi * s) ** n) ** n


@njit(cache=True)
def h_region(r_norm, v_norm, sigma_norm, omega_norm, nu_abs, bounds, n):
    """h = 1 - prod_g (1 - h~(inner_g, outer_g, n)) over the five groups of §5.

    ``bounds`` (2, 5): inner (Omega_n2) and outer (Omega_n1) bounds of
    |r|, |v|, |sigma|, |omega|, |nu|. h = 0 inside Omega_n2, 1 outside Omega_n1.
    """
    vals = (r_norm, v_norm, sigma_norm, omega_norm, nu_abs)
    p = 1.0
    for g in range(5):
        p *= 1.0 - h_tilde(vals[g], bounds[0, g], bounds[1, g], n)
    return 1.0 - p


@njit(cache=True)
def rbf_phi(y, centres, inv_eta2):
    """Phi(y) (l,) for centres (l, m) and 1/eta_i^2 (l,)."""
    l, m = centres.shape
    phi = np.empty(l)
    for i in range(l):
        s = 0.0
        for j in range(m):
            dj = y[j] - centres[i, j]
            s += dj * dj
        phi[i] = np.exp(-s * inv_eta2[i])
    return phi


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
        if sw_mode == 0:                               # region form (D3)
            h = h_region(np.sqrt(x[0:3] @ x[0:3]), np.sqrt(x[6:9] @ x[6:9]), np.sqrt(x[3:6] @ x[3:6]),
                         np.sqrt(x[9:12] @ x[9:12]), abs(tgt[1]), sw_bounds, sw_order)
        else:                                          # literal h(y), |y| = iota
            h = h_tilde(iota if chi_n > chi_eps else 0.0, lit_ab[0], lit_ab[1], sw_order)
    th = np.tanh(z2 / varpi)                           # Tanh(z2 / varpi), D7
    nn_out = np.zeros(6)
    phi = np.zeros(l)
    if h < 1.0:                                        # the network is only evaluated where it acts
        chi = np.empty(13)                             # chi = [x1, x2, nu]
        chi[0:12] = x
        chi[12] = tgt[1]
        chi_n = np.sqrt(chi @ chi)
        y = iota * chi / max(chi_n, chi_eps)           # D21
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


# --- target as the controller saw it (orbit.py, TargetState.from_eci / from_lvlh_rates) -------------

def target_array(orbit: KeplerOrbit, t: float) -> np.ndarray:
    """[r_t, nu, nu_dot, nu_ddot, mu] from the ECI state at t, as Plant.target_state() gave it."""
    nu, _, _, r = target_kinematics(float(t), orbit.mu, orbit.a, orbit.e, orbit.M0)
    p = orbit.a * (1.0 - orbit.e ** 2)
    c, s = np.cos(nu), np.sin(nu)
    k = np.sqrt(orbit.mu / p)
    Q = orbit.perifocal_to_eci
    r_eci, v_eci = Q @ np.array([r * c, r * s, 0.0]), Q @ np.array([-k * s, k * (orbit.e + c), 0.0])
    r_t = float(np.sqrt(r_eci @ r_eci))
    hv = np.cross(r_eci, v_eci)
    r_dot, nu_dot = float(r_eci @ v_eci) / r_t, float(np.sqrt(hv @ hv)) / (r_t * r_t)
    mu = orbit.mu
    h = r_t * r_t * nu_dot
    nu_w = float(np.arctan2(r_dot * h / mu, h * h / (mu * r_t) - 1.0))
    return np.array([r_t, nu_w, nu_dot, -2.0 * r_dot * nu_dot / r_t, mu])


# --- EstimatorModel (estimation.py) ---------------------------------------------------------------

def _rotvec_to_dcm(phi):
    a = float(np.linalg.norm(phi))
    if a < 1e-300:
        return np.eye(3)
    return mrp_to_dcm(np.tan(a / 4.0) * phi / a)


class RefEstimator:
    def __init__(self, c):
        self.c = c
        self.rng = np.random.default_rng(c.seed)
        self.queue = deque()

    def corrupt(self, x):
        c, rng = self.c, self.rng
        y = np.array(x, dtype=float)
        y[0:3] += np.asarray(c.position_bias_m) + c.position_noise_m * rng.standard_normal(3)
        y[6:9] += np.asarray(c.velocity_bias_mps) + c.velocity_noise_mps * rng.standard_normal(3)
        y[9:12] += np.asarray(c.rate_bias_radps) + c.rate_noise_radps * rng.standard_normal(3)
        phi = np.asarray(c.attitude_bias_rad, float) + c.attitude_noise_rad * rng.standard_normal(3)
        if np.any(phi):
            y[3:6] = dcm_to_mrp(_rotvec_to_dcm(phi) @ mrp_to_dcm(y[3:6]))
        return y

    def push(self, stamp_ns, x, now_ns):
        if self.c.dropout_probability > 0.0 and self.rng.random() < self.c.dropout_probability:
            return
        self.queue.append((now_ns + int(round(self.c.delay_s * 1e9)), stamp_ns, self.corrupt(x)))

    def pop_ready(self, now_ns):
        out = []
        while self.queue and self.queue[0][0] <= now_ns:
            _, stamp, x = self.queue.popleft()
            out.append((stamp, x))
        return out


# --- Plant and controller objects (plant.py, backstepping.py) -------------------------------------

class RefPlant:
    def __init__(self, cfg):
        self.cfg = cfg
        self.orbit = KeplerOrbit.from_config(cfg.orbit)
        self._orb = np.array([self.orbit.mu, self.orbit.a, self.orbit.e, self.orbit.M0])
        self._m = float(cfg.spacecraft.mass_kg)
        self._J = np.array(cfg.spacecraft.inertia_matrix(), dtype=float)
        self._J_inv = np.linalg.inv(self._J)
        self._dist_amp = np.concatenate([cfg.disturbance.force_amplitude_N,
                                         cfg.disturbance.torque_amplitude_Nm]).astype(float)
        self._dist_n = self.orbit.mean_motion * cfg.disturbance.frequency_scale
        self.h = float(cfg.timing.plant_step_s)
        ic = cfg.initial_state
        self.x = np.concatenate([ic.r_m, ic.sigma, ic.v_mps, ic.omega_radps]).astype(float)
        self.x[3:6] = mrp_to_short(self.x[3:6])
        self.k, self.t = 0, 0.0

    def step(self, u, dt):
        n = int(round(dt / self.h))
        self.x = rk4_propagate(self.x, self.t, np.asarray(u, dtype=float), self.h, n, self._m, self._J,
                               self._J_inv, self._orb, self._dist_n, self._dist_amp)
        self.k += n
        self.t = self.k * self.h

    def target(self):
        return target_array(self.orbit, self.t)


class RefController:
    CODES = {"full": 0, "robust": 1, "nn": 2, "nominal": 3}

    def __init__(self, cfg, variant=None):
        self.cfg = cfg
        self.variant = variant or cfg.controller.variant
        self.K1, self.K2 = cfg.controller.gain_diagonals()
        self.m_hat, self.J_hat = float(cfg.estimate.mass_kg), cfg.estimate.inertia_matrix()
        self.network = RBFNetwork.from_config(cfg.network)
        nc, sc = cfg.network, cfg.switching
        self._g1, self._g2 = nc.gamma1_per_node(), nc.gamma2_diag()
        self._sw_mode = 0 if sc.mode == "region" else 1
        self._sw_bounds, self._lit_ab = sc.bounds(), np.asarray(sc.literal_ab, float)
        l = self.network.nodes
        self.W_hat, self.Theta_hat, self._held = np.zeros((l, 6)), np.zeros(12), np.zeros(8 + l)
        self._t_last = None
        self.diag = np.zeros(27)

    def compute(self, t, x, tgt):
        dt = 0.0 if self._t_last is None else max(0.0, float(t) - self._t_last)
        self._t_last = float(t)
        nc = self.cfg.network
        return controller_step(np.asarray(x, dtype=float), tgt, dt, self.m_hat, self.J_hat, self.K1, self.K2,
                               self.CODES[self.variant], self._sw_mode, self._sw_bounds, self.cfg.switching.order,
                               self._lit_ab, self.network.centres, self.network.inv_eta2, nc.iota,
                               nc.chi_epsilon, nc.varpi, self._g1, self._g2, nc.vartheta, self.W_hat,
                               self.Theta_hat, self._held, self.diag)


# --- the loops (simulation.run_closed_loop, estimation.run_closed_loop_estimated) ---------------

def run_closed_loop(cfg):
    """(t, x, u, h, diverged) of today's in-process loop."""
    plant, ctrl = RefPlant(cfg), RefController(cfg)
    T, K = cfg.timing.control_period_s, cfg.timing.steps
    limits = cfg.actuator.limits()
    t, x, u, h = np.empty(K + 1), np.empty((K + 1, 12)), np.empty((K, 6)), np.empty(K)
    diverged = None
    for k in range(K):
        t[k], x[k] = plant.t, plant.x
        u[k], _ = saturate(ctrl.compute(plant.t, plant.x, plant.target()), limits)
        h[k] = ctrl.diag[0]
        plant.step(u[k], T)
        diverged = divergence_reason(plant.x, cfg.divergence)
        if diverged:
            K = k + 1
            break
    t[K], x[K] = plant.t, plant.x
    h = np.full(K, np.nan) if ctrl.variant == "nominal" else h[:K]
    return t[:K + 1], x[:K + 1], u[:K], h, diverged


def run_closed_loop_estimated(cfg, est_cfg, lag_s=None, watchdog_periods=5, timeout_policy="hold_last"):
    """(t, x, u, h, diverged, command_state) of today's in-process loop with estimator errors."""
    est = RefEstimator(est_cfg)
    plant, ctrl = RefPlant(cfg), RefController(cfg)
    T = cfg.timing.control_period_s
    T_ns, K = int(round(T * 1e9)), cfg.timing.steps
    lag = lag_steps(est_cfg.delay_s if lag_s is None else lag_s, T)
    limits = cfg.actuator.limits()
    arbiter = CommandArbiter(K, T_ns, mode="lockstep", lag_steps=lag, timeout_policy=timeout_policy,
                             watchdog_periods=watchdog_periods, limits=limits)
    has_h = ctrl.variant != "nominal"
    t = np.arange(K + 1) * T_ns / 1e9
    x, h, targets = np.empty((K + 1, 12)), np.full(K, np.nan), {}

    def answer(s, y):
        u, _ = saturate(ctrl.compute(s / 1e9, y, targets[s]), limits)
        if has_h and s < K * T_ns:
            h[s // T_ns] = float(ctrl.diag[0])
        return u

    n, diverged = K, None
    for k in range(K):
        stamp = k * T_ns
        x[k] = plant.x
        targets[stamp] = plant.target()
        est.push(stamp, plant.x, stamp)
        applied = False
        for s, y in est.pop_ready(stamp):
            u = answer(s, y)
            if k >= lag and not applied:
                applied = arbiter.offer(k, s, u) is Verdict.APPLY
        if k < lag:
            arbiter.lag_fill(k)
        elif not applied:
            arbiter.timeout(k)
        plant.step(arbiter.wrench(k), T)
        diverged = divergence_reason(plant.x, cfg.divergence)
        if diverged:
            n = k + 1
            break
    x[n] = plant.x
    if diverged is None:
        targets[K * T_ns] = plant.target()
        est.push(K * T_ns, plant.x, K * T_ns)          # the final state is published too (its answer is not applied)
        for s, y in est.pop_ready(K * T_ns):
            answer(s, y)
    state = arbiter.state[:n]
    assert not (state == StepState.NONE).any()
    return t[:n + 1], x[:n + 1], arbiter.applied[:n], h[:n], diverged, state
