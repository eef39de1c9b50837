"""The 3D scene's settings (``scene_publisher``), ROS-free."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SceneConfig:
    """Sizes [m], the docking axis (target_lvlh, normalised here), the cone, the trail and the force scale."""
    target_size_m: tuple = (3.0, 3.0, 3.0)
    pursuer_size_m: tuple = (1.6, 1.0, 0.7)
    docking_axis: tuple = (1.0, 0.0, 0.0)
    cone_half_angle_deg: float = 15.0
    cone_length_m: float = 30.0
    trail_points: int = 600
    force_scale_m_per_N: float = 0.1

    def axis(self) -> np.ndarray:
        a = np.asarray(self.docking_axis, dtype=float)
        n = float(np.linalg.norm(a))
        if not (a.shape == (3,) and math.isfinite(n) and n > 0):
            raise ValueError(f"docking_axis {list(self.docking_axis)}: a non-zero 3-vector")
        return a / n
