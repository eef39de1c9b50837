"""The controller's input guard as parameters (``adaptive_controller: guard.*``), ROS-free."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class GuardConfig:
    """Acceptance limits for a measured relative state (pb components, SI units)."""
    max_age_s: float = 0.5               # older than this (against the node's clock) is stale
    max_position_m: float = 1.0e4
    max_velocity_mps: float = 100.0
    max_rate_radps: float = 5.0
    quaternion_norm_tol: float = 1.0e-3  # |q| must be 1 within this
    expected_frame_id: str = "target_lvlh"
    expected_child_frame_id: str = "pursuer_body"
