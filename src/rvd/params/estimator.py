"""The estimator's error model as parameters (``state_estimator: estimator.*``), ROS-free."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rvd.params.rules import PROBABILITY, Integer, number, numbers


@dataclass
class EstimatorConfig:
    """Standard deviations and biases per axis [m, rad, m/s, rad/s]; delay [s]; dropout probability."""
    position_noise_m: float = number(0.0, nonneg=True)
    attitude_noise_rad: float = number(0.0, nonneg=True)
    velocity_noise_mps: float = number(0.0, nonneg=True)
    rate_noise_radps: float = number(0.0, nonneg=True)
    position_bias_m: list = numbers([0.0, 0.0, 0.0], 3)
    attitude_bias_rad: list = numbers([0.0, 0.0, 0.0], 3)
    velocity_bias_mps: list = numbers([0.0, 0.0, 0.0], 3)
    rate_bias_radps: list = numbers([0.0, 0.0, 0.0], 3)
    delay_s: float = number(0.0, nonneg=True)
    dropout_probability: float = field(default=0.0, metadata={"rule": PROBABILITY})
    seed: int = field(default=1, metadata={"rule": Integer(lo=0)})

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
