"""The estimator's error model as parameters (``state_estimator: estimator.*``), ROS-free."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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


    def error_arrays(self):
        """(bias (12,) in state order [r, attitude rotation vector, v, omega], sd (4,) in the same order)."""
        bias = np.concatenate(
            [self.position_bias_m, self.attitude_bias_rad, self.velocity_bias_mps, self.rate_bias_radps]
        ).astype(float)
        return bias, np.array(
            [self.position_noise_m, self.attitude_noise_rad, self.velocity_noise_mps, self.rate_noise_radps],
            dtype=float,
        )
