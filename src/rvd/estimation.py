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
