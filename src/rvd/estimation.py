"""Estimator realism: seeded noise, constant biases, a fixed transport delay and random dropout.

All off by default (the estimator then passes the truth through unchanged, keeping its stamp).
Noise and biases act on the relative state x = [r, sigma, v, omega] (pursuer_body components);
the attitude error is a small rotation: sigma_meas = sigma composed with the MRP of a rotation
vector drawn with the given standard deviation [rad] (plus the bias rotation).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .attitude import mrp_to_dcm, dcm_to_mrp


@dataclass
class EstimatorConfig:
    """Standard deviations and biases per axis [m, rad, m/s, rad/s]; delay [s]; dropout probability."""
    position_noise_m: float = 0.0
    attitude_noise_rad: float = 0.0
    velocity_noise_mps: float = 0.0
    rate_noise_radps: float = 0.0
    position_bias_m: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    attitude_bias_rad: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    velocity_bias_mps: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    rate_bias_radps: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    delay_s: float = 0.0
    dropout_probability: float = 0.0
    seed: int = 1

    def active(self) -> bool:
        return any([self.position_noise_m, self.attitude_noise_rad, self.velocity_noise_mps, self.rate_noise_radps,
                    any(self.position_bias_m), any(self.attitude_bias_rad), any(self.velocity_bias_mps),
                    any(self.rate_bias_radps), self.delay_s, self.dropout_probability])


def rotvec_to_dcm(phi: np.ndarray) -> np.ndarray:
    """Passive DCM of a rotation vector phi [rad] (the frame rotated by |phi| about phi/|phi|)."""
    a = float(np.linalg.norm(phi))
    if a < 1e-300:
        return np.eye(3)
    return mrp_to_dcm(np.tan(a / 4.0) * phi / a)


class EstimatorModel:
    """Corrupts truth samples; :meth:`push` a sample, :meth:`pop_ready` the ones whose delay has passed."""

    def __init__(self, cfg: EstimatorConfig | None = None):
        self.cfg = cfg or EstimatorConfig()
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.cfg.seed)
        self.queue: deque = deque()
        self.dropped = 0
        self.passed = 0

    def corrupt(self, x: np.ndarray) -> np.ndarray:
        """x (12,) with noise and biases applied."""
        c, rng = self.cfg, self.rng
        y = np.array(x, dtype=float)
        y[0:3] += np.asarray(c.position_bias_m) + c.position_noise_m * rng.standard_normal(3)
        y[6:9] += np.asarray(c.velocity_bias_mps) + c.velocity_noise_mps * rng.standard_normal(3)
        y[9:12] += np.asarray(c.rate_bias_radps) + c.rate_noise_radps * rng.standard_normal(3)
        phi = np.asarray(c.attitude_bias_rad, float) + c.attitude_noise_rad * rng.standard_normal(3)
        if np.any(phi):
            y[3:6] = dcm_to_mrp(rotvec_to_dcm(phi) @ mrp_to_dcm(y[3:6]))
        return y

    def push(self, stamp_ns: int, x: np.ndarray, now_ns: int) -> None:
        """Take a truth sample received at now_ns [ns]; it may be dropped."""
        if self.cfg.dropout_probability > 0.0 and self.rng.random() < self.cfg.dropout_probability:
            self.dropped += 1
            return
        self.queue.append((now_ns + int(round(self.cfg.delay_s * 1e9)), stamp_ns, self.corrupt(x)))

    def pop_ready(self, now_ns: int):
        """Samples whose release time has come: list of (stamp_ns, x) in order, keeping their stamps."""
        out = []
        while self.queue and self.queue[0][0] <= now_ns:
            _, stamp, x = self.queue.popleft()
            out.append((stamp, x))
            self.passed += 1
        return out


def run_closed_loop_estimated(scenario, est_cfg: EstimatorConfig | None = None, *, lag_s: float | None = None,
                              watchdog_periods: int = 5, timeout_policy: str = "hold_last", controller=None,
                              label: str = ""):
    """The in-process loop with the estimator model between plant and controller (lockstep rule).

    What the ROS nodes do in ``lockstep`` mode, step for step (docs/interfaces.md):

    * the truth x_k (stamp t_k) goes through :class:`EstimatorModel` (push at t_k, pop at t_k:
      the delay is counted on the stamps and released samples keep their stamps);
    * every released sample (s, y) is answered with u = saturate(ctrl.compute(s, y, target(s)));
    * the plant applies over [t_k, t_k+1) the newest answer with stamp in [t_k - D T, t_k],
      D = ceil(lag / T) (``lag_s`` defaults to the estimator delay); for k < D no answer can exist
      and zero is applied; with none (a dropped sample), the lockstep timeout: ``timeout_policy``
      (``hold_last`` / ``zero``) for N - 1 steps in a row, then zero from the N-th on
      (:class:`rvd.safety.CommandWatchdog`, N = ``watchdog_periods``).

    Returns an :class:`rvd.simulation.RunSeries` (h from the controller's diagnostics) whose
    ``meta`` holds ``command_state`` (per step: 1 answered, 2 timeout, 3 lag fill, 4 watchdog),
    ``dropped`` and ``passed``. With ``est_cfg`` inactive this is ``run_closed_loop`` exactly.
    """
    from .backstepping import make_controller
    from .plant import Plant
    from .safety import CommandWatchdog, lag_steps, saturate
    from .simulation import RunSeries

    est = EstimatorModel(est_cfg or EstimatorConfig())
    cfg = scenario
    plant = Plant(cfg)
    ctrl = controller if controller is not None else make_controller(cfg)
    ctrl.reset()
    T = cfg.timing.control_period_s
    T_ns = int(round(T * 1e9))
    K = int(round(cfg.timing.duration_s / T))
    D = lag_steps(est.cfg.delay_s if lag_s is None else lag_s, T)
    limits = cfg.actuator.limits()
    wd = CommandWatchdog(watchdog_periods)
    nominal = getattr(ctrl, "variant", "") == "nominal"
    t = np.arange(K + 1) * T_ns / 1e9
    x = np.empty((K + 1, 12))
    u = np.empty((K, 6))
    h = np.full(K, np.nan)
    state = np.zeros(K, dtype=np.int8)
    targets = {}
    u_last = np.zeros(6)
    for k in range(K):
        stamp = k * T_ns
        x[k] = plant.x
        targets[stamp] = plant.target_state()
        est.push(stamp, plant.x, stamp)
        answer = None
        for s, y in est.pop_ready(stamp):
            uk, _ = saturate(ctrl.compute(s / 1e9, y, targets[s]), limits)
            if s >= stamp - D * T_ns:
                answer = (s, uk, float(ctrl.diag[0]) if hasattr(ctrl, "diag") and not nominal else np.nan)
        if k < D:
            state[k], uk = 3, np.zeros(6)
        elif answer is not None:
            wd.command()
            wd.end_step()
            state[k], uk = 1, answer[1]
            h[answer[0] // T_ns] = answer[2]
        elif wd.end_step():
            state[k], uk = 4, np.zeros(6)
        else:
            state[k], uk = 2, (u_last if timeout_policy == "hold_last" else np.zeros(6))
        u[k] = uk
        u_last = uk
        plant.step(uk, T)
    x[K] = plant.x
    targets[K * T_ns] = plant.target_state()
    est.push(K * T_ns, plant.x, K * T_ns)          # the final state is published too (its answer is not applied)
    for s, y in est.pop_ready(K * T_ns):
        ctrl.compute(s / 1e9, y, targets[s])
        if hasattr(ctrl, "diag") and not nominal and s < K * T_ns:
            h[s // T_ns] = float(ctrl.diag[0])
    return RunSeries(t=t, x=x, u=u, h=h, label=label,
                     meta=dict(command_state=state, dropped=est.dropped, passed=est.passed, lag_steps=D,
                               watchdog_trips=wd.trips, watchdog_steps=wd.zero_steps))
