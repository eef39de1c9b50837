"""The controller's input guard as parameters (``adaptive_controller: guard.*``), ROS-free."""
from __future__ import annotations

from dataclasses import dataclass

from rvd.params.rules import number


@dataclass
class GuardConfig:
    """Acceptance limits for a measured relative state (pb components, SI units)."""
    max_age_s: float = number(0.5, positive=True)     # older than this (against the node's clock) is stale
    max_position_m: float = number(1.0e4, positive=True)
    max_velocity_mps: float = number(100.0, positive=True)
    max_rate_radps: float = number(5.0, positive=True)
    quaternion_norm_tol: float = number(1.0e-3, positive=True)  # |q| must be 1 within this
    expected_frame_id: str = "target_lvlh"
    expected_child_frame_id: str = "pursuer_body"
